"""One whole flight as one coroutine: connect, wait ready, arm, take off, offboard/GUIDED, control loop, land.

Owns: the flight sequence and its policies (link loss `resume`/`abort`, what SIGINT/SIGTERM does, ending after
the track or `duration_s`), supervising every long-lived task in one `asyncio.TaskGroup` (link, session,
streamer, control loop, plus any extra sinks the caller adds), flight metrics and the summary.
The control law is a plug-in (`ControlLaw`); `AutopilotBaseline` streams the reference position + velocity
feed-forward and lets the autopilot's own position controller track it. All timers are loop-clock timers, so
`gcs.core.clock.ScaledTimeLoop(N)` runs the whole flight N times faster; the control `dt` comes from vehicle
timestamps (LOCAL_POSITION_NED.time_boot_ms), and the reference advances on vehicle time.
Must not: encode MAVLink (`gcs.link`), clamp setpoints (`gcs.flight.safety`), or block.
"""
from __future__ import annotations

import asyncio
import contextlib
import logging
import math
import signal
from collections.abc import Awaitable, Callable, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Protocol

from controllers.trajectory import Reference, ReferenceGenerator, make_track
from gcs.core.errors import FlightError
from gcs.link.codec import Autopilot
from gcs.link.mavlink_link import DEFAULT_COMPID, DEFAULT_SYSID, MavlinkLink
from gcs.link.params import read_param
from gcs.flight.safety import SafetyConfig, SafetyEnvelope
from gcs.vehicle.session import CommandError, LinkLostError, SessionConfig, VehicleSession
from gcs.flight.streamer import DOWNLINK_GRACE_S, SetpointStreamer
from gcs.core.topic import Topic
from gcs.core.types import Setpoint, VehicleState

log = logging.getLogger(__name__)

LINK_POLICIES = ("resume", "abort")
SIGNAL_ACTIONS = ("land", "hold")


class ControlLaw(Protocol):
    """What the flight calls once per new vehicle position sample.

    `t_s` session clock (stamp the Setpoint with it), `dt_s` from vehicle timestamps, `ref` the reference now.
    Optional: `diagnostics() -> dict` (logged by sinks), `reset(state)` on (re-)engagement (bumpless transfer).
    """

    name: str

    def step(self, t_s: float, dt_s: float, state: VehicleState, ref: Reference) -> Setpoint: ...


class AutopilotBaseline:
    """The `autopilot` control mode: reference position + velocity feed-forward + path heading."""

    name = "autopilot"

    def step(self, t_s: float, dt_s: float, state: VehicleState, ref: Reference) -> Setpoint:
        return Setpoint(t_s=t_s, pos_ned_m=ref.pos_ned_m, vel_ned_m_s=ref.vel_ned_m_s, yaw_rad=ref.yaw_rad)


@dataclass(frozen=True, slots=True)
class FlightConfig:
    connect: Any                             # URL, LoopbackEnd or transport
    track: str = "runway"
    altitude_m: float = 5.0
    speed_m_s: float = 3.0
    laps: int = 1
    duration_s: float | None = None          # end after this long on the track (hover: required)
    control: str = "autopilot"
    tlog: str | Path | None = None
    link_policy: str = "resume"              # resume | abort
    signal_action: str = "land"              # what SIGINT/SIGTERM does: land | hold
    heartbeat_timeout_s: float = 30.0
    ready_timeout_s: float = 120.0
    arm_retry_s: float = 30.0                # keep retrying boot-time arming refusals this long
    link_wait_s: float = 30.0                # after a loss: how long to wait for the link to come back
    land_timeout_s: float = 90.0
    stream_hz: float = 20.0
    stale_s: float = 0.5
    budget_bytes_s: float | None = None
    sysid: int = DEFAULT_SYSID
    compid: int = DEFAULT_COMPID
    session: SessionConfig = field(default_factory=SessionConfig)
    safety: SafetyConfig = field(default_factory=SafetyConfig)
    track_dims: dict = field(default_factory=dict)

    def __post_init__(self) -> None:
        if self.link_policy not in LINK_POLICIES:
            raise ValueError(f"link policy must be one of {', '.join(LINK_POLICIES)}, got {self.link_policy!r}")
        if self.signal_action not in SIGNAL_ACTIONS:
            raise ValueError(f"signal action must be land or hold, got {self.signal_action!r}")
        if not self.altitude_m > 0:
            raise ValueError(f"altitude must be > 0 m, got {self.altitude_m!r}")
        if self.duration_s is not None and not self.duration_s > 0:
            raise ValueError(f"duration must be > 0 s, got {self.duration_s!r}")


@dataclass(slots=True)
class FlightResult:
    completed: bool = False
    exit_reason: str = ""
    control: str = ""
    track: str = ""
    laps: int = 0
    duration_s: float = 0.0
    rms_cross_track_m: float = math.nan
    max_cross_track_m: float = math.nan
    rms_altitude_error_m: float = math.nan
    setpoints_sent: int = 0
    commands_retried: int = 0
    fence_clamps: int = 0
    link_losses: int = 0
    bci_commands_received: int = 0
    bci_authority_fraction: float = 0.0
    switches: int = 0
    autopilot: str = ""
    gcs_failsafe: str = ""               # ArduPilot: FS_GCS_ENABLE as read at connect ("off", "unknown", ...)
    clamps: dict = field(default_factory=dict)
    stale_holds: int = 0
    link_loss_fraction: float = 0.0
    samples: int = 0

    def summary(self) -> dict:
        out = {k: getattr(self, k) for k in self.__slots__}  # type: ignore[attr-defined]
        for k, v in out.items():
            if isinstance(v, float) and not math.isfinite(v):
                out[k] = None
        return out


class _Metrics:
    def __init__(self) -> None:
        self.n = 0
        self.sum_ct2 = 0.0
        self.max_ct = 0.0
        self.sum_alt2 = 0.0

    def add(self, cross_track_m: float, alt_err_m: float) -> None:
        self.n += 1
        self.sum_ct2 += cross_track_m * cross_track_m
        self.max_ct = max(self.max_ct, abs(cross_track_m))
        self.sum_alt2 += alt_err_m * alt_err_m


TaskFactory = Callable[["Flight"], Awaitable[None]]


class Flight:
    """Build with a config (and optionally a control law and extra long-lived tasks), then `await run()`."""

    def __init__(self, config: FlightConfig, control_law: ControlLaw | None = None,
                 extra_tasks: Sequence[TaskFactory] = ()) -> None:
        self.config = config
        if control_law is None:
            if config.control != "autopilot":
                raise ValueError(f"control {config.control!r} needs a control law (only 'autopilot' is built in)")
            control_law = AutopilotBaseline()
        self.law = control_law
        self.extra_tasks = list(extra_tasks)
        self.track = make_track(config.track, altitude_m=config.altitude_m, **config.track_dims)
        self.reference = ReferenceGenerator(self.track, speed_m_s=config.speed_m_s, laps=config.laps)
        self.envelope = SafetyEnvelope(config.safety)
        self.link = MavlinkLink(config.connect, sysid=config.sysid, compid=config.compid, tlog=config.tlog)
        self.session = VehicleSession(self.link, config.session)
        # downlink grace: a 1.5-2.8 s telemetry hiccup (radio stream slowdown) must not end PX4's OFFBOARD
        self.streamer = SetpointStreamer(self.session, self.envelope, config.stream_hz, config.stale_s,
                                         config.budget_bytes_s, downlink_grace_s=DOWNLINK_GRACE_S)
        self.result = FlightResult(control=self.law.name, track=config.track)
        self.metrics = _Metrics()
        self.phase = "init"
        self.airborne = False
        self._abort_reason: str | None = None
        self._abort = asyncio.Event()
        self.control_task: asyncio.Task | None = None
        self._control_stop = False
        self.last_reference: Reference | None = None
        # optional: the track counts as finished only when this says so (e.g. the vehicle itself flew the
        # whole lap); the flight then goes on for at most `overtime_s` after the reference has ended
        self.end_condition: Callable[[], bool] | None = None
        self.overtime_s = 120.0
        self._ref_done_t: float | None = None
        # topics for sinks (Rerun, zenoh, UI): states and events are on `session`, sent setpoints on `streamer.sent`
        self.references: Topic[Reference] = Topic("reference")
        self.commands: Topic[Setpoint] = Topic("control_output")      # the law's output, before safety
        self.diagnostics: Topic[dict] = Topic("control_diagnostics")

    # ---- external control -------------------------------------------------------------------------------------
    def request_abort(self, reason: str) -> None:
        """End the flight early (SIGINT, UI, e-stop): the vehicle lands or holds per `signal_action`."""
        if self._abort_reason is None:
            log.info("abort requested: %s", reason)
            self._abort_reason = reason
        self._abort.set()

    def install_signal_handlers(self) -> Callable[[], None]:
        """SIGINT/SIGTERM -> request_abort (a second signal cancels hard). Returns an uninstaller."""
        loop = asyncio.get_running_loop()
        main = asyncio.current_task()
        count = {"n": 0}

        def on_signal(signame: str) -> None:
            count["n"] += 1
            if count["n"] > 1 and main is not None:
                main.cancel()
            self.request_abort(f"interrupted by {signame}")

        installed = []
        for sig in (signal.SIGINT, signal.SIGTERM):
            with contextlib.suppress(NotImplementedError, RuntimeError, ValueError):
                loop.add_signal_handler(sig, on_signal, sig.name)
                installed.append(sig)

        def uninstall() -> None:
            for sig in installed:
                with contextlib.suppress(Exception):
                    loop.remove_signal_handler(sig)
        return uninstall

    # ---- the flight -------------------------------------------------------------------------------------------
    async def run(self) -> FlightResult:
        """Fly the whole flight; returns the result (completed or not). Never leaves a task running."""
        await self.link.open()
        try:
            async with asyncio.TaskGroup() as tg:
                helpers = [tg.create_task(self.link.run(), name="link"),
                           tg.create_task(self.session.run(), name="session"),
                           tg.create_task(self.streamer.run(), name="streamer")]
                helpers += [tg.create_task(factory(self), name=getattr(factory, "__name__", "extra"))
                            for factory in self.extra_tasks]
                try:
                    await self._mission(tg)
                finally:
                    for t in helpers:
                        t.cancel()
                    if self.control_task is not None:
                        self.control_task.cancel()
        except* FlightError as eg:
            self.result.exit_reason = self.result.exit_reason or str(eg.exceptions[0])
        except* Exception as eg:  # a crashed helper task: the vehicle was put down in _mission's finally
            log.error("flight task failed", exc_info=eg.exceptions[0])
            self.result.exit_reason = self.result.exit_reason or f"internal error: {eg.exceptions[0]!r}"
        finally:
            self._fill_result()
            for topic in (self.references, self.commands, self.diagnostics, self.streamer.sent):
                topic.close()
            self.session.close()
            self.link.close()
        return self.result

    async def _mission(self, tg: asyncio.TaskGroup) -> None:
        cfg, s = self.config, self.session
        try:
            self.phase = "connect"
            ap = await s.wait_heartbeat(cfg.heartbeat_timeout_s)
            if ap == Autopilot.GENERIC:
                raise FlightError("vehicle's autopilot is neither PX4 nor ArduPilot; cannot choose mode encodings")
            self.result.autopilot = ap.value
            if ap == Autopilot.ARDUPILOT:
                await self._until_abort(self._match_ardupilot_gcs_sysid())
            self.phase = "ready"
            await self._until_abort(s.wait_ready(cfg.ready_timeout_s))
            self.phase = "arm"
            self._set_origin()
            if ap == Autopilot.ARDUPILOT:
                await s.set_mode("GUIDED")        # only once the EKF uses GPS: wait_ready checked that
            await self._until_abort(s.arm(retry_for_s=cfg.arm_retry_s))
            self.phase = "takeoff"
            self.airborne = True
            await s.takeoff(cfg.altitude_m)
            if self._abort_reason is not None:
                raise FlightError(self._abort_reason)
            self.phase = "offboard"
            self.streamer.enable()
            await self._until_abort(s.start_offboard(self.streamer))
            self.phase = "track"
            self.control_task = tg.create_task(self._control_loop(), name="control")
            await self._supervise()
        except FlightError as exc:
            self.result.exit_reason = self.result.exit_reason or str(exc)
            log.info("flight ends: %s", exc)          # the caller reports exit_reason once
        finally:
            self._control_stop = True                # the control loop never submits again, even if a
            if self.control_task is not None:        # cancellation were lost on its way in
                self.control_task.cancel()
                with contextlib.suppress(asyncio.CancelledError, Exception):
                    async with asyncio.timeout(1.0):
                        await self.control_task
            self.streamer.hold_position()          # expected end of the producer: hold, quietly
            if self.airborne or s.armed:
                await self._end_safely()
        if not self.result.exit_reason:
            self.result.completed = True
            self.result.exit_reason = "completed"

    async def _match_ardupilot_gcs_sysid(self) -> None:
        """ArduCopter's GCS failsafe counts only heartbeats from sysid SYSID_MYGCS (MAV_GCS_SYSID from 4.6;
        default 255): from any other sysid a lost link never triggers it and the vehicle holds its last target
        indefinitely. With our sysid left at its default, take the vehicle's; a sysid the user chose is kept,
        with a warning when the failsafe is on and cannot see us."""
        s, link = self.session, self.link
        mygcs = None
        for name in ("SYSID_MYGCS", "MAV_GCS_SYSID"):
            mygcs = await read_param(link, s.target_system, s.target_component, name)
            if mygcs is not None:
                break
        if mygcs is None or not 1 <= int(mygcs) <= 255:
            log.warning("could not read SYSID_MYGCS: the vehicle's GCS failsafe may not count this ground station")
            return
        mygcs = int(mygcs)
        fs = await read_param(link, s.target_system, s.target_component, "FS_GCS_ENABLE")
        self.result.gcs_failsafe = "off" if fs == 0 else ("unknown" if fs is None else f"FS_GCS_ENABLE={fs:g}")
        if mygcs == link.sysid:
            return
        if self.config.sysid == DEFAULT_SYSID:
            log.info("ArduPilot listens for its ground station on sysid %d (SYSID_MYGCS): using it instead of %d",
                     mygcs, link.sysid)
            link.set_sysid(mygcs)
        elif fs != 0:
            log.warning("ArduPilot's GCS failsafe (FS_GCS_ENABLE=%s) counts only sysid %d; with --sysid %d a lost "
                        "link will never trigger it", "?" if fs is None else f"{fs:g}", mygcs, link.sysid)

    def _set_origin(self) -> None:
        """Anchor the flight frame (track, fence, altitudes) at the take-off point, not at the autopilot's local
        origin (its EKF origin: fixed at the first GPS fix on ArduPilot, drifting with the baro on PX4)."""
        s = self.session
        if not s.armed and s.state.landed_state in (0, 1):     # disarmed on the ground: where home will be
            origin, where = s.local_position_ned_m(), "take-off point"
        elif s.home_local_ned_m is not None:                   # already armed: the autopilot's home
            origin, where = s.home_local_ned_m, "home"
        else:
            return
        s.set_origin(origin)
        log.info("flight frame origin = %s at local NED (%.2f, %.2f, %.2f) m", where, *origin)

    async def _until_abort(self, aw: Awaitable[Any]) -> Any:
        task = asyncio.ensure_future(aw)
        stop = asyncio.ensure_future(self._abort.wait())
        try:
            await asyncio.wait({task, stop}, return_when=asyncio.FIRST_COMPLETED)
        except BaseException:
            task.cancel()
            raise
        finally:
            stop.cancel()
        if not task.done():
            task.cancel()
            with contextlib.suppress(asyncio.CancelledError):
                await task
            raise FlightError(self._abort_reason or "aborted")
        return task.result()

    async def _supervise(self) -> None:
        """Watch the tracking phase: end on completion, abort, link policy, or the vehicle leaving offboard."""
        cfg, s = self.config, self.session
        loop = asyncio.get_running_loop()
        offboard = s.mode_name("offboard")
        reboots = s.reboots
        while True:
            if self._abort_reason is not None:
                raise FlightError(self._abort_reason)
            if s.reboots != reboots:
                raise FlightError("the autopilot rebooted during the flight (time_boot_ms went back)")
            if self.control_task is not None and self.control_task.done():
                if self.control_task.cancelled():
                    raise FlightError("control loop stopped")
                exc = self.control_task.exception()
                if exc is not None:
                    raise FlightError(f"control loop failed: {exc!r}")
                return                                      # track done / duration reached
            if not s.link_ok:
                await self._on_link_loss()
                continue
            if s.mode != offboard:
                # the pilot or a failsafe took over: never fight it
                raise FlightError(f"vehicle left {offboard} (now {s.mode}){self._reason_suffix(loop.time() - 3)}")
            await asyncio.sleep(0.05)

    def _reason_suffix(self, t0: float) -> str:
        reason = self.session.reason_since(t0)
        return f": {reason}" if reason else ""

    async def _on_link_loss(self) -> None:
        cfg, s = self.config, self.session
        loop = asyncio.get_running_loop()
        t_lost = loop.time()
        self.phase = "link_lost"
        log.warning("link lost during the flight: setpoints stopped, the vehicle's failsafe is in charge")
        if cfg.link_policy == "abort":
            self.result.exit_reason = "link lost"
        if not await s.wait_until(lambda: s.link_ok or self._abort_reason is not None, cfg.link_wait_s):
            raise FlightError(f"link lost and not back after {cfg.link_wait_s:g} s")
        if not s.link_ok:
            raise FlightError(self._abort_reason or "link lost")
        log.warning("link back after %.1f s", loop.time() - t_lost)
        await s.next_heartbeat(3.0)                 # re-sync mode and arming from a fresh HEARTBEAT
        if cfg.link_policy == "abort":
            raise FlightError("link lost")
        if not s.armed:
            raise FlightError(f"link lost; vehicle disarmed meanwhile (mode {s.mode})")
        if s.mode in (s.mode_name("land"), s.mode_name("rtl")):
            raise FlightError(f"link lost; vehicle's failsafe switched to {s.mode}")
        if s.mode != s.mode_name("offboard"):
            log.warning("re-engaging %s (was %s) per link policy 'resume'", s.mode_name("offboard"), s.mode)
            await s.start_offboard(self.streamer)
            reset = getattr(self.law, "reset", None)
            if reset is not None:
                reset(s.state)                      # bumpless re-engagement
        self.phase = "track"

    async def _control_loop(self) -> None:
        """Step the control law on every new position sample; reference time = vehicle time since start."""
        cfg, s = self.config, self.session
        loop = asyncio.get_running_loop()
        t0_boot_ms: int | None = None
        last_boot_ms: int | None = None
        s.position_fresh.clear()
        while True:
            # asyncio.timeout, not wait_for: Python 3.11's wait_for swallows a cancellation that arrives in
            # the same loop pass as a new sample, and this loop then flew on to the end of the track after a
            # landing was asked for (seen under load in the keyboard 'q' test)
            with contextlib.suppress(TimeoutError):
                async with asyncio.timeout(0.2):
                    await s.position_fresh.wait()
            s.position_fresh.clear()
            if self._control_stop:
                return
            state = s.state
            if not s.link_ok or (last_boot_ms is not None and state.time_boot_ms <= last_boot_ms):
                continue                                # nothing new (or a reboot: the supervisor ends the flight)
            if t0_boot_ms is None:
                t0_boot_ms = last_boot_ms = state.time_boot_ms
                reset = getattr(self.law, "reset", None)
                if reset is not None:
                    reset(state)
            dt_s = (state.time_boot_ms - last_boot_ms) / 1000.0 if last_boot_ms is not None else 0.0
            last_boot_ms = state.time_boot_ms
            t_ref = (state.time_boot_ms - t0_boot_ms) / 1000.0
            ref = self.reference.at(t_ref)
            self.last_reference = ref
            now = loop.time()
            sp = self.law.step(now, dt_s, state, ref)
            self.streamer.submit(sp)
            self.references.publish(ref)
            self.commands.publish(sp)
            diagnostics = getattr(self.law, "diagnostics", None)
            if diagnostics is not None:
                self.diagnostics.publish({"t_s": now, **diagnostics()})
            proj = self.track.project(state.pos_ned_m, hint_s_m=ref.s_m)
            ct = proj.horizontal_error_m if self.track.name == "hover" else proj.cross_track_m
            self.metrics.add(ct, proj.altitude_error_m)
            self.result.laps = ref.lap
            self.result.duration_s = t_ref
            if cfg.duration_s is not None and t_ref >= cfg.duration_s:
                return
            if cfg.duration_s is None and ref.done:
                if self.end_condition is None or self.end_condition():
                    return self._hold_here(state)
                if self._ref_done_t is None:
                    self._ref_done_t = t_ref
                if t_ref - self._ref_done_t >= self.overtime_s:
                    log.warning("track not finished %.0f s after the reference ended: ending the flight",
                                self.overtime_s)
                    return self._hold_here(state)

    def _hold_here(self, state: VehicleState) -> None:
        """The track is over: hold where we are until the landing starts (no stale-setpoint alarm)."""
        self.streamer.submit(self.envelope.hold_setpoint(asyncio.get_running_loop().time(), state))

    async def _end_safely(self) -> None:
        """Land (or hold on a signal with signal_action=hold), wait for disarm; PX4: switch to hold after."""
        cfg, s = self.config, self.session
        self.phase = "landing"
        try:
            if not s.link_ok:
                if not await s.wait_until(lambda: s.link_ok, cfg.link_wait_s):
                    self._note(f"link lost; vehicle left to its failsafe in {s.mode}")
                    return
                await s.next_heartbeat(3.0)
            if self._abort_reason is not None and cfg.signal_action == "hold":
                await s.hold()
                self.streamer.disable()
                self.result.exit_reason = f"{self._abort_reason} (vehicle holding in {s.mode})"
                return
            if s.armed:
                await s.land()
                self.streamer.disable()
                if not await s.wait_landed_disarmed(cfg.land_timeout_s):
                    self._note(f"vehicle still armed {cfg.land_timeout_s:g} s after LAND")
                    return
            self.streamer.disable()
            if s.autopilot == Autopilot.PX4:
                # PX4 returns to the mode it had before LAND; from OFFBOARD the next arm is refused
                with contextlib.suppress(FlightError):
                    await s.hold()
            self.airborne = False
            self.phase = "landed"
        except (CommandError, LinkLostError) as exc:
            self._note(f"landing: {exc}")

    def _note(self, reason: str) -> None:
        if not self.result.exit_reason:
            self.result.exit_reason = reason
            log.info("%s", reason)
        else:
            log.warning("%s", reason)

    def _fill_result(self) -> None:
        r, m = self.result, self.metrics
        if self._abort_reason and not r.exit_reason:
            r.exit_reason = self._abort_reason
        if self._abort_reason and r.exit_reason.startswith(self._abort_reason):
            r.completed = False
        if m.n:
            r.rms_cross_track_m = math.sqrt(m.sum_ct2 / m.n)
            r.max_cross_track_m = m.max_ct
            r.rms_altitude_error_m = math.sqrt(m.sum_alt2 / m.n)
        r.samples = m.n
        r.setpoints_sent = self.streamer.setpoints_sent
        r.stale_holds = self.streamer.stale_events
        r.commands_retried = self.session.commands_retried
        r.fence_clamps = self.envelope.fence_clamps
        r.clamps = dict(self.envelope.clamps)
        r.link_losses = self.session.link_losses
        s = self.session
        r.link_loss_fraction = s.link.loss_of(s.target_system, s.target_component) if s.target_system else 0.0


async def fly(config: FlightConfig, control_law: ControlLaw | None = None,
              extra_tasks: Sequence[TaskFactory] = (), handle_signals: bool = False) -> FlightResult:
    """Run one flight; with `handle_signals` SIGINT/SIGTERM land (or hold) before returning."""
    flight = Flight(config, control_law, extra_tasks)
    uninstall = flight.install_signal_handlers() if handle_signals else (lambda: None)
    try:
        return await flight.run()
    finally:
        uninstall()
