"""Rerun live view and recording of a flight — the only module that imports rerun.

Owns: one explicit `rerun.RecordingStream` (never rerun's global one), the entity layout, the shipped
blueprint (`build_blueprint`, saved as `docs/brainpilot.rbl`) and the NED → viewer convention (the world
entity carries `ViewCoordinates.FRD`: x north/forward, y east/right, z down, so "up" looks up).

Off the control path: every `RerunSink.log_*` method is cheap and non-blocking. It rate-limits on the
caller's thread (a few float compares), then appends a small tuple to a bounded queue; one worker thread
owns the recording stream, opens the sinks (spawning a viewer or connecting can take seconds), and does all
rerun calls. The worker is not woken per row: it wakes every `flush_period_s` (0.5 s with a viewer, 2 s when
only saving a file; at once on close or when the queue passes half full), collects the temporal rows of each
entity (scalars, poses, points, arrows, text) and sends them with one columnar `send_columns` call on both
timelines; static items and line strips are logged one by one (and a batch that fails to convert falls back to
row by row). When the queue is full the oldest item is dropped and counted. Any exception inside the sink is
caught and logged once per method; a viewer that is absent, slow or crashes never reaches the flight.

Time: every row is stamped on two timelines: `vehicle_time` (seconds on the vehicle clock, from
`VehicleState.time_boot_ms`; session timestamps `t_s` are mapped onto it with the offset learnt from the
newest state samples) and `session_time` (the session clock `t_s` itself, also used before the first
state sample). Must not: read a clock, await anything in a `log_*` method, or raise into the caller.

Entities (see `ENTITIES`): `world/track`, `world/geofence`, `world/flown_path/<k>` (decimated path in
segments of <= `path_segment_points` points), `world/vehicle` (pose) with the static quadrotor glyph
`world/vehicle/glyph`, `world/setpoint/{position,velocity}`; `plots/tracking/{cross_track_m,altitude_error_m}`,
`plots/velocity/<axis>/{measured,setpoint,controller}`, `plots/gains/{kp,ki,kd}` (one series per axis),
`plots/authority/{alpha,brain,score}`, `plots/bci/confidence`; text events `events/{authority,bci,vehicle,log}`.
"""
from __future__ import annotations

import asyncio
import collections
import contextlib
import functools
import logging
import math
import re
import threading
from collections.abc import Iterable, Mapping, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from gcs.core.errors import UserError
from gcs.core.types import Authority, BciCommand, Setpoint, SetpointFrame, VehicleState

log = logging.getLogger(__name__)

APPLICATION_ID = "brainpilot"
VEHICLE_TIMELINE = "vehicle_time"
SESSION_TIMELINE = "session_time"
DEFAULT_CONNECT_URL = "rerun+http://127.0.0.1:9876/proxy"
BLUEPRINT_PATH = Path(__file__).resolve().parents[2] / "docs" / "brainpilot.rbl"
AXES = ("north", "east", "down")

ENTITIES = {
    "track": "world/track",
    "geofence": "world/geofence",
    "flown_path": "world/flown_path",
    "vehicle": "world/vehicle",
    "glyph": "world/vehicle/glyph",
    "setpoint_position": "world/setpoint/position",
    "setpoint_velocity": "world/setpoint/velocity",
    "cross_track": "plots/tracking/cross_track_m",
    "altitude_error": "plots/tracking/altitude_error_m",
    "velocity": "plots/velocity",
    "gains": "plots/gains",
    "alpha": "plots/authority/alpha",
    "brain": "plots/authority/brain",
    "score": "plots/authority/score",
    "confidence": "plots/bci/confidence",
    "authority_events": "events/authority",
    "bci_events": "events/bci",
    "vehicle_events": "events/vehicle",
    "log_events": "events/log",
}

_COLORS = {
    "track": (120, 120, 120), "path": (30, 144, 255), "setpoint": (255, 165, 0), "fence": (220, 50, 50),
    "arms": (40, 40, 40), "rotors": (90, 90, 220), "heading": (230, 30, 30),
    "measured": (30, 144, 255), "setpoint_series": (255, 165, 0), "controller": (60, 179, 113),
}
# temporal rows of these kinds are batched per entity and sent with `send_columns` every flush period
# (each send costs ~0.3-0.5 ms of CPU whatever its row count, so fewer, longer batches are cheaper)
LIVE_FLUSH_PERIOD_S = 0.5         # a viewer is attached (spawn/connect): it lags by up to this
FILE_FLUSH_PERIOD_S = 2.0         # save=FILE only: nobody watches live
_COLUMNAR_KINDS = frozenset({"scalar", "pose", "points", "arrow", "text"})


# --------------------------------------------------------------------------------------------- mode

@dataclass(frozen=True, slots=True)
class RerunMode:
    """Where the recording goes: any combination of a spawned viewer, a viewer URL and a file."""

    spawn: bool = False
    connect_url: str | None = None
    save_path: str | None = None

    @property
    def enabled(self) -> bool:
        return self.spawn or self.connect_url is not None or self.save_path is not None

    def __str__(self) -> str:
        parts = (["spawn"] if self.spawn else []) + ([f"connect={self.connect_url}"] if self.connect_url else []) \
            + ([f"save={self.save_path}"] if self.save_path else [])
        return "+".join(parts) or "off"


def parse_rerun_mode(text: str, flag: str = "--rerun") -> RerunMode:
    """Parse `spawn | connect[=URL] | save=FILE | off`, or several joined by '+' (e.g. `spawn+save=a.rrd`).

    Raises UserError naming `flag` and the bad part.
    """
    text = (text or "").strip()
    if text in ("", "off", "none"):
        return RerunMode()
    spawn, url, path = False, None, None
    # '+' joins modes, but URLs contain it too (rerun+http://…): split only before a mode keyword
    for part in re.split(r"\+(?=(?:spawn|connect|save|off)\b)", text):
        key, _, value = part.strip().partition("=")
        key = key.strip()
        if key == "spawn" and not value:
            spawn = True
        elif key == "connect":
            url = value.strip() or DEFAULT_CONNECT_URL
            if "://" not in url:
                raise UserError(f"{flag}: connect URL must look like {DEFAULT_CONNECT_URL}, got {url!r}")
        elif key == "save":
            if not value.strip():
                raise UserError(f"{flag}: save needs a file name, e.g. save=flight.rrd")
            path = value.strip()
        elif key == "off":
            raise UserError(f"{flag}: 'off' cannot be combined with other modes ({text!r})")
        else:
            raise UserError(f"{flag}: expected spawn, connect[=URL], save=FILE or off, got {part.strip()!r}")
    return RerunMode(spawn=spawn, connect_url=url, save_path=path)


def default_flush_period_s(mode: RerunMode) -> float:
    """How long the sink's worker batches rows: a viewer shows them late by up to this; a file has no live reader."""
    return LIVE_FLUSH_PERIOD_S if (mode.spawn or mode.connect_url is not None) else FILE_FLUSH_PERIOD_S


def display_available(environ: Mapping[str, str] | None = None) -> bool:
    """True when a GUI viewer could open (X11/Wayland display set, or macOS/Windows)."""
    import os
    import sys

    env = os.environ if environ is None else environ
    if sys.platform in ("darwin", "win32"):
        return True
    return bool(env.get("DISPLAY") or env.get("WAYLAND_DISPLAY"))


def demo_mode(save_path: str = "demo.rrd", environ: Mapping[str, str] | None = None) -> RerunMode:
    """What `brainpilot demo` uses by default: always save; also spawn a viewer when a display exists."""
    return RerunMode(spawn=display_available(environ), save_path=save_path)


# ---------------------------------------------------------------------------------------- geometry

def quaternion_xyzw(roll_rad: float, pitch_rad: float, yaw_rad: float) -> tuple[float, float, float, float]:
    """Body (FRD) → NED rotation for ZYX Euler angles, as (x, y, z, w)."""
    cr, sr = math.cos(roll_rad / 2), math.sin(roll_rad / 2)
    cp, sp = math.cos(pitch_rad / 2), math.sin(pitch_rad / 2)
    cy, sy = math.cos(yaw_rad / 2), math.sin(yaw_rad / 2)
    w = cr * cp * cy + sr * sp * sy
    x = sr * cp * cy - cr * sp * sy
    y = cr * sp * cy + sr * cp * sy
    z = cr * cp * sy - sr * sp * cy
    return (x, y, z, w)


def quad_glyph(arm_m: float = 0.5, rotor_radius_m: float = 0.2, segments: int = 16) -> dict[str, list]:
    """Line strips (body FRD frame) of an X quadrotor: two arms, four rotor circles, a heading arrow."""
    d = arm_m / math.sqrt(2.0)
    motors = [(d, d), (-d, -d), (d, -d), (-d, d)]
    arms = [[(motors[0][0], motors[0][1], 0.0), (motors[1][0], motors[1][1], 0.0)],
            [(motors[2][0], motors[2][1], 0.0), (motors[3][0], motors[3][1], 0.0)]]
    rotors = []
    for mx, my in motors:
        rotors.append([(mx + rotor_radius_m * math.cos(2 * math.pi * k / segments),
                        my + rotor_radius_m * math.sin(2 * math.pi * k / segments), 0.0)
                       for k in range(segments + 1)])
    return {"arms": arms, "rotors": rotors, "heading": [(0.0, 0.0, 0.0), (1.6 * arm_m, 0.0, 0.0)]}


def geofence_strips(cfg: Any, segments: int = 72) -> list[list[tuple[float, float, float]]]:
    """Line strips outlining a `gcs.flight.safety.SafetyConfig` fence at floor and ceiling, with vertical edges."""
    floor_d, ceil_d = -float(cfg.min_alt_m), -float(cfg.max_alt_m)
    strips: list[list[tuple[float, float, float]]] = []
    if cfg.fence == "cylinder":
        r = float(cfg.fence_radius_m)
        ring = [(r * math.cos(2 * math.pi * k / segments), r * math.sin(2 * math.pi * k / segments))
                for k in range(segments + 1)]
        corners = ring[:-1:segments // 4]
    elif cfg.fence == "box":
        (n0, n1), (e0, e1) = cfg.fence_north_m, cfg.fence_east_m
        ring = [(n0, e0), (n1, e0), (n1, e1), (n0, e1), (n0, e0)]
        corners = ring[:-1]
    else:
        return strips
    for d in (floor_d, ceil_d):
        strips.append([(n, e, d) for n, e in ring])
    for n, e in corners:
        strips.append([(n, e, floor_d), (n, e, ceil_d)])
    return strips


def _viewer_executable() -> str | None:
    """The `rerun` viewer next to this interpreter (a venv's bin/ is often not on PATH), else PATH's."""
    import shutil
    import sys

    found = shutil.which("rerun")
    if found:
        return found
    for name in ("rerun", "rerun.exe"):
        candidate = Path(sys.executable).parent / name
        if candidate.exists():
            return str(candidate)
    return None


# --------------------------------------------------------------------------------------- blueprint

def build_blueprint() -> Any:
    """The shipped layout: 3D view + events on the left, time series on the right, on `vehicle_time`."""
    import rerun.blueprint as rrb

    def series(name: str, origin: str) -> Any:
        return rrb.TimeSeriesView(name=name, origin=origin)

    return rrb.Blueprint(
        rrb.Horizontal(
            rrb.Vertical(
                rrb.Spatial3DView(name="World (NED)", origin="/world"),
                rrb.TextLogView(name="Events", origin="/events"),
                row_shares=[3, 1],
            ),
            rrb.Vertical(
                series("Tracking error (m)", "/plots/tracking"),
                rrb.Tabs(*(series(f"Velocity {a} (m/s)", f"/plots/velocity/{a}") for a in AXES),
                         name="Velocity: setpoint / controller / measured"),
                rrb.Tabs(*(series(f"{g.capitalize()}", f"/plots/gains/{g}") for g in ("kp", "ki", "kd")),
                         name="Fuzzy-PID gains"),
                series("Authority (α, brain, score)", "/plots/authority"),
                series("BCI confidence", "/plots/bci"),
            ),
            column_shares=[3, 2],
        ),
        rrb.TimePanel(timeline=VEHICLE_TIMELINE),
        collapse_panels=False,
    )


def save_blueprint(path: str | Path = BLUEPRINT_PATH, application_id: str = APPLICATION_ID) -> Path:
    """Write the blueprint as a `.rbl` file (open it in the viewer next to a recording)."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    build_blueprint().save(application_id, str(path))
    return path


# -------------------------------------------------------------------------------------------- sink

class _RateLimiter:
    """Per-key rate limit on the caller's timestamps (session seconds), averaging exactly `hz`.

    Slots advance by the period rather than to the accepted time, so a 50 Hz input limited to 20 Hz gives
    20 rows per second, not 16.7; a gap (or time going backwards) restarts the schedule.
    """

    def __init__(self) -> None:
        self._next: dict[str, float] = {}

    def allow(self, key: str, t_s: float, hz: float) -> bool:
        if hz <= 0:
            return True
        period = 1.0 / hz
        nxt = self._next.get(key)
        if nxt is not None and t_s < nxt - 1e-3 * period and t_s >= nxt - 2 * period:
            return False
        restart = nxt is None or t_s - nxt >= period or t_s < nxt - 2 * period
        self._next[key] = (t_s if restart else nxt) + period
        return True


def _guarded(method):  # type: ignore[no-untyped-def]
    """Catch everything a sink method raises: logged once per method, counted, never re-raised."""
    name = method.__name__

    @functools.wraps(method)
    def wrapper(self, *args, **kwargs):  # type: ignore[no-untyped-def]
        if not self.enabled:
            return None
        try:
            return method(self, *args, **kwargs)
        except Exception:  # noqa: BLE001 - the sink must never take a flight down
            self._note_error(name)
            return None

    return wrapper


def _finite(x: Any) -> bool:
    try:
        return math.isfinite(float(x))
    except (TypeError, ValueError):
        return False


def _gain_triplet(value: Any) -> tuple[float, float, float] | None:
    """(kp, ki, kd) from a mapping, an object with kp/ki/kd attributes, or a 3-sequence."""
    if value is None:
        return None
    if isinstance(value, Mapping):
        return (float(value["kp"]), float(value["ki"]), float(value["kd"]))
    if all(hasattr(value, k) for k in ("kp", "ki", "kd")):
        return (float(value.kp), float(value.ki), float(value.kd))
    kp, ki, kd = value
    return (float(kp), float(ki), float(kd))


class RerunSink:
    """Log a flight to Rerun without ever delaying the caller.

    `mode`: a `RerunMode` or its text (`spawn`, `connect[=URL]`, `save=FILE`, `off`, or '+'-joined).
    Rates (Hz, on the caller's session clock): `state_hz` (pose, measured velocity), `setpoint_hz`,
    `control_hz` (gains, errors, controller velocity), `authority_hz` (α, holder, score; a switch is always
    logged, with its event), `path_hz` (re-log of the current flown-path segment, points `path_spacing_m`
    apart); every BCI command is logged. At most `queue_max` rows wait for the worker (oldest dropped,
    counted in `dropped`). The worker sends what was queued every `flush_period_s` s of wall time (default
    `LIVE_FLUSH_PERIOD_S` with a viewer, which lags by up to that much, else `FILE_FLUSH_PERIOD_S`) and everything
    on `close()`. Use as a context manager or call `close()`.
    """

    def __init__(self, mode: RerunMode | str = "off", application_id: str = APPLICATION_ID, *,
                 recording_id: str | None = None, state_hz: float = 20.0, setpoint_hz: float = 20.0,
                 control_hz: float = 20.0, authority_hz: float = 20.0, path_hz: float = 5.0,
                 path_spacing_m: float = 0.25, path_segment_points: int = 256, queue_max: int = 20000,
                 send_blueprint: bool = True, spawn_port: int = 9876, glyph_arm_m: float = 0.5,
                 flush_period_s: float | None = None) -> None:
        self.mode = parse_rerun_mode(mode) if isinstance(mode, str) else mode
        self.application_id = application_id
        self.recording_id = recording_id
        self.state_hz, self.setpoint_hz, self.control_hz, self.path_hz = state_hz, setpoint_hz, control_hz, path_hz
        self.authority_hz = authority_hz
        self.path_spacing_m = path_spacing_m
        self.path_segment_points = max(2, int(path_segment_points))
        self.send_blueprint = send_blueprint
        self.spawn_port = spawn_port
        self.glyph_arm_m = glyph_arm_m
        self.enabled = self.mode.enabled
        self.logged = 0            # items handed to the worker
        self.dropped = 0           # items the bounded queue discarded (viewer/worker too slow)
        self.rate_limited = 0      # calls skipped by the rate limits
        self.errors: collections.Counter[str] = collections.Counter()
        self._queue: collections.deque = collections.deque(maxlen=max(16, int(queue_max)))
        self.flush_period_s = max(0.01, float(default_flush_period_s(self.mode) if flush_period_s is None
                                              else flush_period_s))
        self._high_water = self._queue.maxlen // 2     # wake the worker early only past this many rows
        self._wake = threading.Event()
        self._closing = False
        self._limiter = _RateLimiter()
        self._offset_s: float | None = None        # vehicle_time - session_time
        self._path: list[tuple[float, float, float]] = []
        self._path_segment = 0
        self._last_path_point: tuple[float, float, float] | None = None
        self._path_dirty = False
        self._last_holder: str | None = None
        self._last_mode: tuple[str, bool] | None = None
        self._series_styled: set[str] = set()
        self._glyph_sent = False
        self._last_state_t: float | None = None
        self._thread: threading.Thread | None = None
        self._worker_time: tuple[float, float] | None = None
        if self.enabled:
            self._thread = threading.Thread(target=self._worker, name="rerun-sink", daemon=True)
            self._thread.start()

    # ------------------------------------------------------------------ context, errors, stats
    def __enter__(self) -> RerunSink:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()

    def _note_error(self, where: str) -> None:
        if self.errors[where] == 0:
            log.warning("rerun sink: %s failed (further failures are counted, not logged)", where, exc_info=True)
        self.errors[where] += 1

    @property
    def stats(self) -> dict[str, Any]:
        return {"mode": str(self.mode), "logged": self.logged, "dropped": self.dropped,
                "rate_limited": self.rate_limited, "errors": dict(self.errors)}

    # ------------------------------------------------------------------ time mapping
    def _vehicle_time(self, t_s: float) -> float:
        return t_s + self._offset_s if self._offset_s is not None else t_s

    def _learn_offset(self, state: VehicleState) -> None:
        if state.time_boot_ms <= 0:
            return
        offset = state.time_boot_ms / 1000.0 - state.t_s
        # telemetry arrives late, never early: the largest offset is the least delayed sample.
        # A jump of more than 1 s (vehicle reboot, new session) resets the estimate.
        if self._offset_s is None or offset > self._offset_s or self._offset_s - offset > 1.0:
            self._offset_s = offset

    def _push(self, item: tuple) -> None:
        queue = self._queue
        n = len(queue)
        if n == queue.maxlen:
            self.dropped += 1
        queue.append(item)
        self.logged += 1
        if n >= self._high_water and not self._wake.is_set():
            self._wake.set()        # no wake per row: the worker polls every flush_period_s

    def _emit(self, t_s: float | None, entity: str, kind: str, *payload: Any) -> None:
        """Queue one row; t_s None = static."""
        if t_s is None:
            self._push((None, None, entity, kind, payload))
        else:
            self._push((self._vehicle_time(t_s), t_s, entity, kind, payload))

    def _scalar(self, t_s: float, entity: str, value: float, name: str | None = None,
                color: tuple[int, int, int] | None = None) -> None:
        if not _finite(value):
            return
        if entity not in self._series_styled:
            self._series_styled.add(entity)
            self._emit(None, entity, "series_style", name or entity.rsplit("/", 1)[-1], color)
        self._emit(t_s, entity, "scalar", float(value))

    # ------------------------------------------------------------------ static scene
    @_guarded
    def log_track(self, points_ned: Iterable[Sequence[float]], name: str = "reference") -> None:
        """The reference track (NED metres) as a static line strip."""
        pts = [(float(p[0]), float(p[1]), float(p[2])) for p in points_ned]
        self._emit(None, ENTITIES["track"], "strips", [pts], _COLORS["track"], 0.08, [name])

    @_guarded
    def log_geofence(self, safety_config: Any) -> None:
        """The `gcs.flight.safety.SafetyConfig` fence (cylinder/box between min and max altitude), static."""
        strips = geofence_strips(safety_config)
        if strips:
            self._emit(None, ENTITIES["geofence"], "strips", strips, _COLORS["fence"], 0.1, None)

    # ------------------------------------------------------------------ dynamic
    @_guarded
    def log_state(self, state: VehicleState) -> None:
        """Vehicle pose (glyph), flown path (decimated) and measured velocity; mode/armed changes as events."""
        self._learn_offset(state)
        t = state.t_s
        self._last_state_t = t
        mode_key = (state.mode, state.armed)
        if mode_key != self._last_mode:
            self._last_mode = mode_key
            self._emit(t, ENTITIES["vehicle_events"], "text",
                       f"mode {state.mode}, {'armed' if state.armed else 'disarmed'}", "INFO")
        pos = state.pos_ned_m
        if all(_finite(x) for x in pos):
            last = self._last_path_point
            if last is None or math.dist(last, pos) >= self.path_spacing_m:
                self._last_path_point = tuple(float(x) for x in pos)  # type: ignore[assignment]
                self._path.append(self._last_path_point)  # type: ignore[arg-type]
                self._path_dirty = True
            if self._path_dirty and self._limiter.allow("path", t, self.path_hz):
                self._emit(t, f"{ENTITIES['flown_path']}/{self._path_segment:04d}", "strips",
                           [list(self._path)], _COLORS["path"], 0.06, None)
                self._path_dirty = False
                if len(self._path) >= self.path_segment_points:
                    self._path_segment += 1
                    self._path = [self._path[-1]]     # the next segment starts where this one ended
        if not self._limiter.allow("state", t, self.state_hz):
            self.rate_limited += 1
            return
        if not self._glyph_sent:
            self._glyph_sent = True
            self._emit(None, ENTITIES["glyph"], "glyph", quad_glyph(self.glyph_arm_m))
        if all(_finite(x) for x in pos):
            self._emit(t, ENTITIES["vehicle"], "pose", tuple(pos),
                       quaternion_xyzw(state.roll_rad, state.pitch_rad, state.yaw_rad))
        for axis, v in zip(AXES, state.vel_ned_m_s):
            self._scalar(t, f"{ENTITIES['velocity']}/{axis}/measured", v, "measured", _COLORS["measured"])

    @_guarded
    def log_setpoint(self, sp: Setpoint) -> None:
        """The setpoint that left the GCS: position marker, velocity arrow and velocity series."""
        t = sp.t_s
        if not self._limiter.allow("setpoint", t, self.setpoint_hz):
            self.rate_limited += 1
            return
        origin = sp.pos_ned_m or self._last_path_point
        if sp.pos_ned_m is not None and all(_finite(x) for x in sp.pos_ned_m):
            self._emit(t, ENTITIES["setpoint_position"], "points", [tuple(sp.pos_ned_m)], _COLORS["setpoint"], 0.25)
        if sp.vel_ned_m_s is not None and all(_finite(x) for x in sp.vel_ned_m_s):
            vel = sp.vel_ned_m_s
            if sp.frame == SetpointFrame.BODY_NED:
                # body velocity is rotated by heading only; without a yaw we cannot place it, so skip the arrow
                vel = None  # type: ignore[assignment]
            if vel is not None:
                if origin is not None:
                    self._emit(t, ENTITIES["setpoint_velocity"], "arrow", tuple(origin), tuple(vel))
                for axis, v in zip(AXES, vel):
                    self._scalar(t, f"{ENTITIES['velocity']}/{axis}/setpoint", v, "setpoint",
                                 _COLORS["setpoint_series"])

    @_guarded
    def log_control(self, t_s: float, *, gains: Mapping[str, Any] | None = None,
                    cross_track_m: float | None = None, altitude_error_m: float | None = None,
                    vel_cmd_ned_m_s: Sequence[float] | None = None) -> None:
        """Controller diagnostics at `t_s` (session clock).

        `gains`: axis name → (kp, ki, kd) as a mapping with those keys, an object with those attributes or a
        3-tuple, e.g. `{"north": (1.2, 0.1, 0.3), ...}`. `vel_cmd_ned_m_s`: the controller's velocity command
        before the safety envelope (the setpoint after it comes from `log_setpoint`).
        """
        if not self._limiter.allow("control", t_s, self.control_hz):
            self.rate_limited += 1
            return
        if cross_track_m is not None:
            self._scalar(t_s, ENTITIES["cross_track"], cross_track_m, "cross-track (m)")
        if altitude_error_m is not None:
            self._scalar(t_s, ENTITIES["altitude_error"], altitude_error_m, "altitude error (m)")
        if vel_cmd_ned_m_s is not None:
            for axis, v in zip(AXES, vel_cmd_ned_m_s):
                self._scalar(t_s, f"{ENTITIES['velocity']}/{axis}/controller", v, "controller",
                             _COLORS["controller"])
        if gains:
            axes = list(gains)
            triplets = [_gain_triplet(gains[a]) for a in axes]
            for k, gname in enumerate(("kp", "ki", "kd")):
                values = [t[k] if t is not None else math.nan for t in triplets]
                entity = f"{ENTITIES['gains']}/{gname}"
                key = (entity, tuple(axes))
                if key not in self._series_styled:      # one series per axis, named once
                    self._series_styled.add(key)  # type: ignore[arg-type]
                    self._emit(None, entity, "series_style", [f"{gname} {a}" for a in axes], None)
                self._emit(t_s, entity, "scalar", [float(v) for v in values])

    @_guarded
    def log_authority(self, authority: Authority | None = None, *, t_s: float | None = None,
                      alpha: float | None = None, holder: str | None = None, switched: bool | None = None,
                      reason: str = "", score: float | None = None) -> None:
        """Who commands: α (1 brain, 0 assistant), holder, score; a switch (holder change) is an event.

        Pass an `Authority`, or the fields; explicit fields win (e.g. `t_s` when the Authority carries another
        clock). `switched=True` (or `Authority.extra["switched"]`) forces an event even without a holder change.
        """
        if authority is not None:
            t_s = authority.t_s if t_s is None else t_s
            alpha = authority.alpha if alpha is None else alpha
            holder = authority.holder if holder is None else holder
            score = authority.score if score is None else score
            reason = reason or authority.reason
            if switched is None and isinstance(authority.extra, Mapping):
                switched = bool(authority.extra.get("switched"))
        if t_s is None:
            raise ValueError("log_authority needs an Authority or t_s")
        changed = holder is not None and holder != self._last_holder
        if changed or switched:
            prev = self._last_holder
            text = f"authority → {holder}" + (f" (from {prev})" if prev else "") + (f": {reason}" if reason else "")
            self._emit(t_s, ENTITIES["authority_events"], "text", text, "WARN" if prev else "INFO")
        if holder is not None:
            self._last_holder = holder
        # the series are rate-limited, except at a switch, so the plot shows the step where it happened
        if not (changed or switched) and not self._limiter.allow("authority", t_s, self.authority_hz):
            self.rate_limited += 1
            return
        if alpha is not None:
            self._scalar(t_s, ENTITIES["alpha"], alpha, "α (1 = brain)")
        if holder is not None:
            brain = 1.0 if holder == "brain" else 0.0 if holder == "assistant" else \
                (float(alpha) if alpha is not None else 0.5)
            self._scalar(t_s, ENTITIES["brain"], brain, "brain holds")
        if score is not None:
            self._scalar(t_s, ENTITIES["score"], score, "arbiter score")

    @_guarded
    def log_bci(self, cmd: BciCommand) -> None:
        """A decoded BCI command: a text event and the confidence series."""
        self._emit(cmd.t_s, ENTITIES["bci_events"], "text",
                   f"{cmd.intent.value} ({cmd.confidence:.2f}) from {cmd.source}"
                   + (f" [{cmd.label}]" if cmd.label and cmd.label != cmd.intent.value else ""), "INFO")
        self._scalar(cmd.t_s, ENTITIES["confidence"], cmd.confidence, "confidence")

    @_guarded
    def log_bci_hygiene(self, entry: Any) -> None:
        """A `bci_adapters.hygiene.LogEntry`: `received` ones as BCI commands (event + confidence),
        `dropped`/`gated`/`stale` ones as warning events naming the reason; `accepted` ones are skipped
        (the command was already logged when received)."""
        action = getattr(entry, "action", "")
        what = entry.intent or entry.label or "?"
        conf = entry.confidence
        conf_text = f" ({conf:.2f})" if _finite(conf) else ""
        if action == "received":
            self._emit(entry.t_s, ENTITIES["bci_events"], "text", f"{what}{conf_text} from {entry.source}", "INFO")
            self._scalar(entry.t_s, ENTITIES["confidence"], conf, "confidence")
        elif action in ("dropped", "gated", "stale"):
            self._emit(entry.t_s, ENTITIES["bci_events"], "text",
                       f"{action} ({entry.reason}): {what}{conf_text}" + (f" {entry.detail}" if entry.detail else ""),
                       "WARN")

    @_guarded
    def log_event(self, t_s: float, text: str, level: str = "INFO") -> None:
        """A free-text flight event (takeoff, offboard, fence clamp, landing …)."""
        self._emit(t_s, ENTITIES["log_events"], "text", str(text), level.upper())

    async def follow(self, *, state: Any = None, setpoint: Any = None, authority: Any = None,
                     bci: Any = None, maxsize: int = 4) -> None:
        """Subscribe to `gcs.core.topic.Topic`s and log what they publish until they close (a TaskGroup task).

        Topics drop the oldest value for a slow reader, so this task can never stall a publisher.
        """
        pairs = [(state, self.log_state), (setpoint, self.log_setpoint),
                 (authority, self.log_authority), (bci, self.log_bci)]

        async def pump(topic: Any, fn: Any) -> None:
            async for value in topic.subscribe(maxsize=maxsize):
                fn(value)

        async with asyncio.TaskGroup() as tg:
            for topic, fn in pairs:
                if topic is not None:
                    tg.create_task(pump(topic, fn))

    @_guarded
    def log_diagnostics(self, t_s: float, diag: Mapping[str, Any]) -> None:
        """A `law_snapshot()` dict (or any dict with these keys): `gains` (axis → (kp, ki, kd)),
        `vel_cmd_ned_m_s`, `cross_track_m`, `altitude_error_m`, `authority` (an Authority)."""
        if not diag:
            return
        self.log_control(t_s, gains=diag.get("gains"), cross_track_m=diag.get("cross_track_m"),
                         altitude_error_m=diag.get("altitude_error_m"), vel_cmd_ned_m_s=diag.get("vel_cmd_ned_m_s"))
        if isinstance(diag.get("authority"), Authority):
            # controllers stamp an Authority with their own elapsed time: put it on the caller's clock
            self.log_authority(diag["authority"], t_s=t_s)

    # ------------------------------------------------------------------ lifecycle
    def close(self, timeout_s: float = 10.0) -> None:
        """Flush the current path segment, drain the queue and stop the worker (waits <= timeout_s)."""
        if self._thread is None:
            return
        if self._path_dirty and self._path and self._last_state_t is not None:
            with contextlib.suppress(Exception):     # the newest stretch of path since the last re-log
                self._emit(self._last_state_t, f"{ENTITIES['flown_path']}/{self._path_segment:04d}", "strips",
                           [list(self._path)], _COLORS["path"], 0.06, None)
            self._path_dirty = False
        self._closing = True
        self._wake.set()
        self._thread.join(timeout_s)
        if self._thread.is_alive():
            log.warning("rerun sink: worker did not finish within %.1f s; recording may be incomplete", timeout_s)
        self._thread = None
        self.enabled = False

    # ------------------------------------------------------------------ worker thread
    def _open(self) -> Any:
        import rerun as rr

        rec = rr.RecordingStream(self.application_id, recording_id=self.recording_id)
        rec.set_log_time_enabled(False)        # vehicle_time/session_time are our timelines, not wall time
        blueprint = build_blueprint() if self.send_blueprint else None
        sinks: list[Any] = []
        if self.mode.spawn and not display_available():
            # the viewer would exit at once ("neither WAYLAND_DISPLAY nor DISPLAY is set") after rerun waited
            # seconds for it, and the gRPC sink would then retry an absent viewer: don't try
            log.warning("rerun: no display, so no viewer is spawned%s",
                        f"; the recording goes to {self.mode.save_path}" if self.mode.save_path else "")
        elif self.mode.spawn:
            try:
                # `recording=rec`: spawn() is a no-op for a disabled *global* recording, which we never use
                rr.spawn(port=self.spawn_port, connect=False, hide_welcome_screen=True,
                         executable_path=_viewer_executable(), recording=rec)
                sinks.append(rr.GrpcSink(f"rerun+http://127.0.0.1:{self.spawn_port}/proxy"))
            except Exception as exc:  # noqa: BLE001 - no viewer is not a flight failure
                log.warning("rerun: could not spawn a viewer (%s); continuing without it", exc)
        if self.mode.connect_url:
            sinks.append(rr.GrpcSink(self.mode.connect_url))
        if self.mode.save_path:
            Path(self.mode.save_path).parent.mkdir(parents=True, exist_ok=True)
            sinks.append(rr.FileSink(self.mode.save_path))
        if not sinks:
            raise RuntimeError("no rerun sink could be opened")
        rec.set_sinks(*sinks, default_blueprint=blueprint)
        rec.log("world", rr.ViewCoordinates.FRD, static=True)   # NED: x north, y east, z down
        return rec

    def _worker(self) -> None:
        try:
            rec = self._open()
        except Exception:  # noqa: BLE001
            self._note_error("open")
            self.enabled = False
            return
        import rerun as rr

        batches: dict[str, _Batch] = {}
        try:
            while True:
                # a timed wait, not a wake per row: callers set the event only on close or at the high-water mark
                self._wake.wait(self.flush_period_s)
                self._wake.clear()
                closing = self._closing
                queue = self._queue
                for _ in range(len(queue)):
                    item = queue.popleft()
                    try:
                        self._take(rr, rec, item, batches)
                    except Exception:  # noqa: BLE001
                        self._note_error(f"write {item[3]}")
                self._flush_batches(rr, rec, batches)
                if closing and not queue:
                    break
        finally:
            with contextlib.suppress(Exception):
                self._flush_batches(rr, rec, batches)
            try:
                rec.flush(timeout_sec=5.0)
            except Exception:  # noqa: BLE001 - an unreachable viewer must not lose the file
                self._note_error("flush")
            with contextlib.suppress(Exception):
                rec.disconnect()

    def _take(self, rr: Any, rec: Any, item: tuple, batches: dict[str, _Batch]) -> None:
        """Append a temporal row of a columnar kind to its entity's batch; log anything else at once."""
        t_vehicle, t_session, entity, kind, payload = item
        if t_vehicle is not None and kind in _COLUMNAR_KINDS:
            batch = batches.get(entity)
            if batch is None or batch.kind != kind:
                if batch is not None:       # an entity that changed kind: keep its rows, in order
                    self._flush_entity(rr, rec, entity, batches.pop(entity), None)
                batch = batches[entity] = _Batch(kind)
            batch.t_vehicle.append(t_vehicle)
            batch.t_session.append(t_session)
            batch.payloads.append(payload)
            return
        self._write(rr, rec, item)

    def _flush_batches(self, rr: Any, rec: Any, batches: dict[str, _Batch]) -> None:
        # entities logged by one call (velocity n/e/d, kp/ki/kd, …) share their timestamps: build each
        # distinct pair of time columns once per flush (new arrow arrays are the costly part of a send)
        time_columns: dict[tuple, list] = {}
        for entity, batch in list(batches.items()):
            del batches[entity]
            self._flush_entity(rr, rec, entity, batch, time_columns)

    def _flush_entity(self, rr: Any, rec: Any, entity: str, batch: _Batch,
                      time_columns: dict[tuple, list] | None) -> None:
        try:
            self._flush_one(rr, rec, entity, batch, time_columns)
        except Exception:  # noqa: BLE001 - one bad row must not cost the batch: fall back to row by row
            self._note_error(f"write {batch.kind}")
            for t_vehicle, t_session, payload in zip(batch.t_vehicle, batch.t_session, batch.payloads):
                try:
                    self._write(rr, rec, (t_vehicle, t_session, entity, batch.kind, payload))
                except Exception:  # noqa: BLE001
                    self._note_error(f"write {batch.kind}")

    @staticmethod
    def _flush_one(rr: Any, rec: Any, entity: str, batch: _Batch,
                   time_columns: dict[tuple, list] | None = None) -> None:
        """One `send_columns` call for all rows of one entity, stamped on both timelines."""
        n = len(batch.payloads)
        if n == 0:
            return
        key = (tuple(batch.t_vehicle), tuple(batch.t_session))
        indexes = time_columns.get(key) if time_columns is not None else None
        if indexes is None:
            indexes = [rr.TimeColumn(name, duration=np.rint(np.asarray(ts, dtype=np.float64) * 1e9)
                                     .astype(np.int64).astype("timedelta64[ns]"))
                       for name, ts in ((VEHICLE_TIMELINE, key[0]), (SESSION_TIMELINE, key[1]))]
            if time_columns is not None:
                time_columns[key] = indexes
        kind, payloads = batch.kind, batch.payloads
        if kind == "scalar":
            values = [p[0] for p in payloads]
            if all(isinstance(v, float) for v in values):
                columns = rr.Scalars.columns(scalars=np.asarray(values, dtype=np.float64))
            else:                       # rows of several series (gains: one per axis)
                rows = [list(v) if isinstance(v, (list, tuple)) else [float(v)] for v in values]
                flat = np.asarray([x for row in rows for x in row], dtype=np.float64)
                columns = rr.Scalars.columns(scalars=flat).partition([len(row) for row in rows])
        elif kind == "pose":
            columns = rr.Transform3D.columns(
                translation=np.asarray([p[0] for p in payloads], dtype=np.float32),
                quaternion=np.asarray([p[1] for p in payloads], dtype=np.float32))
        elif kind == "points":
            # each row holds one or more points; colour and radius repeat per point
            counts = [len(p[0]) for p in payloads]
            positions = np.asarray([pt for p in payloads for pt in p[0]], dtype=np.float32).reshape(-1, 3)
            colors = np.asarray([p[1] for p in payloads for _ in p[0]], dtype=np.uint8).reshape(-1, 3)
            radii = np.asarray([p[2] for p in payloads for _ in p[0]], dtype=np.float32)
            columns = rr.Points3D.columns(positions=positions, colors=colors, radii=radii).partition(counts)
        elif kind == "arrow":
            columns = rr.Arrows3D.columns(
                origins=np.asarray([p[0] for p in payloads], dtype=np.float32),
                vectors=np.asarray([p[1] for p in payloads], dtype=np.float32),
                colors=np.tile(np.asarray(_COLORS["setpoint"], dtype=np.uint8), (n, 1)),
                radii=np.full(n, 0.05, dtype=np.float32))
        elif kind == "text":
            columns = rr.TextLog.columns(text=[p[0] for p in payloads], level=[p[1] for p in payloads])
        else:
            raise ValueError(f"unknown columnar kind {kind!r}")
        rec.send_columns(entity, indexes=indexes, columns=columns)

    def _write(self, rr: Any, rec: Any, item: tuple) -> None:
        """Log one row with `rec.log` (static items and the rare kinds that are not batched)."""
        t_vehicle, t_session, entity, kind, payload = item
        static = t_vehicle is None
        if not static and (t_vehicle, t_session) != self._worker_time:
            # the timeline is per-thread state of the recording and only this thread logs: set it on change
            rec.set_time(VEHICLE_TIMELINE, duration=t_vehicle)
            rec.set_time(SESSION_TIMELINE, duration=t_session)
            self._worker_time = (t_vehicle, t_session)
        if kind == "scalar":
            rec.log(entity, rr.Scalars(payload[0]))
        elif kind == "series_style":
            name, color = payload
            rec.log(entity, rr.SeriesLines(names=name, colors=color) if color is not None
                    else rr.SeriesLines(names=name), static=True)
        elif kind == "pose":
            pos, quat = payload
            rec.log(entity, rr.Transform3D(translation=pos, quaternion=rr.Quaternion(xyzw=quat)), static=static)
        elif kind == "strips":
            strips, color, radius, labels = payload
            rec.log(entity, rr.LineStrips3D(strips, colors=color, radii=radius, labels=labels), static=static)
        elif kind == "points":
            pts, color, radius = payload
            rec.log(entity, rr.Points3D(pts, colors=color, radii=radius), static=static)
        elif kind == "arrow":
            origin, vec = payload
            rec.log(entity, rr.Arrows3D(origins=[origin], vectors=[vec], colors=_COLORS["setpoint"], radii=0.05),
                    static=static)
        elif kind == "text":
            text, level = payload
            rec.log(entity, rr.TextLog(text, level=level), static=static)
        elif kind == "glyph":
            glyph = payload[0]
            rec.log(f"{entity}/arms", rr.LineStrips3D(glyph["arms"], colors=_COLORS["arms"], radii=0.03),
                    static=True)
            rec.log(f"{entity}/rotors", rr.LineStrips3D(glyph["rotors"], colors=_COLORS["rotors"], radii=0.015),
                    static=True)
            rec.log(f"{entity}/heading", rr.LineStrips3D([glyph["heading"]], colors=_COLORS["heading"],
                                                         radii=0.03), static=True)
        else:
            raise ValueError(f"unknown item kind {kind!r}")


class _Batch:
    """Temporal rows of one entity waiting for the worker's next `send_columns` (worker thread only)."""

    __slots__ = ("kind", "t_vehicle", "t_session", "payloads")

    def __init__(self, kind: str) -> None:
        self.kind = kind
        self.t_vehicle: list[float] = []
        self.t_session: list[float] = []
        self.payloads: list[tuple] = []


# ------------------------------------------------------------------------------ wiring into a Flight

def law_snapshot(law: Any, now_s: float | None = None) -> dict[str, Any]:
    """What observers show of a control law, from whichever of these it offers (later ones win):

    - `law.diagnostics()` → dict (the `gcs.flight.flight.ControlLaw` protocol's optional hook);
    - `law.output` or `law.last_output` → a `controllers.shared.ControlOutput` (`authority`,
      `vel_ned_m_s`, `diagnostics`), as `gcs.flight.pipeline.SharedControl` keeps it;
    - `law.last_bci` → the BciCommand the law last acted on, or with `now_s`, `law.filter.current(now_s)`
      (the operator's current hygiene-filtered command).
    Gains are read from `kp`/`ki`/`kd` (n, e, d) tuples at the top level or under `"assistant"` (the
    `controllers.fuzzy_pid` diagnostics). Returns keys `gains`, `authority`, `bci`, `vel_cmd_ned_m_s`
    (each only when known). Never raises.
    """
    out: dict[str, Any] = {}
    raw: dict[str, Any] = {}
    try:
        get = getattr(law, "diagnostics", None)
        if callable(get):
            raw.update(get() or {})
        last = getattr(law, "last_output", None) or getattr(law, "output", None)
        if last is not None and hasattr(last, "authority"):
            raw.update(getattr(last, "diagnostics", None) or {})
            if getattr(last, "authority", None) is not None:
                raw["authority"] = last.authority
            if getattr(last, "vel_ned_m_s", None) is not None:
                raw["vel_cmd_ned_m_s"] = last.vel_ned_m_s
        if getattr(law, "last_bci", None) is not None:
            raw["bci"] = law.last_bci
        elif now_s is not None and callable(getattr(getattr(law, "filter", None), "current", None)):
            current = law.filter.current(now_s)
            if current is not None:
                raw["bci"] = current
        for source in (raw, raw.get("assistant") if isinstance(raw.get("assistant"), Mapping) else None):
            if source and all(k in source for k in ("kp", "ki", "kd")):
                out["gains"] = {axis: (float(source["kp"][k]), float(source["ki"][k]), float(source["kd"][k]))
                                for k, axis in enumerate(AXES)}
                break
        for key in ("authority", "bci", "vel_cmd_ned_m_s", "cross_track_m", "altitude_error_m"):
            if raw.get(key) is not None:
                out[key] = raw[key]
    except Exception:  # noqa: BLE001 - observers never take a flight down
        log.debug("law_snapshot failed", exc_info=True)
    return out


def flight_task(sink: RerunSink, track_step_m: float = 1.0):  # type: ignore[no-untyped-def]
    """An extra long-lived task for `gcs.flight.flight.Flight(..., extra_tasks=[flight_task(sink)])`.

    Logs the track and the geofence once, then follows `flight.session.states` (pose, path, measured
    velocity), `flight.streamer.sent` (the setpoints that left, after safety) and `flight.session.events`
    (text), and every 1/`sink.control_hz` s of loop time: `flight.phase` changes (text), the tracking errors
    against `flight.last_reference` and what `law_snapshot(flight.law)` finds (gains, authority, controller
    velocity); and every 0.1 s the new entries of `flight.law.filter.log` (a `bci_adapters.hygiene.CommandLog`,
    as `gcs.flight.pipeline.SharedControl` has) as BCI events. It only reads; it is cancelled with the flight's other
    helpers.
    """

    async def rerun_sink(flight: Any) -> None:
        try:
            sink.log_track(flight.track.sample(step_m=track_step_m), name=flight.track.name)
            sink.log_geofence(flight.config.safety)
        except Exception:  # noqa: BLE001
            sink._note_error("flight_task setup")

        async def events() -> None:
            async for ev in flight.session.events.subscribe(maxsize=16):
                sink.log_event(ev.t_s, f"{ev.kind}: {ev.text}",
                               "WARN" if ev.kind in ("link_lost", "statustext") else "INFO")

        async def diagnostics() -> None:
            loop = asyncio.get_running_loop()
            period = 1.0 / sink.control_hz if sink.control_hz > 0 else 0.05
            phase = None
            while True:
                await asyncio.sleep(period)
                try:
                    now = loop.time()
                    if getattr(flight, "phase", None) != phase:
                        phase = flight.phase
                        sink.log_event(now, f"phase: {phase}")
                    ref = getattr(flight, "last_reference", None)
                    state = flight.session.state
                    diag = law_snapshot(flight.law)
                    if ref is not None:
                        proj = flight.track.project(state.pos_ned_m, hint_s_m=ref.s_m)
                        diag.setdefault("cross_track_m", proj.horizontal_error_m if flight.track.name == "hover"
                                        else proj.cross_track_m)
                        diag.setdefault("altitude_error_m", proj.altitude_error_m)
                    sink.log_diagnostics(now, diag)
                except Exception:  # noqa: BLE001
                    sink._note_error("flight_task diagnostics")

        async def bci_log() -> None:
            """Tail the control law's hygiene log (every command received, dropped or gated)."""
            command_log = getattr(getattr(flight.law, "filter", None), "log", None)
            if command_log is None or not hasattr(command_log, "entries"):
                return
            seen = 0
            while True:
                await asyncio.sleep(0.1)
                total = sum(command_log.counts.values())
                new = total - seen
                if new > 0:
                    entries = list(command_log.entries)[-min(new, len(command_log.entries)):]
                    for entry in entries:
                        sink.log_bci_hygiene(entry)
                    seen = total

        async with asyncio.TaskGroup() as tg:
            tg.create_task(sink.follow(state=flight.session.states, setpoint=flight.streamer.sent))
            tg.create_task(events())
            tg.create_task(diagnostics())
            tg.create_task(bci_log())

    return rerun_sink


if __name__ == "__main__":  # python -m gcs.sinks.rerun_sink [PATH]: regenerate the shipped blueprint
    import sys

    print(save_blueprint(sys.argv[1] if len(sys.argv) > 1 else BLUEPRINT_PATH))
