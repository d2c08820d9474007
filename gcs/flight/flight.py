"""One whole flight as one coroutine: connect, wait ready, arm, take off, offboard/GUIDED, track, land.

Owns: `FlightConfig`, the flight sequence (`Flight._mission`: heartbeat → (ArduPilot: GCS sysid) → ready →
(`autopilot_fence`: the autopilot's own fence) → the preflight audit (`FlightConfig.preflight`: warn / require /
off; `preflight_targets`) → (ArduPilot: GUIDED) → arm → takeoff → offboard → track → land or hold), the
flight-frame origin, the `FlightPhase` it publishes, and supervising every long-lived task in one
`asyncio.TaskGroup` (link, session, streamer, the BCI pump, the observer tasks, and the control task once
offboard/GUIDED is engaged); its `finally` puts the vehicle down (or holds) whatever ended the flight. Policies
during the track live in
`gcs.flight.supervision`, the control task in `gcs.flight.control`, metrics and the summary in
`gcs.flight.metrics`; `gcs.flight.build.build_flight` constructs all of it. All timers are loop-clock timers,
so `gcs.core.clock.ScaledTimeLoop(N)` runs the whole flight N times faster.
Must not: build the parts it is given, encode MAVLink (`gcs.link`), clamp setpoints (`gcs.flight.safety`), or block.
"""

from __future__ import annotations

import asyncio
import contextlib
import dataclasses
import logging
import math
from collections.abc import Callable, Coroutine, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from gcs.core.errors import FlightError
from gcs.flight.autopilot_fence import AutopilotFenceError, fence_for, install
from gcs.flight.control import ControlTask
from gcs.flight.landing import Lander, LandingConfig
from gcs.flight.metrics import FlightResult, TrackingMetrics, radio_block
from gcs.flight.pipeline import BciPump
from gcs.flight.safety import SafetyConfig, SafetyEnvelope
from gcs.flight.streamer import DEFAULT_RATE_HZ, SPTLN_FRAME_BYTES, SetpointStreamer
from gcs.flight.supervision import ESTOPPED, KILLED, Abort, LinkPolicy, SignalAction, StopButton, TrackSupervisor
from gcs.flight.topics import FlightFeed, FlightPhase
from gcs.link.codec import Autopilot
from gcs.link.mavlink_link import DEFAULT_COMPID, DEFAULT_SYSID, MavlinkLink
from gcs.link.params import read_param
from gcs.link.share import OUT_BUDGET_B_S, LinkShare, OutPolicy
from gcs.link.signing import SigningConfig
from gcs.vehicle.preflight import PreflightMode, Targets
from gcs.vehicle.session import CommandError, LinkLostError, SessionConfig, VehicleSession

log = logging.getLogger(__name__)

PREFLIGHT_WAIT_S = 5.0  # the audit before arming waits this long at most for AUTOPILOT_VERSION & co.

FeedTask = Callable[[FlightFeed], Coroutine[Any, Any, None]]  # a long-lived observer task of one flight (async def)


@dataclass(frozen=True, slots=True)
class FlightConfig:
    connect: Any  # URL, LoopbackEnd or transport
    track: str = "runway"
    altitude_m: float = 5.0
    speed_m_s: float = 3.0
    laps: int = 1
    duration_s: float | None = None  # end after this long on the track (hover: required)
    control: str = "autopilot"  # a ControlMode, or a custom controller's name
    tlog: str | Path | None = None
    link_policy: LinkPolicy = LinkPolicy.RESUME
    signal_action: SignalAction = SignalAction.LAND  # what SIGINT/SIGTERM does
    heartbeat_timeout_s: float = 30.0
    ready_timeout_s: float = 120.0
    arm_retry_s: float = 30.0  # keep retrying boot-time arming refusals this long
    link_wait_s: float = 30.0  # after a loss: how long to wait for the link to come back
    land_timeout_s: float = 90.0
    stream_hz: float = DEFAULT_RATE_HZ
    stale_s: float = 0.5
    budget_bytes_s: float | None = None
    sysid: int = DEFAULT_SYSID
    compid: int = DEFAULT_COMPID
    session: SessionConfig = field(default_factory=SessionConfig)
    safety: SafetyConfig = field(default_factory=SafetyConfig)
    track_dims: dict = field(default_factory=dict)
    signing: SigningConfig | None = None  # MAVLink 2 signing (gcs.link.signing): sign everything, check the vehicle
    # the preflight audit before arming (gcs.vehicle.preflight): off here (library, experiment, tests);
    # `brainpilot fly` defaults to warn ([flight] preflight)
    preflight: PreflightMode = PreflightMode.OFF
    # upload the safety fence (enlarged by safety.autopilot_fence_margin_m) to the autopilot before arming,
    # read it back and compare (gcs.flight.autopilot_fence); off here, on for `brainpilot fly`
    autopilot_fence: bool = False
    # link sharing (`fly --out`, gcs.link.share): the vehicle's traffic forwarded to these URLs and theirs back,
    # their commands refused while brainpilot flies unless out_policy is full; each takes OUT_BUDGET_B_S of a budget
    outs: tuple[Any, ...] = ()  # URLs (or loopback ends: in-process clients)
    out_policy: OutPolicy = OutPolicy.WATCH

    def __post_init__(self) -> None:
        try:
            object.__setattr__(self, "out_policy", OutPolicy(self.out_policy))
        except ValueError:
            raise ValueError(f"out policy must be watch or full, got {self.out_policy!r}") from None
        try:
            object.__setattr__(self, "preflight", PreflightMode(self.preflight))
        except ValueError:
            raise ValueError(f"preflight must be one of {', '.join(PreflightMode)}, got {self.preflight!r}") from None
        try:
            object.__setattr__(self, "link_policy", LinkPolicy(self.link_policy))
        except ValueError:
            raise ValueError(f"link policy must be one of {', '.join(LinkPolicy)}, got {self.link_policy!r}") from None
        try:
            object.__setattr__(self, "signal_action", SignalAction(self.signal_action))
        except ValueError:
            raise ValueError(f"signal action must be land or hold, got {self.signal_action!r}") from None
        if not self.altitude_m > 0:
            raise ValueError(f"altitude must be > 0 m, got {self.altitude_m!r}")
        if self.duration_s is not None and not self.duration_s > 0:
            raise ValueError(f"duration must be > 0 s, got {self.duration_s!r}")


def setpoint_budget(config: FlightConfig) -> float | None:
    """The uplink budget left to brainpilot's own traffic (B/s; None: no budget): `budget_bytes_s` less each
    `--out` client's share (OUT_BUDGET_B_S), which `gcs.link.share` holds the client to."""
    if config.budget_bytes_s is None:
        return None
    return config.budget_bytes_s - len(config.outs) * OUT_BUDGET_B_S


def preflight_targets(config: FlightConfig, sysid: int | None = None) -> Targets:
    """What this flight needs of the vehicle, for the preflight audit: its fence's reach from home, ceiling,
    setpoint rate (bounded by the link budget), stale limit and GCS sysid (`sysid`: the one the link uses now)."""
    s = config.safety
    extent: float | None
    if s.fence == "cylinder":
        extent = s.fence_radius_m
    elif s.fence == "box":
        extent = math.hypot(max(map(abs, s.fence_north_m)), max(map(abs, s.fence_east_m)))
    else:
        extent = None
    rate = config.stream_hz
    budget = setpoint_budget(config)
    if budget is not None:
        rate = min(rate, budget / SPTLN_FRAME_BYTES)
    return Targets(
        gcs_sysid=sysid if sysid is not None else config.sysid,
        adopts_mygcs=config.sysid == DEFAULT_SYSID,
        stream_hz=rate,
        stale_s=config.stale_s,
        fence_extent_m=extent,
        max_alt_m=s.max_alt_m,
        fence_uploaded=config.autopilot_fence and extent is not None,
    )


class Flight:
    """One flight, its parts built and wired by `gcs.flight.build.build_flight`; `await run()` flies it."""

    def __init__(
        self,
        config: FlightConfig,
        *,
        link: MavlinkLink,
        session: VehicleSession,
        envelope: SafetyEnvelope,
        streamer: SetpointStreamer,
        control: ControlTask,
        feed: FlightFeed,
        abort: Abort,
        metrics: TrackingMetrics,
        bci: BciPump | None = None,
        tasks: Sequence[FeedTask] = (),
        share: LinkShare | None = None,
    ) -> None:
        self.config = config
        self.link = link
        self.session = session
        self.envelope = envelope
        self.streamer = streamer
        self.control = control
        self.feed = feed
        self.abort = abort
        self.metrics = metrics
        self.bci = bci
        self.tasks = list(tasks)
        self.result = FlightResult(control=control.controller.name, track=config.track)
        self.supervisor = TrackSupervisor(
            session, streamer, control, abort, self.result, self._set_phase, config.link_policy, config.link_wait_s
        )
        self.lander = Lander(
            session,
            streamer,
            envelope,
            LandingConfig(land_timeout_s=config.land_timeout_s, link_wait_s=config.link_wait_s),
        )
        self.airborne = False
        self.control_task: asyncio.Task | None = None
        self._kill_task: asyncio.Task | None = None
        self.share = share
        if share is not None:  # the clients' commands are refused while brainpilot has the vehicle
            share.flying = lambda: self.supervisor.takeover is None
        self._set_phase(FlightPhase.INIT)

    def _set_phase(self, phase: FlightPhase) -> None:
        self.phase = phase
        self.feed.phase.publish(phase)

    # ---- the flight -------------------------------------------------------------------------------------------
    async def run(self) -> FlightResult:
        """Fly the whole flight; returns the result (completed or not). Never leaves a task running."""
        await self.link.open()
        if self.share is not None:
            try:
                await self.share.open()
            except BaseException:
                self.link.close()
                raise
        try:
            async with asyncio.TaskGroup() as tg:
                helpers = [
                    tg.create_task(self.link.run(), name="link"),
                    tg.create_task(self.session.run(), name="session"),
                    tg.create_task(self.streamer.run(), name="streamer"),
                    tg.create_task(self._stop_buttons(), name="stop-buttons"),
                ]
                if self.bci is not None:
                    helpers.append(tg.create_task(self.bci.run(), name="bci"))
                helpers += [
                    tg.create_task(task(self.feed), name=getattr(task, "__name__", "task")) for task in self.tasks
                ]
                try:
                    await self._mission(tg)
                finally:
                    for t in helpers:
                        t.cancel()
                    if self.control_task is not None:
                        self.control_task.cancel()
                    if self._kill_task is not None and not self._kill_task.done():
                        with contextlib.suppress(asyncio.CancelledError, Exception):
                            await self._kill_task
        except* FlightError as eg:
            self.result.exit_reason = self.result.exit_reason or str(eg.exceptions[0])
        except* Exception as eg:  # a crashed helper task: the vehicle was put down in _mission's finally
            log.error("flight task failed", exc_info=eg.exceptions[0])
            self.result.exit_reason = self.result.exit_reason or f"internal error: {eg.exceptions[0]!r}"
        finally:
            self._fill_result()
            for topic in self.feed.flight_topics():
                topic.close()
            self.session.close()
            if self.share is not None:
                self.share.close()
            self.link.close()
        return self.result

    async def _mission(self, tg: asyncio.TaskGroup) -> None:
        cfg, s, abort = self.config, self.session, self.abort
        try:
            self._set_phase(FlightPhase.CONNECT)
            ap = await s.wait_heartbeat(cfg.heartbeat_timeout_s)
            if ap == Autopilot.GENERIC:
                raise FlightError("vehicle's autopilot is neither PX4 nor ArduPilot; cannot choose mode encodings")
            self.result.autopilot = ap.value
            if ap == Autopilot.ARDUPILOT:
                await abort.until(self._match_ardupilot_gcs_sysid())
            self._set_phase(FlightPhase.READY)
            await abort.until(s.wait_ready(cfg.ready_timeout_s))
            self._set_phase(FlightPhase.ARM)
            self._set_origin()
            if cfg.autopilot_fence:  # first, so the audit sees the fence parameters it sets
                await abort.until(self._install_autopilot_fence(ap))
            if cfg.preflight != PreflightMode.OFF:
                await abort.until(self._preflight())
            if ap == Autopilot.ARDUPILOT:
                await s.set_mode("GUIDED")  # only once the EKF uses GPS: wait_ready checked that
            await abort.until(s.arm(retry_for_s=cfg.arm_retry_s))
            self._set_phase(FlightPhase.TAKEOFF)
            self.airborne = True
            # from the climb on, a mode brainpilot did not ask for is a takeover (PX4 holds after its climb)
            climb = [s.mode_name("takeoff"), s.mode_name("offboard")]
            self.supervisor.watch(*climb, *([s.mode_name("hold")] if ap == Autopilot.PX4 else []))
            # a takeover, kill or abort during the climb ends the wait at once (Abort.wake / request)
            async with abort.interrupting():  # in this task: no extra task, the climb's timing is unchanged
                await s.takeoff(cfg.altitude_m)
            self.supervisor.raise_if_taken_over()
            self._set_phase(FlightPhase.OFFBOARD)
            self.streamer.enable()
            await abort.until(s.start_offboard(self.streamer))  # a takeover ends it too (Abort.wake)
            self.supervisor.raise_if_taken_over()
            self._set_phase(FlightPhase.TRACK)
            self.control_task = tg.create_task(self.control.run(), name="control")
            await self.supervisor.run(self.control_task)
        except FlightError as exc:
            self.result.exit_reason = self.result.exit_reason or str(exc)
            log.info("flight ends: %s", exc)  # the caller reports exit_reason once
        finally:
            self.supervisor.watch()  # what brainpilot asks for from here on is its own, not a takeover
            self.control.stop()  # the control loop never submits again, even if a
            if self.control_task is not None:  # cancellation were lost on its way in
                self.control_task.cancel()
                with contextlib.suppress(asyncio.CancelledError, Exception):
                    async with asyncio.timeout(1.0):
                        await self.control_task
            self.streamer.hold_position()  # expected end of the producer: hold, quietly
            if self.airborne or s.armed:
                await self._end_safely()
        if not self.result.exit_reason:
            self.result.completed = True
            self.result.exit_reason = "completed"

    async def _preflight(self) -> None:
        """The preflight audit, after readiness and before arming: `warn` logs each failing check and flies,
        `require` refuses on any; a hard fault (the autopilot would refuse to arm) refuses in both."""
        from gcs.vehicle import preflight
        from gcs.vehicle.preflight_probe import gather

        gathered = await gather(self.session, PREFLIGHT_WAIT_S)
        checks = preflight.audit(gathered.values(), gathered.snapshot, preflight_targets(self.config, self.link.sysid))
        failing = preflight.failed(checks)
        self.result.preflight = f"{self.config.preflight}: {preflight.summary(checks)}"
        for c in failing:
            log.warning("preflight: FAIL %s = %s (recommended %s): %s", c.name, c.found, c.recommended, c.why)
        hard = preflight.hard_faults(checks)
        if hard:
            raise FlightError(f"preflight: not arming: {preflight.one_line(hard)}")
        if failing and self.config.preflight == PreflightMode.REQUIRE:
            raise FlightError(f"preflight failed (require), not arming: {preflight.one_line(failing)}")
        if failing:
            log.info("preflight: %d check(s) fail; flying anyway (--preflight warn)", len(failing))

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
            log.info(
                "ArduPilot listens for its ground station on sysid %d (SYSID_MYGCS): using it instead of %d",
                mygcs,
                link.sysid,
            )
            link.set_sysid(mygcs)
        elif fs != 0:
            log.warning(
                "ArduPilot's GCS failsafe (FS_GCS_ENABLE=%s) counts only sysid %d; with --sysid %d a lost "
                "link will never trigger it",
                "?" if fs is None else f"{fs:g}",
                mygcs,
                link.sysid,
            )

    def _set_origin(self) -> None:
        """Anchor the flight frame (track, fence, altitudes) at the take-off point, not at the autopilot's local
        origin (its EKF origin: fixed at the first GPS fix on ArduPilot, drifting with the baro on PX4)."""
        s = self.session
        if not s.armed and s.state.landed_state in (0, 1):  # disarmed on the ground: where home will be
            origin, where = s.local_position_ned_m(), "take-off point"
        elif s.home_local_ned_m is not None:  # already armed: the autopilot's home
            origin, where = s.home_local_ned_m, "home"
        else:
            return
        s.set_origin(origin)
        log.info("flight frame origin = %s at local NED (%.2f, %.2f, %.2f) m", where, *origin)

    async def _install_autopilot_fence(self, ap: Autopilot) -> None:
        """The safety fence, enlarged by its margin, on the autopilot itself (around the take-off point) and read
        back identical, or a FlightError: a vehicle whose own fence is not what we asked for is not armed."""
        s = self.session
        home, home_local = s.state.home_lat_lon_alt, s.home_local_ned_m
        if home is None or home_local is None:
            raise FlightError("not arming: autopilot fence: the vehicle reported no home position to draw it around")
        o = s.origin_ned_m
        fence = fence_for(self.config.safety, home[0], home[1], (o[0] - home_local[0], o[1] - home_local[1]))
        if fence is None:
            log.warning("[safety] fence = none: the autopilot's own fence is left as it is")
            return
        try:
            await install(
                self.link, s.target_system, s.target_component, ap, fence, self.config.safety.autopilot_fence_action
            )
        except AutopilotFenceError as exc:
            raise FlightError(f"not arming: {exc}") from None
        self.result.autopilot_fence = fence.kind

    async def _end_safely(self) -> None:
        """Land (or hold on a signal with signal_action=hold), wait for disarm; PX4: switch to hold after.
        Landing is `gcs.flight.landing.Lander`'s fallback chain (LAND, the land mode, a GCS descent)."""
        cfg, s, abort = self.config, self.session, self.abort
        if self.supervisor.takeover is not None:  # the pilot always wins: no land, mode or disarm command
            await self.supervisor.stand_by()
            return
        if self._kill_task is not None:  # killed: the force disarm, nothing else (no land, no mode)
            await asyncio.shield(self._kill_task)
            return
        self._set_phase(FlightPhase.LANDING)
        try:
            if not s.link_ok:
                if not await s.wait_until(lambda: s.link_ok, cfg.link_wait_s):
                    self._note(f"link lost; vehicle left to its failsafe in {s.mode}")
                    return
                await s.next_heartbeat(3.0)
            if abort.reason is not None and cfg.signal_action is SignalAction.HOLD and not self.result.estop:
                await s.hold()
                self.streamer.disable()
                self.result.exit_reason = f"{abort.reason} (vehicle holding in {s.mode})"
                return
            if s.armed:
                outcome = await self.lander.land()
                self.result.landing = outcome.path.value
                if outcome.left_for is not None:  # the pilot took over while landing: stand by, send nothing
                    self.supervisor.take_over(outcome.note, left=outcome.left_from)
                    await self.supervisor.stand_by()
                    return
                if not outcome.disarmed:
                    self._note(outcome.note)
                    return
            self.streamer.disable()
            if s.autopilot == Autopilot.PX4:
                # PX4 returns to the mode it had before LAND; from OFFBOARD the next arm is refused
                with contextlib.suppress(FlightError):
                    await s.hold()
            self.airborne = False
            self._set_phase(FlightPhase.LANDED)
        except (CommandError, LinkLostError) as exc:
            self._note(f"landing: {exc}")

    # ---- stop buttons -----------------------------------------------------------------------------------------
    async def _stop_buttons(self) -> None:
        """Act on the operator's stop buttons (`Abort.press`): an e-stop makes every outgoing setpoint a brake to
        a hover (`SafetyEnvelope.engage_estop`) and ends the flight with the normal landing (`_end_safely`); a
        kill stops the stream and force-disarms at once (COMPONENT_ARM_DISARM 0, 21196: the vehicle falls).
        After a takeover neither sends anything: the pilot always wins."""
        while True:
            button, source = await self.abort.stops.get()
            if self.supervisor.takeover is not None:
                log.warning("%s from %s ignored: the pilot has the vehicle (nothing is sent)", button.value, source)
                continue
            if button is StopButton.KILL:
                if self._kill_task is None:
                    self._kill_task = asyncio.ensure_future(self._kill(source))
                continue
            if self.result.estop or self._kill_task is not None:
                continue
            self.result.estop = True
            self.envelope.engage_estop("hold")
            self.result.exit_reason = self.result.exit_reason or f"{ESTOPPED} ({source})"
            log.warning("E-STOP (%s): braking to a hover, then landing", source)
            self.abort.request(f"{ESTOPPED} ({source})")

    async def _kill(self, source: str) -> None:
        s = self.session
        self.supervisor.watch()  # the disarm that follows is ours, not a takeover
        self.streamer.disable()
        self.control.stop()
        self.result.killed = True
        self.result.exit_reason = KILLED
        log.critical("KILL (%s): force disarm now, the vehicle falls", source)
        self.abort.request(KILLED)
        try:
            await s.disarm(force=True)
        except FlightError as exc:  # CommandError, LinkLostError
            log.error("kill: force disarm failed: %s", exc)
            self.result.exit_reason = f"{KILLED}; force disarm failed: {exc}"
            return
        self.airborne = False
        log.warning("kill: vehicle disarmed (forced) in %s", s.mode)
        self._set_phase(FlightPhase.LANDED)

    def _note(self, reason: str) -> None:
        if not self.result.exit_reason:
            self.result.exit_reason = reason
            log.info("%s", reason)
        else:
            log.warning("%s", reason)

    def _fill_result(self) -> None:
        r, abort = self.result, self.abort
        if abort.reason and not r.exit_reason:
            r.exit_reason = abort.reason
        if abort.reason and r.exit_reason.startswith(abort.reason):
            r.completed = False
        self.metrics.fill(r)
        r.setpoints_sent = self.streamer.setpoints_sent
        r.stale_holds = self.streamer.stale_events
        r.commands_retried = self.session.commands_retried
        r.fence_clamps = self.envelope.fence_clamps
        r.clamps = dict(self.envelope.clamps)
        r.link_losses = self.session.link_losses
        stats = self.link.signing_stats()
        r.signing = None if stats is None else dataclasses.asdict(stats)
        r.out = None if self.share is None else self.share.summary()
        radio, st = self.session.radio, self.streamer
        if radio.report.reports:
            r.radio = radio_block(
                radio.report,
                radio.adaptive,
                st.rate_min_hz,
                st.rate_mean_hz,
                setpoint_rate_floor_hz=st.floor_hz(),
                telemetry_rerequests=self.session.streams.radio_rerequests,
            )
        s = self.session
        r.link_loss_fraction = s.link.loss_of(s.target_system, s.target_component) if s.target_system else 0.0
