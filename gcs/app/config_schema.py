"""What the brainpilot configuration is: every section, key, default, rule and doc line, as one tree.

Owns: the frozen section types the config owns (`ConnectionConfig`, `FlightSection`, `TrackSection`, …) and
`Config`, the tree whose other sections are the consumers' own stdlib dataclasses — `[safety]` is
`gcs.flight.safety.SafetyConfig`, `[control]` is `controllers.shared.ControlConfig` (with its nested controller
configs) — plus the docs and value rules of those consumer types, kept here so the consumers stay
library-free, and the rules that span several keys (`CROSS_RULES`).
One place per default: a key that feeds a consumer takes the consumer's own default (`FlightConfig`,
`SessionConfig`, `CommandFilter`, `SafetyConfig`, `ControlConfig`); only keys no consumer defaults are
defined here. Rules are plain data (`gt`/`ge`/`lt`/`le`, `choices`, `nonempty`, `check`, `example`, and `words` for
a `float | str` key: a number within the bounds or one of these words) that
`gcs.app.config_model` turns into pydantic validators and the JSON Schema.
Must not: import pydantic (`gcs.app.config_model` does), read files, open connections, or read clocks.
"""

from __future__ import annotations

import dataclasses
import inspect
import math
from collections.abc import Callable
from dataclasses import dataclass, field
from typing import Any

from bci_adapters.hygiene import CommandFilter
from controllers.arbiter import BlendConfig, SwitchingConfig
from controllers.reliability import ReliabilityConfig
from controllers.shared import ControlConfig
from controllers.trajectory import TRACK_NAMES
from gcs.core.errors import UserError
from gcs.flight.flight import FlightConfig
from gcs.flight.safety import SafetyConfig
from gcs.flight.streamer import MIN_RATE_HZ
from gcs.flight.supervision import LinkPolicy, SignalAction
from gcs.sinks.zenoh.payloads import DEFAULT_VEHICLE
from gcs.vehicle.preflight import PreflightMode
from gcs.vehicle.session import SessionConfig

TRACKS = TRACK_NAMES
CONTROLS = ("autopilot", "auto", "brain", "shared", "blend")
TURNS = ("right", "left")
LOG_LEVELS = ("debug", "info", "warning", "error")


def default_of(owner: Any, name: str) -> Any:
    """The default a consumer declares for `name`: a dataclass field's, or a keyword argument's of a callable."""
    if dataclasses.is_dataclass(owner):
        f = {f.name: f for f in dataclasses.fields(owner)}[name]
        if f.default_factory is not dataclasses.MISSING:
            return f.default_factory()
        return f.default
    return inspect.signature(owner).parameters[name].default


def _f(default: Any, doc: str, **rules: Any) -> Any:
    """A config field: default, one-line doc (the comment in the example, the description in the schema)
    and rules: gt/ge/lt/le bounds, choices, nonempty, check (value -> reason or None), example (for keys
    whose default is unset), words (a `float | str` key: the words it takes besides a number)."""
    if isinstance(default, (list, dict)):
        raise TypeError("use tuples for sequence defaults")
    return field(default=default, metadata={"doc": doc, **rules})


def _sub(cls: type, doc: str) -> Any:
    return field(default_factory=cls, metadata={"doc": doc})


def _check_rerun_mode(value: str) -> str | None:
    from gcs.sinks.rerun.mode import parse_rerun_mode  # pure: no rerun import

    try:
        parse_rerun_mode(value, flag="mode")
    except UserError as exc:
        return str(exc).removeprefix("mode: ")
    return None


def _check_bci_spec(spec: str) -> str | None:
    """The adapter name must be registered; its arguments are checked by the adapter when the flight starts."""
    from bci_adapters.registry import available, parse_spec

    try:
        name, _ = parse_spec(spec)
    except UserError as exc:
        return str(exc).removeprefix("--bci: ")
    known = available()
    if name not in known:
        return f"unknown adapter {name!r} (known: {', '.join(sorted(known)) or 'none installed'})"
    return None


_FC, _SC, _CF = FlightConfig, SessionConfig, CommandFilter


# --------------------------------------------------------------------------------------- sections


@dataclass(frozen=True, slots=True)
class ConnectionConfig:
    url: str = _f(
        "udpin:0.0.0.0:14540",
        "vehicle link (--connect): udpin:H:P, udpout:H:P, tcp:H:P, DEVICE,BAUD, udpin://, tcp://, serial://",
        nonempty=True,
    )
    sysid: int = _f(
        default_of(_FC, "sysid"),
        "our MAVLink system id (ArduPilot's GCS failsafe only counts SYSID_MYGCS, default 255)",
        ge=1,
        le=255,
    )
    compid: int = _f(
        default_of(_FC, "compid"), "our MAVLink component id (190 = MAV_COMP_ID_MISSIONPLANNER)", ge=1, le=255
    )
    heartbeat_timeout_s: float = _f(
        default_of(_FC, "heartbeat_timeout_s"), "give up when no vehicle heartbeat arrives within this", gt=0
    )
    link_timeout_s: float = _f(default_of(_SC, "link_timeout_s"), "vehicle silence that counts as link loss", gt=0)
    ack_timeout_s: float = _f(default_of(_SC, "ack_timeout_s"), "COMMAND_ACK wait per try", gt=0)
    retries: int = _f(default_of(_SC, "retries"), "command retries after the first try", ge=0, le=100)
    telemetry_hz: float = _f(
        default_of(_SC, "telemetry_hz"), "requested LOCAL_POSITION_NED / ATTITUDE rate", gt=0, le=200
    )
    status_hz: float = _f(
        default_of(_SC, "status_hz"), "requested SYS_STATUS / GPS / EXTENDED_SYS_STATE rate", gt=0, le=50
    )


@dataclass(frozen=True, slots=True)
class FlightSection:
    control: str = _f(
        default_of(_FC, "control"),
        "control mode (--control): autopilot | auto | brain | shared | blend",
        choices=CONTROLS,
    )
    duration_s: float | None = _f(
        default_of(_FC, "duration_s"),
        "end the flight after this long on the track (--duration; required for hover)",
        gt=0,
        example=120.0,
    )
    speedup: float | str = _f(
        1.0,
        'run every GCS timer this many times faster (--speedup; match the simulator), or "auto": follow the '
        "vehicle's measured clock",
        gt=0,
        words=("auto",),
    )
    # on for `brainpilot fly` (a real vehicle wants its own fence too); FlightConfig's default is off, so
    # flights built in code (the experiment, the demo, tests) leave the vehicle's fence alone unless asked
    autopilot_fence: bool = _f(
        True,
        "before arming, upload [safety]'s fence enlarged by autopilot_fence_margin_m to the autopilot "
        "(mission protocol), enable it, read it back and compare (--autopilot-fence on|off)",
    )
    link_policy: str = _f(
        str(default_of(_FC, "link_policy")), "after a link loss: resume | abort", choices=tuple(map(str, LinkPolicy))
    )
    on_signal: str = _f(
        str(default_of(_FC, "signal_action")),
        "what Ctrl-C / SIGTERM does before exit: land | hold",
        choices=tuple(map(str, SignalAction)),
    )
    ready_timeout_s: float = _f(
        default_of(_FC, "ready_timeout_s"),
        "wait this long for the vehicle to be ready (estimator, home, armable)",
        gt=0,
    )
    arm_retry_s: float = _f(default_of(_FC, "arm_retry_s"), "keep retrying boot-time arming refusals this long", ge=0)
    preflight: str = _f(
        str(PreflightMode.WARN),
        "the preflight audit before arming (--preflight): warn (log what fails, fly) | require (refuse to arm "
        "on any fail) | off; hard faults always refuse (`brainpilot preflight` shows the table)",
        choices=tuple(map(str, PreflightMode)),
    )
    link_wait_s: float = _f(
        default_of(_FC, "link_wait_s"), "after a link loss: how long to wait for the link to come back", gt=0
    )
    land_timeout_s: float = _f(
        default_of(_FC, "land_timeout_s"),
        "after LAND: how long to wait for touchdown and disarm, from the last 0.5 m of descent",
        gt=0,
    )
    tlog: str | None = _f(
        default_of(_FC, "tlog"), "write a .tlog of both directions to this file (--tlog)", example="flight.tlog"
    )
    record: str | None = _f(None, "record the session to this file (--record)", example="session.jsonl")
    summary_json: str | None = _f(None, "write the flight summary as JSON (--summary-json)", example="summary.json")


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
    name: str = _f(default_of(_FC, "track"), "track (--track): runway | hover | line | square", choices=TRACKS)
    altitude_m: float = _f(default_of(_FC, "altitude_m"), "altitude above home (--altitude)", gt=0)
    speed_m_s: float = _f(default_of(_FC, "speed_m_s"), "reference cruise speed (--speed)", gt=0)
    laps: int = _f(default_of(_FC, "laps"), "laps of a closed track (--laps)", ge=1)
    heading_deg: float = _f(0.0, "heading of the first straight, degrees from north", ge=-360, le=360)
    start_ne_m: tuple[float, float] = _f((0.0, 0.0), "start point north, east of home (m)")
    runway: RunwayDims = _sub(RunwayDims, "the paper's runway: two straights and two semicircles")
    line: LineDims = _sub(LineDims, "a straight line")
    square: SquareDims = _sub(SquareDims, "a square with rounded corners")

    def dims(self) -> dict[str, Any]:
        """Keyword arguments for `controllers.trajectory.make_track(name, altitude_m, **dims)`."""
        out: dict[str, Any] = {"heading_rad": math.radians(self.heading_deg), "start_ne_m": self.start_ne_m}
        sub: Any = {"runway": self.runway, "line": self.line, "square": self.square}.get(self.name)
        if sub is not None:
            out.update(dataclasses.asdict(sub))
        return out


@dataclass(frozen=True, slots=True)
class BciSection:
    spec: str | None = _f(
        None,
        "BCI source (--bci), e.g. sim:accuracy=0.8,period=1.0,latency=0.3,seed=0, "
        "lsl:name=NAME, replay:FILE, keyboard, zenoh:KEYEXPR",
        check=_check_bci_spec,
        example="sim:accuracy=0.8,period=1.0,latency=0.3,seed=0",
    )
    max_age_s: float = _f(
        default_of(_CF, "max_age_s"), "a command older than this is stale (the assistant takes over)", gt=0
    )
    min_confidence: float = _f(
        default_of(_CF, "min_confidence"), "commands below this confidence are dropped", ge=0, le=1
    )
    dwell: int = _f(
        default_of(_CF, "dwell"), "identical consecutive decisions needed before a new command is accepted", ge=1
    )
    refractory_s: float = _f(default_of(_CF, "refractory_s"), "minimum time between two accepted command changes", ge=0)


@dataclass(frozen=True, slots=True)
class StreamerSection:
    rate_hz: float = _f(
        default_of(_FC, "stream_hz"),
        f"setpoint rate (--stream-rate); PX4 leaves offboard below {MIN_RATE_HZ:g} Hz",
        ge=MIN_RATE_HZ,
        le=200,
    )
    stale_s: float = _f(default_of(_FC, "stale_s"), "a newest setpoint older than this becomes hold-at-position", gt=0)
    link_budget_b_s: float | None = _f(
        default_of(_FC, "budget_bytes_s"),
        "uplink budget in bytes/s that bounds the rate (65 B per setpoint); e.g. 1500 on a 57600-baud radio",
        gt=0,
        example=1500.0,
    )


@dataclass(frozen=True, slots=True)
class LinkSection:
    radio_adaptive: bool = _f(
        default_of(_SC, "radio_adaptive"),
        "slow the setpoints and the telemetry asked for as the telemetry radio's buffer fills (RADIO_STATUS txbuf, "
        "ArduPilot's law; docs/radio.md) (--radio-adapt on|off)",
    )


@dataclass(frozen=True, slots=True)
class RerunSection:
    mode: str = _f("off", "--rerun: spawn | connect[=URL] | save=FILE | off (or '+'-joined)", check=_check_rerun_mode)
    state_hz: float = _f(10.0, "vehicle pose rate in the recording (Rerun costs CPU: keep it modest)", gt=0)
    setpoint_hz: float = _f(10.0, "setpoint rate in the recording", gt=0)
    control_hz: float = _f(10.0, "controller diagnostics and authority rate in the recording", gt=0)
    path_hz: float = _f(2.0, "flown-path refresh rate", gt=0)


@dataclass(frozen=True, slots=True)
class ZenohSection:
    endpoint: str | None = _f(None, "--zenoh: publish telemetry to this endpoint", example="tcp/127.0.0.1:7447")
    vehicle: str = _f(DEFAULT_VEHICLE, "key prefix: brainpilot/<vehicle>/...", nonempty=True)


@dataclass(frozen=True, slots=True)
class LoggingSection:
    # `brainpilot fly` is the one command that reads this section; its console starts at warnings (the live
    # status shows the rest), so that is the default `config show` reports and `fly` uses
    level: str = _f(
        "warning",
        "console log level of `brainpilot fly`: debug | info | warning | error (-v / -q "
        "shift it; the live status shows the rest)",
        choices=LOG_LEVELS,
    )
    file: str | None = _f(None, "also log (at debug level) to this file (--log-file)", example="brainpilot.log")


@dataclass(frozen=True, slots=True)
class Config:
    connection: ConnectionConfig = _sub(ConnectionConfig, "the MAVLink link")
    flight: FlightSection = _sub(FlightSection, "the flight")
    track: TrackSection = _sub(TrackSection, "the track and its reference")
    control: ControlConfig = _sub(
        ControlConfig, "the control law: fuzzy-PID assistant, BCI intents, arbiters (controllers.shared.ControlConfig)"
    )
    bci: BciSection = _sub(BciSection, "the BCI source and command hygiene")
    safety: SafetyConfig = _sub(
        SafetyConfig, "safety envelope and geofence (around home, local NED); the arbiters score against this fence too"
    )
    streamer: StreamerSection = _sub(StreamerSection, "setpoint stream")
    link: LinkSection = _sub(LinkSection, "the telemetry radio on the link")
    rerun: RerunSection = _sub(RerunSection, "Rerun recording / live view")
    zenoh: ZenohSection = _sub(ZenohSection, "zenoh telemetry out")
    logging: LoggingSection = _sub(LoggingSection, "logging")


# ------------------------------------------------------------- docs and rules of the consumers' types

# [safety] = gcs.flight.safety.SafetyConfig, by field name
_SAFETY_RULES: dict[str, tuple[str, dict[str, Any]]] = {
    "fence": ("geofence shape: cylinder | box | none", {"choices": ("cylinder", "box", "none")}),
    "fence_radius_m": ("cylinder radius around home", {"gt": 0}),
    "fence_north_m": ("box extent north [min, max] (m from home)", {}),
    "fence_east_m": ("box extent east [min, max] (m from home)", {}),
    "fence_margin_m": ("braking starts this far inside the fence", {"gt": 0}),
    "brake_decel_m_s2": ("deceleration assumed when braking before the fence", {"gt": 0}),
    "max_alt_m": ("ceiling above home", {"gt": 0}),
    "min_alt_m": ("floor above home while airborne", {}),
    "max_speed_xy_m_s": ("horizontal speed limit", {"gt": 0}),
    "max_speed_up_m_s": ("climb rate limit", {"gt": 0}),
    "max_speed_down_m_s": ("descent rate limit", {"gt": 0}),
    "return_gain_1_s": ("inward speed per metre beyond the braking line", {"gt": 0}),
    "max_lead_s": ("a position setpoint leads the vehicle by at most the speed limit times this (s)", {"gt": 0}),
    "autopilot_fence_margin_m": (
        "the autopilot's own fence (uploaded before arming, [flight] autopilot_fence) is this fence and "
        "max_alt_m enlarged by this margin",
        {"gt": 0},
    ),
    "autopilot_fence_action": (
        "what the autopilot does on a breach of its fence: warn | hold | rtl | land | terminate "
        "(PX4 GF_ACTION; ArduPilot FENCE_ACTION, which has no terminate: hold is its brake)",
        {"choices": ("warn", "hold", "rtl", "land", "terminate")},
    ),
}

# [control] and below = controllers.shared.ControlConfig and the controllers' own config dataclasses, by field
# name (the same name means the same thing in each of them, e.g. kp of either axis)
_CONTROL_RULES: dict[str, tuple[str, dict[str, Any]]] = {
    "kp": ("base proportional gain Kp0 ((m/s) per m)", {"ge": 0}),
    "ki": ("base integral gain Ki0 ((m/s) per m·s)", {"ge": 0}),
    "kd": ("base derivative gain Kd0 ((m/s) per m/s)", {"ge": 0}),
    "alpha_p": ("fuzzy scaling αp: Kp = Kp0 + αp·ΔKp (ΔKp in [-3, 3])", {"ge": 0}),
    "alpha_i": ("fuzzy scaling αi: Ki = Ki0 + αi·ΔKi", {"ge": 0}),
    "alpha_d": ("fuzzy scaling αd: Kd = Kd0 + αd·ΔKd", {"ge": 0}),
    "e_max_m": ("quantization: |e| that maps onto the edge of [-3, 3] (factor ke = 3 / e_max_m)", {"gt": 0}),
    "ec_max_m_s": ("quantization: |ec| that maps onto the edge of [-3, 3] (factor kec = 3 / ec_max_m_s)", {"gt": 0}),
    "correction_max_m_s": ("limit of the PID part of the velocity command", {"gt": 0}),
    "integral_max_m_s": ("limit of the integral term", {"ge": 0}),
    "max_speed_xy_m_s": ("horizontal speed limit of the velocity command", {"gt": 0}),
    "max_speed_z_m_s": ("vertical speed limit of the velocity command", {"gt": 0}),
    "velocity_feedforward": ("add the reference velocity to the PID output", {}),
    "acceleration_feedforward": ("send the reference acceleration (centripetal on arcs) as feed-forward", {}),
    "d_filter_tau_s": ("time constant of the derivative low-pass", {"ge": 0}),
    "bumpless_tau_s": (
        "hand-over: the offset to the PID's own command decays with this time constant (0 = none)",
        {"ge": 0},
    ),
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
    "heading_limit_rad": ("heading error (course over ground vs the path) that scores 1", {"gt": 0}),
    "speed_ok_m_s": ("the speed component of the score grows from 0 at this speed …", {"ge": 0}),
    "speed_limit_m_s": ("… to 1 at this speed", {"gt": 0}),
    "fence_near_m": (
        "the fence component grows from 0 this far inside the [safety] fence to 1 at the fence",
        {"gt": 0},
    ),
    "stale_s": ("a BCI command older than this is stale (assistant at once)", {"gt": 0}),
    "min_confidence": ("a BCI confidence below this hands over to the assistant at once", {"ge": 0, "le": 1}),
    "threshold": ("switching threshold: above this score the assistant takes over", {"gt": 0}),
    "release": ("hysteresis: the brain may have control back once the score is below this", {"ge": 0}),
    "hard_threshold": ("score that overrides the brain's dwell", {"gt": 0}),
    "brain_dwell_s": ("minimum time the brain keeps control (unless the stream goes bad)", {"ge": 0}),
    "assistant_dwell_s": ("minimum time the assistant keeps control", {"ge": 0}),
    "judge": (
        "shared: what the switching judges: current (the flight status now, the paper's rule) | predicted "
        "(where the brain's command takes the vehicle horizon_s ahead)",
        {},
    ),
    "horizon_s": ("judge = predicted: how far ahead the brain's command is judged", {"ge": 0}),
    "response_tau_s": ("judge = predicted: the vehicle's velocity lag the prediction assumes", {"ge": 0}),
    "handover_ramp_s": (
        "shared: alpha ramps over this time at a hand-over, mixing the two commands (0 = the paper's switch)",
        {"ge": 0},
    ),
    "adapt": (
        "shared: off (the settings as configured) | reliability (threshold and release lower, assistant dwell "
        "longer for an operator whose recent commands led out of the corridor: [control.switching.reliability])",
        {},
    ),
    "reliability": ("adapt = reliability: the operator's reliability estimate (controllers.reliability)", {}),
    "memory": ("commands the reliability estimate remembers (each moves it 1/memory of the way)", {"ge": 1}),
    "reliable": ("reliability at or above which the configured settings hold (adaptation 0)", {"ge": 0, "le": 1}),
    "unreliable": ("reliability at or below which the adaptation is full (must be < reliable)", {"ge": 0, "le": 1}),
    "threshold_scale": ("full adaptation: threshold and release times this", {"gt": 0, "le": 1}),
    "dwell_scale": ("full adaptation: the assistant's dwell times this", {"ge": 1}),
    "brain_dwell_scale": (
        "full adaptation: the brain's dwell times this (it loses command sooner)",
        {"ge": 0, "le": 1},
    ),
    "evidence": (
        "how a command is judged: leads_out (bad when it leads past the threshold, further out than now) | agrees "
        "(good when it leads within margin of the best command of the vocabulary)",
        {},
    ),
    "margin": ("evidence = agrees: a command scoring at most this above the best command's agrees", {"ge": 0}),
    "full_authority_score": ("blend: at or below this score the brain may have full authority", {"ge": 0}),
    "zero_authority_score": ("blend: at or above this score the brain has none", {"gt": 0}),
    "alpha_max": ("blend: largest authority α the brain gets (1 = brain only)", {"ge": 0, "le": 1}),
    "rise_per_s": ("blend: α rises at most this fast per second (falls at once)", {"gt": 0}),
    "blend_heading_follow_s": ("blend: the brain's heading relaxes to the vehicle's over this time", {"gt": 0}),
    "position": ("the assistant: fuzzy-PID position controller (controllers.fuzzy_pid)", {}),
    "horizontal": ("north and east axes", {}),
    "vertical": ("down axis", {}),
    "base": ("base PID gains of the axis", {}),
    "intents": ("what BCI commands mean in flight (controllers.intents)", {}),
    "switching": ("shared: switching between brain and assistant (controllers.arbiter)", {}),
    "blending": ("blend: weighted mix of brain and assistant (controllers.arbiter)", {}),
    "score": ("how far off the flight is: each component scores 1 at its limit", {}),
}

# keys that existed once: a config that still sets one gets this instead of "unknown key"
REMOVED: dict[str, str] = {
    "control.fence_radius_m": "removed: the arbiters score against the safety fence; "
    "set [safety] fence_radius_m instead",
}


def rules_of(cls: type, f: dataclasses.Field) -> dict[str, Any]:
    """Doc and rules of one field: the metadata of the config's own sections, the tables for consumer types."""
    if f.metadata:
        return dict(f.metadata)
    table = _SAFETY_RULES if cls is SafetyConfig else _CONTROL_RULES
    doc, rules = table.get(f.name, ("", {}))
    return {"doc": doc, **rules}


# ------------------------------------------------------------------------- rules across several keys
# each takes the section (its values validated) and returns None or (key, value, reason); the key is
# relative to the section (dotted for a key of a sub-table)

Problem = tuple[str, Any, str] | None


def _config_rules(c: Any) -> Problem:
    track, safety = c.track, c.safety
    if not safety.min_alt_m <= track.altitude_m <= safety.max_alt_m:
        return (
            "track.altitude_m",
            track.altitude_m,
            f"must lie within [safety] min_alt_m..max_alt_m ({safety.min_alt_m:g}..{safety.max_alt_m:g})",
        )
    return None


def _safety_rules(s: Any) -> Problem:
    if not s.max_alt_m > s.min_alt_m:
        return "max_alt_m", s.max_alt_m, f"must be > min_alt_m ({s.min_alt_m:g})"
    for name in ("fence_north_m", "fence_east_m"):
        lo, hi = getattr(s, name)
        if not hi - lo > 2 * s.fence_margin_m:
            return name, [lo, hi], f"expected [min, max] with max - min > 2 * fence_margin_m ({2 * s.fence_margin_m:g})"
    return None


def _switching_rules(s: Any) -> Problem:
    if not s.release < s.threshold:
        return "release", s.release, f"must be < threshold ({s.threshold:g})"
    if not s.threshold <= s.hard_threshold:
        return "hard_threshold", s.hard_threshold, f"must be >= threshold ({s.threshold:g})"
    return None


def _reliability_rules(r: Any) -> Problem:
    if not r.unreliable < r.reliable:
        return "unreliable", r.unreliable, f"must be < reliable ({r.reliable:g})"
    return None


def _blend_rules(b: Any) -> Problem:
    if not b.full_authority_score < b.zero_authority_score:
        return (
            "full_authority_score",
            b.full_authority_score,
            f"must be < zero_authority_score ({b.zero_authority_score:g})",
        )
    return None


def _square_rules(s: Any) -> Problem:
    if not s.side_m > 2 * s.corner_radius_m:
        return "side_m", s.side_m, f"must exceed 2 * corner_radius_m ({2 * s.corner_radius_m:g})"
    return None


CROSS_RULES: dict[type, Callable[[Any], Problem]] = {
    Config: _config_rules,
    SafetyConfig: _safety_rules,
    SwitchingConfig: _switching_rules,
    ReliabilityConfig: _reliability_rules,
    BlendConfig: _blend_rules,
    SquareDims: _square_rules,
}
