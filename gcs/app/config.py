"""One TOML configuration for everything the flags set, and the `brainpilot config` command.

Owns: the typed, frozen config tree (`Config` and its sections) with defaults and per-field rules, loading a
TOML file (`load_config`), applying flag overrides on top of it (`apply_overrides`, flags win), printing
the effective configuration (`brainpilot config show [--config FILE] [--set KEY=VALUE] [--json]`) and the
commented example (`python -m gcs.app.config example > docs/brainpilot.example.toml`).

Every bad input is one `gcs.core.errors.UserError` line naming file, section, key and value, e.g.
`config.toml: [safety] max_alt_m = -3: must be > min_alt_m (1.0)`; unknown sections and keys are errors.
A key that is absent keeps its default; optional keys (default "unset") are simply left out of the file.
Must not: open connections, import heavy optional dependencies, or read clocks. Sections mirror the
consumers' own config objects (`gcs.flight.safety.SafetyConfig` is reused as is); the composition root maps them.
"""
from __future__ import annotations

import argparse
import dataclasses
import enum
import json
import math
import sys
import tomllib
import typing
from collections.abc import Mapping
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from controllers.shared import ControlConfig
from gcs.core.errors import UserError
from gcs.flight.safety import SafetyConfig

TRACKS = ("runway", "hover", "line", "square")
CONTROLS = ("autopilot", "auto", "brain", "shared", "blend")
TURNS = ("right", "left")
LOG_LEVELS = ("debug", "info", "warning", "error")


def _f(default: Any, doc: str, **rules: Any) -> Any:
    """A config field: default, one-line doc (used as the comment in the example) and rules
    (gt/ge/lt/le bounds, choices, optional=True for keys whose default is unset)."""
    if isinstance(default, (list, dict)):
        raise TypeError("use tuples for sequence defaults")
    return field(default=default, metadata={"doc": doc, **rules})


def _sub(cls: type, doc: str) -> Any:
    return field(default_factory=cls, metadata={"doc": doc})


# --------------------------------------------------------------------------------------- sections

@dataclass(frozen=True, slots=True)
class ConnectionConfig:
    url: str = _f("udpin:0.0.0.0:14540", "vehicle link (--connect): udpin:H:P, udpout:H:P, tcp:H:P, DEVICE,BAUD, "
                  "udpin://, tcp://, serial://", nonempty=True)
    sysid: int = _f(245, "our MAVLink system id (ArduPilot's GCS failsafe only counts SYSID_MYGCS, default 255)",
                    ge=1, le=255)
    compid: int = _f(190, "our MAVLink component id (190 = MAV_COMP_ID_MISSIONPLANNER)", ge=1, le=255)
    heartbeat_timeout_s: float = _f(30.0, "give up when no vehicle heartbeat arrives within this", gt=0)
    link_timeout_s: float = _f(1.5, "vehicle silence that counts as link loss", gt=0)
    ack_timeout_s: float = _f(0.5, "COMMAND_ACK wait per try", gt=0)
    retries: int = _f(8, "command retries after the first try", ge=0, le=100)
    telemetry_hz: float = _f(20.0, "requested LOCAL_POSITION_NED / ATTITUDE rate", gt=0, le=200)
    status_hz: float = _f(2.0, "requested SYS_STATUS / GPS / EXTENDED_SYS_STATE rate", gt=0, le=50)


@dataclass(frozen=True, slots=True)
class FlightSection:
    control: str = _f("autopilot", "control mode (--control): autopilot | auto | brain | shared | blend",
                      choices=CONTROLS)
    duration_s: float | None = _f(None, "end the flight after this long on the track (--duration; required for "
                                  "hover)", gt=0, optional=True, example=120.0)
    speedup: float = _f(1.0, "run every GCS timer this many times faster (--speedup; match the simulator)", gt=0)
    link_policy: str = _f("resume", "after a link loss: resume | abort", choices=("resume", "abort"))
    on_signal: str = _f("land", "what Ctrl-C / SIGTERM does before exit: land | hold", choices=("land", "hold"))
    ready_timeout_s: float = _f(120.0, "wait this long for the vehicle to be ready (estimator, home, armable)", gt=0)
    arm_retry_s: float = _f(30.0, "keep retrying boot-time arming refusals this long", ge=0)
    link_wait_s: float = _f(30.0, "after a link loss: how long to wait for the link to come back", gt=0)
    land_timeout_s: float = _f(90.0, "after LAND: how long to wait for touchdown and disarm", gt=0)
    tlog: str | None = _f(None, "write a .tlog of both directions to this file (--tlog)", optional=True,
                          example="flight.tlog")
    record: str | None = _f(None, "record the session to this file (--record)", optional=True,
                            example="session.jsonl")
    summary_json: str | None = _f(None, "write the flight summary as JSON (--summary-json)", optional=True,
                                  example="summary.json")


@dataclass(frozen=True, slots=True)
class RunwayDims:
    straight_m: float = _f(200.0, "length of each straight", gt=0)
    radius_m: float = _f(50.0, "radius of the two semicircles (arc length pi*r = 157 m)", gt=0)
    turn: str = _f("right", "direction of the turns: right | left", choices=TURNS)


@dataclass(frozen=True, slots=True)
class LineDims:
    length_m: float = _f(100.0, "length of the line (an open track)", gt=0)


@dataclass(frozen=True, slots=True)
class SquareDims:
    side_m: float = _f(50.0, "side length", gt=0)
    corner_radius_m: float = _f(5.0, "corner radius (0 = sharp corners)", ge=0)
    turn: str = _f("right", "direction of the turns: right | left", choices=TURNS)


@dataclass(frozen=True, slots=True)
class TrackSection:
    name: str = _f("runway", "track (--track): runway | hover | line | square", choices=TRACKS)
    altitude_m: float = _f(5.0, "altitude above home (--altitude)", gt=0)
    speed_m_s: float = _f(3.0, "reference cruise speed (--speed)", gt=0)
    laps: int = _f(1, "laps of a closed track (--laps)", ge=1)
    heading_deg: float = _f(0.0, "heading of the first straight, degrees from north", ge=-360, le=360)
    start_ne_m: tuple[float, float] = _f((0.0, 0.0), "start point north, east of home (m)")
    runway: RunwayDims = _sub(RunwayDims, "the paper's runway: two straights and two semicircles")
    line: LineDims = _sub(LineDims, "a straight line")
    square: SquareDims = _sub(SquareDims, "a square with rounded corners")

    def dims(self) -> dict[str, Any]:
        """Keyword arguments for `controllers.trajectory.make_track(name, altitude_m, **dims)`."""
        out: dict[str, Any] = {"heading_rad": math.radians(self.heading_deg), "start_ne_m": self.start_ne_m}
        sub = {"runway": self.runway, "line": self.line, "square": self.square}.get(self.name)
        if sub is not None:
            out.update(dataclasses.asdict(sub))
        return out


@dataclass(frozen=True, slots=True)
class BciSection:
    spec: str | None = _f(None, "BCI source (--bci), e.g. sim:accuracy=0.8,period=1.0,latency=0.3,seed=0, "
                          "lsl:name=NAME, replay:FILE, keyboard, zenoh:KEYEXPR", optional=True,
                          example="sim:accuracy=0.8,period=1.0,latency=0.3,seed=0")
    max_age_s: float = _f(1.0, "a command older than this is stale (the assistant takes over)", gt=0)
    min_confidence: float = _f(0.0, "commands below this confidence are dropped", ge=0, le=1)
    dwell: int = _f(1, "identical consecutive decisions needed before a new command is accepted", ge=1)
    refractory_s: float = _f(0.0, "minimum time between two accepted command changes", ge=0)


@dataclass(frozen=True, slots=True)
class StreamerSection:
    rate_hz: float = _f(20.0, "setpoint rate (--stream-rate); PX4 leaves offboard below 2 Hz", ge=2, le=200)
    stale_s: float = _f(0.5, "a newest setpoint older than this becomes hold-at-position", gt=0)
    link_budget_b_s: float | None = _f(None, "uplink budget in bytes/s that bounds the rate (65 B per setpoint); "
                                       "e.g. 1500 on a 57600-baud radio", gt=0, optional=True,
                                       example=1500.0)


@dataclass(frozen=True, slots=True)
class RerunSection:
    mode: str = _f("off", "--rerun: spawn | connect[=URL] | save=FILE | off (or '+'-joined)")
    state_hz: float = _f(10.0, "vehicle pose rate in the recording (Rerun costs CPU: keep it modest)", gt=0)
    setpoint_hz: float = _f(10.0, "setpoint rate in the recording", gt=0)
    control_hz: float = _f(10.0, "controller diagnostics and authority rate in the recording", gt=0)
    path_hz: float = _f(2.0, "flown-path refresh rate", gt=0)


@dataclass(frozen=True, slots=True)
class ZenohSection:
    endpoint: str | None = _f(None, "--zenoh: publish telemetry to this endpoint",
                              optional=True, example="tcp/127.0.0.1:7447")
    vehicle: str = _f("vehicle1", "key prefix: brainpilot/<vehicle>/...", nonempty=True)


@dataclass(frozen=True, slots=True)
class LoggingSection:
    level: str = _f("info", "log level: debug | info | warning | error (-v / -q shift it)", choices=LOG_LEVELS)
    file: str | None = _f(None, "also log (at debug level) to this file (--log-file)", optional=True,
                          example="brainpilot.log")


@dataclass(frozen=True, slots=True)
class Config:
    connection: ConnectionConfig = _sub(ConnectionConfig, "the MAVLink link")
    flight: FlightSection = _sub(FlightSection, "the flight")
    track: TrackSection = _sub(TrackSection, "the track and its reference")
    control: ControlConfig = _sub(ControlConfig, "the control law: fuzzy-PID assistant, BCI intents, "
                                  "switching and blend arbiters (controllers.shared.ControlConfig)")
    bci: BciSection = _sub(BciSection, "the BCI source and command hygiene")
    safety: SafetyConfig = _sub(SafetyConfig, "safety envelope and geofence (around home, local NED)")
    streamer: StreamerSection = _sub(StreamerSection, "setpoint stream")
    rerun: RerunSection = _sub(RerunSection, "Rerun recording / live view")
    zenoh: ZenohSection = _sub(ZenohSection, "zenoh telemetry out")
    logging: LoggingSection = _sub(LoggingSection, "logging")


# docs for SafetyConfig's fields, which live in gcs/flight/safety.py
_SAFETY_DOCS = {
    "fence": "geofence shape: cylinder | box | none",
    "fence_radius_m": "cylinder radius around home",
    "fence_north_m": "box extent north [min, max] (m from home)",
    "fence_east_m": "box extent east [min, max] (m from home)",
    "fence_margin_m": "braking starts this far inside the fence",
    "brake_decel_m_s2": "deceleration assumed when braking before the fence",
    "max_alt_m": "ceiling above home",
    "min_alt_m": "floor above home while airborne",
    "max_speed_xy_m_s": "horizontal speed limit",
    "max_speed_up_m_s": "climb rate limit",
    "max_speed_down_m_s": "descent rate limit",
    "return_gain_1_s": "inward speed per metre beyond the braking line",
    "max_lead_s": "a position setpoint leads the vehicle by at most the speed limit times this (s)",
}
_SAFETY_RULES: dict[str, dict[str, Any]] = {
    "fence": {"choices": ("cylinder", "box", "none")},
    **{k: {"gt": 0} for k in ("fence_radius_m", "fence_margin_m", "brake_decel_m_s2", "max_speed_xy_m_s",
                              "max_speed_up_m_s", "max_speed_down_m_s", "return_gain_1_s", "max_lead_s")},
    "max_alt_m": {"gt": 0},
}


# docs and rules for the fields of the controllers' own config dataclasses (`[control]`), by field name
_CONTROL_DOCS: dict[str, tuple[str, dict[str, Any]]] = {
    "kp": ("base proportional gain Kp0 ((m/s) per m)", {"ge": 0}),
    "ki": ("base integral gain Ki0 ((m/s) per m·s)", {"ge": 0}),
    "kd": ("base derivative gain Kd0 ((m/s) per m/s)", {"ge": 0}),
    "alpha_p": ("fuzzy scaling αp: Kp = Kp0 + αp·ΔKp (ΔKp in [-3, 3])", {"ge": 0}),
    "alpha_i": ("fuzzy scaling αi: Ki = Ki0 + αi·ΔKi", {"ge": 0}),
    "alpha_d": ("fuzzy scaling αd: Kd = Kd0 + αd·ΔKd", {"ge": 0}),
    "e_max_m": ("quantization: |e| that maps onto the edge of [-3, 3] (factor ke = 3 / e_max_m)", {"gt": 0}),
    "ec_max_m_s": ("quantization: |ec| that maps onto the edge of [-3, 3] (factor kec = 3 / ec_max_m_s)",
                   {"gt": 0}),
    "correction_max_m_s": ("limit of the PID part of the velocity command", {"gt": 0}),
    "integral_max_m_s": ("limit of the integral term", {"ge": 0}),
    "max_speed_xy_m_s": ("horizontal speed limit of the velocity command", {"gt": 0}),
    "max_speed_z_m_s": ("vertical speed limit of the velocity command", {"gt": 0}),
    "velocity_feedforward": ("add the reference velocity to the PID output", {}),
    "acceleration_feedforward": ("send the reference acceleration (centripetal on arcs) as feed-forward", {}),
    "d_filter_tau_s": ("time constant of the derivative low-pass", {"ge": 0}),
    "cruise_speed_m_s": ("speed of a brain 'forward'", {"ge": 0}),
    "turn_rate_rad_s": ("yaw rate of a brain 'left'/'right'", {"ge": 0}),
    "climb_rate_m_s": ("climb/descent rate of a brain 'up'/'down'", {"ge": 0}),
    "accel_m_s2": ("how fast the brain's commanded speed changes", {"ge": 0}),
    "hold_s": ("how long one BCI command acts", {"ge": 0}),
    "idle": ("what the brain pilot does when no command acts", {}),
    "stop_after_s": ("no BCI command at all for this long: hover", {"ge": 0}),
    "cross_track_limit_m": ("cross-track error that scores 1", {"gt": 0}),
    "altitude_limit_m": ("altitude error that scores 1", {"gt": 0}),
    "along_track_limit_m": ("along-track lag/lead that scores 1", {"gt": 0}),
    "speed_ok_m_s": ("the speed component of the score grows from 0 at this speed …", {"ge": 0}),
    "speed_limit_m_s": ("… to 1 at this speed", {"gt": 0}),
    "fence_near_m": ("the fence component grows from 0 this far inside the fence to 1 at the fence", {"gt": 0}),
    "stale_s": ("a BCI command older than this is stale (assistant at once)", {"gt": 0}),
    "min_confidence": ("a BCI confidence below this hands over to the assistant at once", {"ge": 0, "le": 1}),
    "threshold": ("switching threshold: above this score the assistant takes over", {"gt": 0}),
    "release": ("hysteresis: the brain may have control back once the score is below this", {"ge": 0}),
    "hard_threshold": ("score that overrides the brain's dwell", {"gt": 0}),
    "brain_dwell_s": ("minimum time the brain keeps control (unless the stream goes bad)", {"ge": 0}),
    "assistant_dwell_s": ("minimum time the assistant keeps control", {"ge": 0}),
    "full_authority_score": ("blend: at or below this score the brain may have full authority", {"ge": 0}),
    "zero_authority_score": ("blend: at or above this score the brain has none", {"gt": 0}),
    "alpha_max": ("blend: largest authority α the brain gets (1 = brain only)", {"ge": 0, "le": 1}),
    "rise_per_s": ("blend: α rises at most this fast per second (falls at once)", {"gt": 0}),
    "blend_heading_follow_s": ("blend: the brain's heading relaxes to the vehicle's over this time", {"gt": 0}),
    "fence_radius_m": ("geofence radius the arbiter scores against (keep equal to [safety] fence_radius_m)",
                       {"gt": 0}),
}


# ------------------------------------------------------------------------------------ validation

class _Where:
    """Formats 'FILE: [section] key = value: reason'."""

    def __init__(self, source: str) -> None:
        self.source = source

    def error(self, section: str, key: str | None, value: Any = None, reason: str = "") -> UserError:
        where = f"[{section}]" if section else ""
        if key is not None:
            where = f"{where} {key}".strip()
            if value is not _NOVALUE:
                where += f" = {_show(value)}"
        return UserError(f"{self.source}: {where}: {reason}")


_NOVALUE = object()


def _show(value: Any) -> str:
    if isinstance(value, str):
        return json.dumps(value)
    if isinstance(value, bool):
        return "true" if value else "false"
    if isinstance(value, float) and math.isnan(value):
        return "nan"
    if isinstance(value, (list, tuple)):
        return "[" + ", ".join(_show(v) for v in value) + "]"
    if isinstance(value, dict):
        return "{…}"
    return str(value)


def _rules(cls: type, f: dataclasses.Field) -> dict[str, Any]:
    if cls is SafetyConfig:
        return {"doc": _SAFETY_DOCS.get(f.name, ""), **_SAFETY_RULES.get(f.name, {})}
    if f.metadata:
        return dict(f.metadata)
    doc, rules = _CONTROL_DOCS.get(f.name, ("", {}))
    return {"doc": doc, **rules}


def _hints(cls: type) -> dict[str, Any]:
    """Resolved annotations of a dataclass, in its own module's namespace."""
    module = sys.modules.get(cls.__module__)
    return typing.get_type_hints(cls, globalns={**(vars(module) if module else {}), **globals()})


def _check_number(value: Any, kind: type, rules: Mapping[str, Any]) -> str | None:
    """None if ok, else the reason."""
    if isinstance(value, bool) or not isinstance(value, (int, float)):
        return f"expected {'an integer' if kind is int else 'a number'}"
    if kind is int and not isinstance(value, int):
        return "expected an integer"
    if not math.isfinite(value):
        return "must be a finite number"
    for op, text, ok in (("gt", ">", lambda a, b: a > b), ("ge", ">=", lambda a, b: a >= b),
                         ("lt", "<", lambda a, b: a < b), ("le", "<=", lambda a, b: a <= b)):
        if op in rules and not ok(value, rules[op]):
            return f"must be {text} {rules[op]:g}"
    return None


def _convert(value: Any, hint: Any, rules: Mapping[str, Any]) -> tuple[Any, str | None]:
    """(converted value, error reason or None) for one leaf value."""
    args = typing.get_args(hint)
    origin = typing.get_origin(hint)
    if origin in (typing.Union, getattr(__import__("types"), "UnionType", None)) and type(None) in args:
        (hint,) = [a for a in args if a is not type(None)]
        args, origin = typing.get_args(hint), typing.get_origin(hint)
    if isinstance(hint, type) and issubclass(hint, enum.Enum):
        choices = [m.value for m in hint]
        if isinstance(value, str) and value in choices:
            return hint(value), None
        return value, f"expected one of {', '.join(str(c) for c in choices)}"
    if hint is float:
        reason = _check_number(value, float, rules)
        return (float(value) if reason is None else value), reason
    if hint is int:
        return value, _check_number(value, int, rules)
    if hint is bool:
        return value, None if isinstance(value, bool) else "expected true or false"
    if hint is str:
        if not isinstance(value, str):
            return value, "expected a string"
        if rules.get("nonempty") and not value.strip():
            return value, "must not be empty"
        if "choices" in rules and value not in rules["choices"]:
            return value, f"expected one of {', '.join(rules['choices'])}"
        return value, None
    if origin is tuple:
        if not isinstance(value, (list, tuple)) or len(value) != len(args):
            return value, f"expected a list of {len(args)} numbers"
        out = []
        for item, item_hint in zip(value, args):
            conv, reason = _convert(item, item_hint, {})
            if reason:
                return value, f"list item {_show(item)}: {reason}"
            out.append(conv)
        return tuple(out), None
    raise TypeError(f"unsupported config type {hint!r}")


def _build(cls: type, data: Mapping[str, Any], section: str, where: _Where, base: Any = None) -> Any:
    """`base` (default: `cls()`) with the TOML table `data` applied, recursively; errors name section/key/value.

    Keys absent from the table keep `base`'s values, so nested defaults that differ from a class's own
    defaults (e.g. the vertical axis gains) survive a partial table.
    """
    if not isinstance(data, Mapping):
        raise where.error(section.rpartition(".")[0], section.rpartition(".")[2], data, "expected a table")
    base = cls() if base is None else base
    fields = {f.name: f for f in dataclasses.fields(cls)}
    hints = _hints(cls)
    kwargs: dict[str, Any] = {}
    for key, value in data.items():
        if key not in fields:
            known = ", ".join(fields)
            if section:
                raise where.error(section, key, _NOVALUE, f"unknown key (known: {known})")
            raise where.error(key, None, _NOVALUE, f"unknown section (known: {known})")
        f, hint = fields[key], hints[key]
        if dataclasses.is_dataclass(hint):
            sub = f"{section}.{key}" if section else key
            if not isinstance(value, Mapping):
                raise where.error(section, key, value, "expected a table")
            kwargs[key] = _build(hint, value, sub, where, getattr(base, key))
            continue
        if isinstance(value, Mapping):
            raise where.error(section, key, value, "expected a value, not a table")
        conv, reason = _convert(value, hint, _rules(cls, f))
        if reason:
            raise where.error(section, key, value, reason)
        kwargs[key] = conv
    merged = {name: kwargs[name] if name in kwargs else getattr(base, name) for name in fields}
    _cross_check(cls, merged, section, where)
    if not kwargs:
        return base
    try:
        return dataclasses.replace(base, **kwargs)
    except ValueError as exc:        # a consumer's own __post_init__ check (e.g. SafetyConfig)
        raise where.error(section, None, _NOVALUE, str(exc)) from None


def _cross_check(cls: type, v: Mapping[str, Any], section: str, where: _Where) -> None:
    """Rules that involve several keys of one section (`v`: the section's merged values)."""
    if cls is Config:
        track, safety = v["track"], v["safety"]
        if not safety.min_alt_m <= track.altitude_m <= safety.max_alt_m:
            raise where.error("track", "altitude_m", track.altitude_m,
                              f"must lie within [safety] min_alt_m..max_alt_m ({safety.min_alt_m:g}..{safety.max_alt_m:g})")
    elif cls is SafetyConfig:
        if not v["max_alt_m"] > v["min_alt_m"]:
            raise where.error(section, "max_alt_m", v["max_alt_m"], f"must be > min_alt_m ({v['min_alt_m']:g})")
        for name in ("fence_north_m", "fence_east_m"):
            lo, hi = v[name]
            if not hi - lo > 2 * v["fence_margin_m"]:
                raise where.error(section, name, [lo, hi], "expected [min, max] with max - min > "
                                  f"2 * fence_margin_m ({2 * v['fence_margin_m']:g})")
    elif cls.__name__ == "SwitchingConfig" and {"release", "threshold", "hard_threshold"} <= set(v):
        if not v["release"] < v["threshold"]:
            raise where.error(section, "release", v["release"], f"must be < threshold ({v['threshold']:g})")
        if not v["threshold"] <= v["hard_threshold"]:
            raise where.error(section, "hard_threshold", v["hard_threshold"],
                              f"must be >= threshold ({v['threshold']:g})")
    elif cls.__name__ == "BlendConfig" and {"full_authority_score", "zero_authority_score"} <= set(v):
        if not v["full_authority_score"] < v["zero_authority_score"]:
            raise where.error(section, "full_authority_score", v["full_authority_score"],
                              f"must be < zero_authority_score ({v['zero_authority_score']:g})")
    elif cls is SquareDims:
        if not v["side_m"] > 2 * v["corner_radius_m"]:
            raise where.error(section, "side_m", v["side_m"],
                              f"must exceed 2 * corner_radius_m ({2 * v['corner_radius_m']:g})")
    elif cls is BciSection and v["spec"] is not None:
        _check_bci_spec(v["spec"], section, where)
    elif cls is RerunSection:
        from gcs.sinks.rerun.mode import parse_rerun_mode   # light: gcs.sinks.rerun imports rerun only inside its worker

        try:
            parse_rerun_mode(v["mode"], flag="mode")
        except UserError as exc:
            raise where.error(section, "mode", v["mode"], str(exc).removeprefix("mode: ")) from None


def _check_bci_spec(spec: str, section: str, where: _Where) -> None:
    """The adapter name must be registered; its arguments are checked by the adapter when the flight starts."""
    from bci_adapters.registry import available, parse_spec

    try:
        name, _ = parse_spec(spec)
    except UserError as exc:
        raise where.error(section, "spec", spec, str(exc).removeprefix("--bci: ")) from None
    known = available()
    if name not in known:
        raise where.error(section, "spec", spec,
                          f"unknown adapter {name!r} (known: {', '.join(sorted(known)) or 'none installed'})")


# ---------------------------------------------------------------------------------------- public API

def load_config(path: str | Path | None) -> Config:
    """The config in `path` (TOML) merged over the defaults; `None` → the defaults. UserError on bad input."""
    if path is None:
        return Config()
    path = Path(path)
    try:
        text = path.read_bytes()
    except FileNotFoundError:
        raise UserError(f"{path}: config file not found") from None
    except OSError as exc:
        raise UserError(f"{path}: cannot read config file ({exc.strerror})") from None
    return loads_config(text, source=str(path))


def loads_config(text: str | bytes, source: str = "<config>") -> Config:
    """Parse TOML text (see `load_config`); `source` names it in errors."""
    where = _Where(source)
    if isinstance(text, bytes):
        try:
            text = text.decode("utf-8")
        except UnicodeDecodeError as exc:
            raise UserError(f"{source}: not UTF-8 text (byte {exc.start})") from None
    try:
        data = tomllib.loads(text)
    except tomllib.TOMLDecodeError as exc:
        raise UserError(f"{source}: TOML syntax error: {exc}") from None
    return _build(Config, data, "", where)


def to_dict(config: Any) -> dict[str, Any]:
    """Plain nested dict (tuples as lists, unset keys as None)."""
    out: dict[str, Any] = {}
    for f in dataclasses.fields(config):
        value = getattr(config, f.name)
        if dataclasses.is_dataclass(value):
            out[f.name] = to_dict(value)
        elif isinstance(value, tuple):
            out[f.name] = list(value)
        elif isinstance(value, enum.Enum):
            out[f.name] = value.value
        else:
            out[f.name] = value
    return out


def get(config: Config, dotted: str) -> Any:
    """The value at a dotted key, e.g. `get(cfg, "track.runway.radius_m")`."""
    obj: Any = config
    for part in dotted.split("."):
        obj = getattr(obj, part)
    return obj


def apply_overrides(config: Config, overrides: Mapping[str, Any], *, names: Mapping[str, str] | None = None,
                    source: str = "command line") -> Config:
    """A new Config with `overrides` (dotted key → value) applied on top: flags win over the file.

    Values that are None are skipped (an argparse flag left at default None does not override the file).
    Each value passes the same checks as the file; errors name `names[key]` (e.g. "--speed") when given,
    else `source` and the dotted key.
    """
    data = to_dict(config)
    names = names or {}
    for dotted, value in overrides.items():
        if value is None:
            continue
        parts = dotted.split(".")
        table = data
        for i, part in enumerate(parts[:-1]):
            if part not in table or not isinstance(table[part], dict):
                raise UserError(f"{source}: unknown config key {dotted!r}")
            table = table[part]
        if parts[-1] not in table or isinstance(table[parts[-1]], dict):
            raise UserError(f"{source}: unknown config key {dotted!r}")
        table[parts[-1]] = list(value) if isinstance(value, tuple) else value
    pruned = _prune_none(data)
    try:
        return _build(Config, pruned, "", _Where(source))
    except UserError as exc:
        # restate the error with the flag's name when the failing key came from a known flag
        msg = str(exc)
        for dotted, flag in names.items():
            section, _, key = dotted.rpartition(".")
            if overrides.get(dotted) is not None and f"[{section}] {key} " in msg + " ":
                reason = msg.split(": ", 2)[-1]
                raise UserError(f"{flag} {_show(overrides[dotted])}: {reason}") from None
        raise


def _prune_none(data: dict[str, Any]) -> dict[str, Any]:
    out = {}
    for k, v in data.items():
        if isinstance(v, dict):
            out[k] = _prune_none(v)
        elif v is not None:
            out[k] = v
    return out


# ------------------------------------------------------------------ adapters to the consumers' configs

def to_flight_config(config: Config, connect: Any = None) -> Any:
    """`gcs.flight.flight.FlightConfig` for this config (`connect` overrides `connection.url`, e.g. a LoopbackEnd)."""
    from gcs.flight.flight import FlightConfig
    from gcs.vehicle.session import SessionConfig

    c = config
    session = SessionConfig(link_timeout_s=c.connection.link_timeout_s, ack_timeout_s=c.connection.ack_timeout_s,
                            retries=c.connection.retries, telemetry_hz=c.connection.telemetry_hz,
                            status_hz=c.connection.status_hz)
    try:
        return FlightConfig(
            connect=c.connection.url if connect is None else connect, track=c.track.name,
            altitude_m=c.track.altitude_m, speed_m_s=c.track.speed_m_s, laps=c.track.laps,
            duration_s=c.flight.duration_s, control=c.flight.control, tlog=c.flight.tlog,
            link_policy=c.flight.link_policy, signal_action=c.flight.on_signal,
            heartbeat_timeout_s=c.connection.heartbeat_timeout_s, ready_timeout_s=c.flight.ready_timeout_s,
            arm_retry_s=c.flight.arm_retry_s, link_wait_s=c.flight.link_wait_s,
            land_timeout_s=c.flight.land_timeout_s, stream_hz=c.streamer.rate_hz, stale_s=c.streamer.stale_s,
            budget_bytes_s=c.streamer.link_budget_b_s, sysid=c.connection.sysid, compid=c.connection.compid,
            session=session, safety=c.safety, track_dims=c.track.dims())
    except ValueError as exc:
        raise UserError(f"config: {exc}") from None


def command_filter_kwargs(config: Config) -> dict[str, Any]:
    """Keyword arguments for `bci_adapters.hygiene.CommandFilter` from `[bci]`."""
    b = config.bci
    return {"max_age_s": b.max_age_s, "min_confidence": b.min_confidence, "dwell": b.dwell,
            "refractory_s": b.refractory_s}


def rerun_kwargs(config: Config) -> dict[str, Any]:
    """Keyword arguments for `gcs.sinks.rerun.RerunSink` from `[rerun]` (`RerunSink(**rerun_kwargs(cfg))`)."""
    r = config.rerun
    return {"mode": r.mode, "state_hz": r.state_hz, "setpoint_hz": r.setpoint_hz, "control_hz": r.control_hz,
            "authority_hz": r.control_hz, "path_hz": r.path_hz}


# dotted keys the standard `fly` flags map onto (argparse dest → dotted key), for the composition root
FLAG_KEYS: dict[str, str] = {
    "connect": "connection.url",
    "sysid": "connection.sysid",
    "heartbeat_timeout": "connection.heartbeat_timeout_s",
    "track": "track.name",
    "altitude": "track.altitude_m",
    "speed": "track.speed_m_s",
    "laps": "track.laps",
    "control": "flight.control",
    "duration": "flight.duration_s",
    "speedup": "flight.speedup",
    "link_policy": "flight.link_policy",
    "on_signal": "flight.on_signal",
    "tlog": "flight.tlog",
    "record": "flight.record",
    "summary_json": "flight.summary_json",
    "bci": "bci.spec",
    "stream_rate": "streamer.rate_hz",
    "rerun": "rerun.mode",
    "zenoh": "zenoh.endpoint",
    "log_file": "logging.file",
}


def config_from_args(args: argparse.Namespace, flag_keys: Mapping[str, str] = FLAG_KEYS) -> Config:
    """`load_config(args.config)` with every flag in `flag_keys` that is not None applied on top.

    For the file to matter, the flags must default to None (argparse `default=None`); the config's own
    defaults then fill in what neither sets.
    """
    config = load_config(getattr(args, "config", None))
    overrides = {dotted: getattr(args, dest) for dest, dotted in flag_keys.items() if hasattr(args, dest)}
    names = {dotted: "--" + dest.replace("_", "-") for dest, dotted in flag_keys.items()}
    return apply_overrides(config, overrides, names=names)


# ---------------------------------------------------------------------------------------- TOML out

def _toml_value(value: Any) -> str:
    if isinstance(value, enum.Enum):
        return _toml_value(value.value)
    if isinstance(value, bool):
        return "true" if value else "false"
    if isinstance(value, float):
        return repr(value) if math.isfinite(value) else ("nan" if math.isnan(value) else
                                                          ("inf" if value > 0 else "-inf"))
    if isinstance(value, int):
        return str(value)
    if isinstance(value, str):
        return json.dumps(value, ensure_ascii=False)
    if isinstance(value, (list, tuple)):
        return "[" + ", ".join(_toml_value(v) for v in value) + "]"
    raise TypeError(f"cannot write {value!r} as TOML")


CONTROLLER_DEFAULT_NOTE = "    # default from controllers"


def to_toml(config: Any, *, comments: bool = False, commented_sections: tuple[str, ...] = (),
            _section: str = "", _doc: str = "") -> str:
    """TOML text for `config` (loads back to an equal Config); unset keys are written as comments.

    Keys of `commented_sections` (and their sub-tables) are written commented out, marked as defaults:
    the example does that for `[control]`, whose defaults belong to the controllers package.
    """
    commented = any(_section == p or _section.startswith(p + ".") for p in commented_sections)
    lines: list[str] = []
    subs: list[tuple[str, Any, str]] = []
    cls = type(config)
    for f in dataclasses.fields(cls):
        value = getattr(config, f.name)
        doc = _rules(cls, f).get("doc", "")
        if dataclasses.is_dataclass(value):
            subs.append((f.name, value, doc))
            continue
        if comments and doc:
            lines.append(f"# {doc}")
        if value is None:
            example = _rules(cls, f).get("example")
            shown = _toml_value(example) if comments and example is not None else "(unset)"
            lines.append(f"# {f.name} = {shown}" + ("    # unset by default" if comments else ""))
        elif commented:
            lines.append(f"# {f.name} = {_toml_value(value)}{CONTROLLER_DEFAULT_NOTE}")
        else:
            lines.append(f"{f.name} = {_toml_value(value)}")
    blocks: list[str] = []
    if _section:
        header = ([f"# --- {_doc}"] if comments and _doc else []) + [f"[{_section}]"]
        blocks.append("\n".join(header + lines))
    elif lines:
        blocks.append("\n".join(lines))
    for name, value, doc in subs:
        blocks.append(to_toml(value, comments=comments, commented_sections=commented_sections,
                              _section=f"{_section}.{name}" if _section else name, _doc=doc).rstrip("\n"))
    return "\n\n".join(blocks) + "\n"


EXAMPLE_HEADER = """\
# brainpilot configuration (TOML). Every key is optional: a missing key keeps the default shown here.
# Use it with `brainpilot fly --config FILE` (flags override the file) and check the result with
# `brainpilot config show --config FILE`. Unknown sections/keys and bad values are rejected with one line.
# Frames: local NED around home, metres, seconds. Keys that are unset by default are shown commented out,
# with an example value.
# The [control] keys are shown commented out: their defaults are the controllers package's own
# (controllers.shared.ControlConfig) and follow it; uncomment a key to override it.
# Regenerate: python -m gcs.app.config example > docs/brainpilot.example.toml
"""


def example_toml() -> str:
    """The commented example config (all defaults)."""
    return EXAMPLE_HEADER + "\n" + to_toml(Config(), comments=True, commented_sections=("control",))


# ---------------------------------------------------------------------------------------- command

def configure(parser: argparse.ArgumentParser) -> None:
    """`brainpilot config show [--config FILE] [--set KEY=VALUE]... [--json]`."""
    sub = parser.add_subparsers(dest="config_command", metavar="ACTION")
    sub.required = True
    show = sub.add_parser("show", help="print the effective configuration (defaults < file < --set)",
                          description="Print the effective configuration: the defaults, overridden by "
                                      "--config FILE, overridden by each --set.")
    show.add_argument("--config", metavar="FILE", default=None, help="configuration file (TOML)")
    show.add_argument("--set", metavar="KEY=VALUE", action="append", default=[], dest="set_values",
                      help="override a dotted key, e.g. --set track.speed_m_s=5 (VALUE is TOML: "
                           "numbers, true/false, \"strings\", [lists]; bare words are strings); repeatable")
    show.add_argument("--json", action="store_true", help="print JSON instead of TOML")
    example = sub.add_parser("example", help="print the commented example configuration",
                             description="Print the commented example configuration (all defaults).")
    del example


def parse_set(items: list[str]) -> dict[str, Any]:
    """['a.b=3', 'c.d=word'] → {'a.b': 3, 'c.d': 'word'}; UserError naming --set on malformed items."""
    out: dict[str, Any] = {}
    for item in items:
        key, sep, raw = item.partition("=")
        key = key.strip()
        if not sep or not key:
            raise UserError(f"--set {item!r}: expected KEY=VALUE, e.g. track.speed_m_s=5")
        raw = raw.strip()
        try:
            value = tomllib.loads(f"v = {raw}")["v"]
        except tomllib.TOMLDecodeError:
            value = raw
        out[key] = value
    return out


def run(args: argparse.Namespace) -> int:
    if args.config_command == "example":
        sys.stdout.write(example_toml())
        return 0
    config = load_config(args.config)
    sets = parse_set(args.set_values)
    config = apply_overrides(config, sets, names={k: f"--set {k}" for k in sets}, source="--set")
    if args.json:
        print(json.dumps(to_dict(config), indent=2, allow_nan=True))
    else:
        sys.stdout.write(to_toml(config))
    return 0


if __name__ == "__main__":
    if sys.argv[1:] == ["example"]:
        sys.stdout.write(example_toml())
    else:
        print("usage: python -m gcs.app.config example", file=sys.stderr)
        sys.exit(2)
