"""The Rerun sink's caller side: cheap, non-blocking `log_*` methods on the event loop's thread.

Owns: `RerunSink` — per-kind rate limits on the caller's session timestamps (a few float compares), the
mapping of session time onto the vehicle clock, the decimated flown path, and a bounded drop-oldest queue of
small tuples for the worker thread (`gcs.sinks.rerun.worker`), which owns every rerun call. When the queue is
full the oldest item is dropped and counted. Any exception inside a `log_*` method is caught, counted in
`errors` and logged once per method (so a bad record shows up in `errors`, never as a silently empty plot);
a viewer that is absent, slow or crashes never reaches the flight.

Time: every row is stamped on two timelines: `vehicle_time` (seconds on the vehicle clock, from
`VehicleState.time_boot_ms`; session timestamps `t_s` are mapped onto it with the offset learnt from the
newest state samples) and `session_time` (the session clock `t_s` itself, also used before the first
state sample). Must not: read a clock, await anything in a `log_*` method, or raise into the caller.

Size (~530 lines, over the ~500 guideline): one `log_*` method per entity kind of the layout, each a few lines
of conversion; the worker, the layout and the flight subscription are already their own modules.
"""

from __future__ import annotations

import asyncio
import collections
import contextlib
import functools
import logging
import math
import threading
from collections.abc import Iterable, Mapping, Sequence
from typing import Any, cast

from gcs.core.extras import require
from gcs.core.topic import Topic
from gcs.core.types import Authority, BciCommand, Setpoint, SetpointFrame, Vec3, VehicleState
from gcs.flight.topics import ControlStep, TrackingError
from gcs.sinks.rerun.layout import APPLICATION_ID, AXES, COLORS, ENTITIES, geofence_strips, quad_glyph, quaternion_xyzw
from gcs.sinks.rerun.mode import RerunMode, default_flush_period_s, parse_rerun_mode
from gcs.sinks.rerun.worker import RecordingWriter

log = logging.getLogger(__name__)

BCI_LOG_QUEUE = 4096  # hygiene-log entries that may wait for the flight task (every one is logged)


class RateLimiter:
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
        if nxt is None or t_s - nxt >= period or t_s < nxt - 2 * period:
            nxt = t_s  # restart the schedule
        self._next[key] = nxt + period
        return True


def _guarded(method):
    """Catch everything a sink method raises: logged once per method, counted, never re-raised."""
    name = method.__name__

    @functools.wraps(method)
    def wrapper(self, *args, **kwargs):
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

    def __init__(
        self,
        mode: RerunMode | str = "off",
        application_id: str = APPLICATION_ID,
        *,
        recording_id: str | None = None,
        state_hz: float = 20.0,
        setpoint_hz: float = 20.0,
        control_hz: float = 20.0,
        authority_hz: float = 20.0,
        path_hz: float = 5.0,
        path_spacing_m: float = 0.25,
        path_segment_points: int = 256,
        queue_max: int = 20000,
        send_blueprint: bool = True,
        spawn_port: int = 9876,
        glyph_arm_m: float = 0.5,
        flush_period_s: float | None = None,
    ) -> None:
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
        self._enabled = self.mode.enabled
        if self._enabled:
            # one line naming the extra now, not a traceback from the writer thread once the flight flies
            require("rerun", f"--rerun {self.mode}")
        self.logged = 0  # items handed to the worker
        self.dropped = 0  # items the bounded queue discarded (viewer/worker too slow)
        self.rate_limited = 0  # calls skipped by the rate limits
        self.errors: collections.Counter[str] = collections.Counter()
        maxlen = max(16, int(queue_max))
        self._queue: collections.deque = collections.deque(maxlen=maxlen)
        self.flush_period_s = max(
            0.01, float(default_flush_period_s(self.mode) if flush_period_s is None else flush_period_s)
        )
        self._high_water = maxlen // 2  # wake the worker early only past this many rows
        self._wake = threading.Event()
        self._limiter = RateLimiter()
        self._offset_s: float | None = None  # vehicle_time - session_time
        self._path: list[tuple[float, float, float]] = []
        self._path_segment = 0
        self._last_path_point: tuple[float, float, float] | None = None
        self._path_dirty = False
        self._last_holder: str | None = None
        self._last_mode: tuple[str, bool] | None = None
        self._series_styled: set[str | tuple[str, tuple[str, ...]]] = set()  # entities, (gain entity, axes)
        self._glyph_sent = False
        self._last_state_t: float | None = None
        self._writer = RecordingWriter(
            self.mode,
            application_id,
            recording_id,
            send_blueprint,
            spawn_port,
            self._queue,
            self._wake,
            self.flush_period_s,
            self._note_error,
        )
        self._thread: threading.Thread | None = None
        if self._enabled:
            self._thread = threading.Thread(target=self._writer.run, name="rerun-sink", daemon=True)
            self._thread.start()

    # ------------------------------------------------------------------ context, errors, stats
    def __enter__(self) -> RerunSink:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()

    @property
    def enabled(self) -> bool:
        """Queueing rows: the mode has a destination, the recording opened, and the sink is not closed."""
        return self._enabled and not self._writer.failed

    def _note_error(self, where: str) -> None:
        if self.errors[where] == 0:
            log.warning("rerun sink: %s failed (further failures are counted, not logged)", where, exc_info=True)
        self.errors[where] += 1

    @property
    def stats(self) -> dict[str, Any]:
        return {
            "mode": str(self.mode),
            "logged": self.logged,
            "dropped": self.dropped,
            "rate_limited": self.rate_limited,
            "errors": dict(self.errors),
        }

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
            self._wake.set()  # no wake per row: the worker polls every flush_period_s

    def _emit(self, t_s: float | None, entity: str, kind: str, *payload: Any) -> None:
        """Queue one row; t_s None = static."""
        if t_s is None:
            self._push((None, None, entity, kind, payload))
        else:
            self._push((self._vehicle_time(t_s), t_s, entity, kind, payload))

    def _emit_path(self, t_s: float) -> None:
        """Queue the current segment of the flown path (re-logged whole as it grows)."""
        self._emit(
            t_s,
            f"{ENTITIES['flown_path']}/{self._path_segment:04d}",
            "strips",
            [list(self._path)],
            COLORS["path"],
            0.06,
            None,
        )

    def _scalar(
        self, t_s: float, entity: str, value: float, name: str | None = None, color: tuple[int, int, int] | None = None
    ) -> None:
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
        self._emit(None, ENTITIES["track"], "strips", [pts], COLORS["track"], 0.08, [name])

    @_guarded
    def log_geofence(self, safety_config: Any) -> None:
        """The `gcs.flight.safety.SafetyConfig` fence (cylinder/box between min and max altitude), static."""
        strips = geofence_strips(safety_config)
        if strips:
            self._emit(None, ENTITIES["geofence"], "strips", strips, COLORS["fence"], 0.1, None)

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
            self._emit(
                t,
                ENTITIES["vehicle_events"],
                "text",
                f"mode {state.mode}, {'armed' if state.armed else 'disarmed'}",
                "INFO",
            )
        pos = state.pos_ned_m
        if all(_finite(x) for x in pos):
            last = self._last_path_point
            if last is None or math.dist(last, pos) >= self.path_spacing_m:
                self._last_path_point = cast(Vec3, tuple(float(x) for x in pos))  # pos is a Vec3
                self._path.append(self._last_path_point)
                self._path_dirty = True
            if self._path_dirty and self._limiter.allow("path", t, self.path_hz):
                self._emit_path(t)
                self._path_dirty = False
                if len(self._path) >= self.path_segment_points:
                    self._path_segment += 1
                    self._path = [self._path[-1]]  # the next segment starts where this one ended
        if not self._limiter.allow("state", t, self.state_hz):
            self.rate_limited += 1
            return
        if not self._glyph_sent:
            self._glyph_sent = True
            self._emit(None, ENTITIES["glyph"], "glyph", quad_glyph(self.glyph_arm_m))
        if all(_finite(x) for x in pos):
            self._emit(
                t,
                ENTITIES["vehicle"],
                "pose",
                tuple(pos),
                quaternion_xyzw(state.roll_rad, state.pitch_rad, state.yaw_rad),
            )
        for axis, v in zip(AXES, state.vel_ned_m_s):
            self._scalar(t, f"{ENTITIES['velocity']}/{axis}/measured", v, "measured", COLORS["measured"])

    @_guarded
    def log_setpoint(self, sp: Setpoint) -> None:
        """The setpoint that left the GCS: position marker, velocity arrow and velocity series."""
        t = sp.t_s
        if not self._limiter.allow("setpoint", t, self.setpoint_hz):
            self.rate_limited += 1
            return
        origin = sp.pos_ned_m or self._last_path_point
        if sp.pos_ned_m is not None and all(_finite(x) for x in sp.pos_ned_m):
            self._emit(t, ENTITIES["setpoint_position"], "points", [tuple(sp.pos_ned_m)], COLORS["setpoint"], 0.25)
        if sp.vel_ned_m_s is not None and all(_finite(x) for x in sp.vel_ned_m_s):
            vel: Vec3 | None = sp.vel_ned_m_s
            if sp.frame == SetpointFrame.BODY_NED:
                # body velocity is rotated by heading only; without a yaw we cannot place it, so skip the arrow
                vel = None
            if vel is not None:
                if origin is not None:
                    self._emit(t, ENTITIES["setpoint_velocity"], "arrow", tuple(origin), tuple(vel))
                for axis, v in zip(AXES, vel):
                    self._scalar(t, f"{ENTITIES['velocity']}/{axis}/setpoint", v, "setpoint", COLORS["setpoint_series"])

    @_guarded
    def log_control(
        self,
        t_s: float,
        *,
        gains: Mapping[str, Any] | None = None,
        cross_track_m: float | None = None,
        altitude_error_m: float | None = None,
        vel_cmd_ned_m_s: Sequence[float] | None = None,
    ) -> None:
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
                self._scalar(t_s, f"{ENTITIES['velocity']}/{axis}/controller", v, "controller", COLORS["controller"])
        if gains:
            axes = list(gains)
            triplets = [_gain_triplet(gains[a]) for a in axes]
            for k, gname in enumerate(("kp", "ki", "kd")):
                values = [t[k] if t is not None else math.nan for t in triplets]
                entity = f"{ENTITIES['gains']}/{gname}"
                key = (entity, tuple(axes))
                if key not in self._series_styled:  # one series per axis, named once
                    self._series_styled.add(key)
                    self._emit(None, entity, "series_style", [f"{gname} {a}" for a in axes], None)
                self._emit(t_s, entity, "scalar", [float(v) for v in values])

    @_guarded
    def log_authority(
        self,
        authority: Authority | None = None,
        *,
        t_s: float | None = None,
        alpha: float | None = None,
        holder: str | None = None,
        switched: bool | None = None,
        reason: str = "",
        score: float | None = None,
    ) -> None:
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
            brain = (
                1.0
                if holder == "brain"
                else 0.0
                if holder == "assistant"
                else (float(alpha) if alpha is not None else 0.5)
            )
            self._scalar(t_s, ENTITIES["brain"], brain, "brain holds")
        if score is not None:
            self._scalar(t_s, ENTITIES["score"], score, "arbiter score")

    @_guarded
    def log_bci(self, cmd: BciCommand) -> None:
        """A decoded BCI command: a text event and the confidence series."""
        self._emit(
            cmd.t_s,
            ENTITIES["bci_events"],
            "text",
            f"{cmd.intent.value} ({cmd.confidence:.2f}) from {cmd.source}"
            + (f" [{cmd.label}]" if cmd.label and cmd.label != cmd.intent.value else ""),
            "INFO",
        )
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
            self._emit(
                entry.t_s,
                ENTITIES["bci_events"],
                "text",
                f"{action} ({entry.reason}): {what}{conf_text}" + (f" {entry.detail}" if entry.detail else ""),
                "WARN",
            )

    @_guarded
    def log_event(self, t_s: float, text: str, level: str = "INFO") -> None:
        """A free-text flight event (takeoff, offboard, fence clamp, landing …)."""
        self._emit(t_s, ENTITIES["log_events"], "text", str(text), level.upper())

    @_guarded
    def log_tracking(self, err: TrackingError) -> None:
        """The flight's tracking error at one control step (cross-track: the summary's metric)."""
        if not self._limiter.allow("tracking", err.t_s, self.control_hz):
            self.rate_limited += 1
            return
        self._scalar(err.t_s, ENTITIES["cross_track"], err.cross_track_m, "cross-track (m)")
        self._scalar(err.t_s, ENTITIES["altitude_error"], err.altitude_error_m, "altitude error (m)")

    @_guarded
    def log_radio(self, st: Any) -> None:
        """One report of the telemetry radio (`gcs.vehicle.radio.RadioStatus`): both RSSIs, its buffer, errors."""
        self._scalar(st.t_s, ENTITIES["radio_rssi"], st.rssi, "radio RSSI (SiK units)")
        self._scalar(st.t_s, ENTITIES["radio_remrssi"], st.remrssi, "radio remote RSSI (SiK units)")
        self._scalar(st.t_s, ENTITIES["radio_txbuf"], st.txbuf_pct, "radio buffer free (%)")
        self._scalar(st.t_s, ENTITIES["radio_errors"], st.rxerrors, "radio packets lost (rxerrors)")
        self._scalar(st.t_s, ENTITIES["radio_fixed"], st.fixed, "radio packets corrected (fixed)")

    @_guarded
    def log_step(self, step: ControlStep) -> None:
        """One controller step: the assistant's gains per axis and the controller's velocity (before safety)."""
        g = step.gains
        gains = None if g is None else {axis: (g.kp[k], g.ki[k], g.kd[k]) for k, axis in enumerate(AXES)}
        self.log_control(step.t_s, gains=gains, vel_cmd_ned_m_s=step.setpoint.vel_ned_m_s)

    async def follow(
        self,
        *,
        state: Topic[VehicleState] | None = None,
        setpoint: Topic[Setpoint] | None = None,
        authority: Topic[Authority] | None = None,
        bci: Topic[BciCommand] | None = None,
        maxsize: int = 4,
    ) -> None:
        """Log what these topics publish until they close (a TaskGroup task).

        Topics drop the oldest value for a slow reader, so this task can never stall a publisher.
        """
        pairs = [
            (state, self.log_state),
            (setpoint, self.log_setpoint),
            (authority, self.log_authority),
            (bci, self.log_bci),
        ]
        async with asyncio.TaskGroup() as tg:
            for topic, fn in pairs:
                if topic is not None:
                    tg.create_task(topic.subscribe(maxsize=maxsize).forward(fn))

    # ------------------------------------------------------------------ lifecycle
    def close(self, timeout_s: float = 10.0) -> None:
        """Flush the current path segment, drain the queue and stop the worker (waits <= timeout_s)."""
        if self._thread is None:
            return
        if self._path_dirty and self._path and self._last_state_t is not None:
            with contextlib.suppress(Exception):  # the newest stretch of path since the last re-log
                self._emit_path(self._last_state_t)
            self._path_dirty = False
        self._writer.closing = True
        self._wake.set()
        self._thread.join(timeout_s)
        if self._thread.is_alive():
            log.warning("rerun sink: worker did not finish within %.1f s; recording may be incomplete", timeout_s)
        self._thread = None
        self._enabled = False

    # ------------------------------------------------------------------ worker thread
