"""One vehicle over one MAVLink link: `VehicleSession`, the facade over the vehicle layer (`gcs.vehicle`).

Owns: composing the parts — `LinkWatch` (which component is the vehicle, link-loss watch), `Telemetry` (HEARTBEAT
and telemetry decoded into `gcs.core.types.VehicleState` on a `Topic`, reboots, stale samples), `Streams` (telemetry
requests and the rate watch), `Commands` (COMMAND_LONG with ACKs, retries, IN_PROGRESS, `CommandError`),
`FlightFrame` (the flight frame's origin), `Readiness` (the pre-arm checks), `StatusTexts`, `VehicleClock` (the
vehicle's clock rate from LOCAL_POSITION_NED's time_boot_ms) and `RadioWatch` (the telemetry radio's RADIO_STATUS
and its flow control, read first: the radio is never the vehicle) — routing every message from the link through them in
one fixed order, what the vehicle's clock means (one warning when it does not run at our `--speedup`; the rate
watch's expected rates scaled by it; on a `--speedup auto` loop, the loop's factor retuned to follow it; one
warning when telemetry queues up against it), the long-lived `run()` task, and the mode/arm/takeoff/land verbs
with their per-autopilot quirks (mavlink-notes §2-§4).
The parts' public state reads through properties here, under the names it always had.
Must not: stream setpoints (that is `gcs.flight.streamer`), decide flight policy (`gcs.flight.flight`), block,
or read any clock but the loop's.
"""

from __future__ import annotations

import asyncio
import contextlib
import logging
import math
from collections import deque
from collections.abc import AsyncIterator, Callable
from typing import Any

from pymavlink.dialects.v20 import ardupilotmega as mavlink

from gcs.core import clock
from gcs.core.clock import now
from gcs.core.errors import FlightError
from gcs.core.topic import Topic
from gcs.core.types import Setpoint, Vec3, VehicleState
from gcs.link import codec
from gcs.link.codec import Autopilot
from gcs.link.mavlink_link import MavlinkLink
from gcs.vehicle.commands import RESULT_NAMES, CommandError, Commands, LinkLostError
from gcs.vehicle.config import SessionConfig
from gcs.vehicle.events import EventKind, SessionEvent, StatusTexts
from gcs.vehicle.frames import FlightFrame
from gcs.vehicle.modes import ModeRole, mode_for
from gcs.vehicle.radio import RadioWatch
from gcs.vehicle.readiness import Readiness
from gcs.vehicle.streams import Streams
from gcs.vehicle.telemetry import Telemetry
from gcs.vehicle.vclock import ClockReading, VehicleClock
from gcs.vehicle.watch import LinkWatch

__all__ = [
    "RESULT_NAMES",
    "CommandError",
    "EventKind",
    "LinkLostError",
    "ModeRole",
    "SessionConfig",
    "SessionEvent",
    "VehicleSession",
]

log = logging.getLogger(__name__)

LANDED_ON_GROUND, LANDED_IN_AIR, LANDED_TAKEOFF, LANDED_LANDING = 1, 2, 3, 4  # MAV_LANDED_STATE

# the vehicle's clock (gcs.vehicle.vclock), in wall seconds on a scaled loop (session seconds on virtual time): how
# often the fit is read, its window and minimum span, how far from our rate is a mismatch worth one warning
# (measured over MISMATCH_SPAN_S), and on a --speedup auto loop how far off it must be, over how long a fit, before
# the loop's factor follows it (the first lock as soon as the fit has its minimum span; later ones by at most
# FOLLOW_STEP x per fit)
CLOCK_CHECK_S = 0.5
CLOCK_WINDOW_S = 10.0
CLOCK_MIN_SPAN_S = 2.0
MISMATCH_TOLERANCE = 0.1
MISMATCH_SPAN_S = 9.0
FOLLOW_TOLERANCE = 0.03
FOLLOW_SPAN_S = 5.0
FOLLOW_STEP = 1.5
LAG_WARN_S = 0.25  # the newest telemetry this much later than the least-delayed (wall s), LAG_CHECKS checks in a row
LAG_CHECKS = 3
FOLLOW_LOCK_TIMEOUT_S = 10.0  # wait_ready on a --speedup auto loop waits this long for the first lock


def _wall_scale(loop: Any) -> float:
    """Session seconds per wall second (1 on virtual time: there, spans are session seconds)."""
    speedup = clock.speedup_of(loop)
    return speedup if math.isfinite(speedup) else 1.0


def clock_mismatch_text(rate: float, span_s: float, speedup: float) -> str:
    """The one warning for a vehicle whose clock runs at `rate` x ours, measured over `span_s` wall seconds,
    when we run at `speedup` (inf: virtual time, `span_s` session seconds)."""
    span = f"measured over {span_s:.0f} s"
    if math.isinf(speedup):
        return (
            f"the vehicle's clock runs at {rate:.2f}x brainpilot's ({span}; brainpilot on virtual time): "
            "telemetry rates and timeouts are off by that factor"
        )
    vehicle = rate * speedup
    return (
        f"the vehicle's clock runs at {vehicle:.1f}x real time ({span}), brainpilot at {speedup:.1f}x "
        f"(--speedup {speedup:g}): use --speedup {_round_speedup(vehicle)} or --speedup auto"
    )


def _round_speedup(x: float) -> str:
    return f"{round(x):d}" if x >= 2 else f"{x:.2g}"


class VehicleSession:
    """The vehicle as seen through `link`. Run `run()` as a long-lived task; then use the async verbs."""

    def __init__(self, link: MavlinkLink, config: SessionConfig | None = None) -> None:
        self.link = link
        self.config = config or SessionConfig()
        self.states: Topic[VehicleState] = Topic("vehicle_state")
        self.events: Topic[SessionEvent] = Topic("session_events")
        self.frame = FlightFrame()
        self.watch = LinkWatch(link, self.config, self.events)
        self.texts = StatusTexts(self.events)
        self.vclock = VehicleClock()
        self.commands = Commands(link, self.config, self.watch, self.texts, self.vclock)
        #: send COMMAND_LONG and wait for its ACK: `gcs.vehicle.commands.Commands.command`
        self.command = self.commands.command
        # the telemetry radio's own reports (sysid 51 on SiK) and its flow control: read before the vehicle watch
        self.radio = RadioWatch(
            self.config.radio_adaptive,
            own_sysid=lambda: link.sysid,
            vehicle=lambda: (self.watch.target_system, self.watch.target_component),
        )
        self.streams = Streams(link, self.config, self.watch, self.commands, self.radio)
        self.telemetry = Telemetry(self.watch, self.frame, self.streams, self.states, self.events)
        self.readiness = Readiness(self.config, self.watch, self.telemetry, self.texts)
        self.clock_mismatch: str | None = None  # the warning, once given
        self.clock_follows = 0  # times a --speedup auto loop changed its factor to the vehicle's clock
        self._clock_checked_s: float | None = None
        self.telemetry_lag: str | None = None  # the warning, once given
        self._lagging_checks = 0
        self._handlers = {
            **self.telemetry.handlers,
            "STATUSTEXT": self.texts.on_statustext,
            "COMMAND_ACK": self.commands.on_ack,
        }
        link.add_handler(self._on_message)

    # ---- the parts' state, under its old names --------------------------------------------------------------
    @property
    def autopilot(self) -> Autopilot | None:
        return self.watch.autopilot

    @property
    def target_system(self) -> int:
        return self.watch.target_system

    @property
    def target_component(self) -> int:
        return self.watch.target_component

    @property
    def vehicle_type(self) -> int:
        return self.watch.vehicle_type

    @property
    def last_rx_s(self) -> float | None:
        return self.watch.last_rx_s

    @property
    def link_ok(self) -> bool:
        """Heard from the vehicle within link_timeout_s."""
        return self.watch.link_ok

    @property
    def link_losses(self) -> int:
        return self.watch.link_losses

    @property
    def other_component_msgs(self) -> int:
        """Messages from the vehicle's sysid but not its autopilot component: ignored."""
        return self.watch.other_component_msgs

    @property
    def system_status(self) -> int:
        return self.telemetry.system_status

    @property
    def base_mode(self) -> int:
        return self.telemetry.base_mode

    @property
    def custom_mode(self) -> int:
        return self.telemetry.custom_mode

    @property
    def mode(self) -> str:
        return self.telemetry.mode

    @property
    def armed(self) -> bool:
        return self.telemetry.armed

    @property
    def heartbeats(self) -> int:
        return self.telemetry.heartbeats

    @property
    def last_heartbeat_s(self) -> float | None:
        return self.telemetry.last_heartbeat_s

    @property
    def sensors_present(self) -> int:
        return self.telemetry.sensors_present

    @property
    def sensors_health(self) -> int:
        return self.telemetry.sensors_health

    @property
    def estimator_flags(self) -> int | None:
        return self.telemetry.estimator_flags

    @property
    def home_local_ned_m(self) -> Vec3 | None:
        return self.telemetry.home_local_ned_m

    @property
    def position_fresh(self) -> asyncio.Event:
        """Set on every new LOCAL_POSITION_NED; readers clear it."""
        return self.telemetry.position_fresh

    @property
    def reboots(self) -> int:
        return self.telemetry.reboots

    @property
    def stale_samples(self) -> int:
        """Samples older than the newest (reordered/duplicated): dropped."""
        return self.telemetry.stale_samples

    @property
    def rejected_samples(self) -> int:
        """Samples with NaN/inf or implausible values (corrupt or hostile frames): dropped."""
        return self.telemetry.rejected_samples

    @property
    def statustexts(self) -> deque[tuple[float, int, str]]:
        return self.texts.recent

    @property
    def commands_sent(self) -> int:
        return self.commands.sent

    @property
    def commands_retried(self) -> int:
        return self.commands.retried

    @property
    def rate_rerequests(self) -> int:
        return self.streams.rate_rerequests

    @property
    def origin_ned_m(self) -> Vec3:
        """The flight frame's origin in the autopilot's local frame (see `gcs.vehicle.frames`)."""
        return self.frame.origin_ned_m

    # ---- state ------------------------------------------------------------------------------------------------
    def set_origin(self, local_ned_m: Vec3) -> None:
        """Make `local_ned_m` (the autopilot's local frame) the flight frame's origin (see `origin_ned_m`).
        The Flight calls it on the ground just before arming, where both autopilots set home."""
        self.frame.set_origin(local_ned_m)
        self.telemetry.publish(now())

    def local_position_ned_m(self) -> Vec3:
        """The newest position in the autopilot's own local frame (not shifted by the origin)."""
        return self.telemetry.local_position_ned_m()

    def to_vehicle_frame(self, sp: Setpoint) -> Setpoint:
        """A flight-frame setpoint in the autopilot's local frame (positions shifted; velocities are not)."""
        return self.frame.to_vehicle_frame(sp)

    @property
    def state(self) -> VehicleState:
        """The newest state with `link_age_s`/`link_loss` as of now."""
        return self.telemetry.state_at(now())

    def seen_within(self, msg_id: int, age_s: float) -> bool:
        return self.watch.seen_within(msg_id, age_s)

    def reason_since(self, t0_s: float) -> str:
        """The autopilot's most telling STATUSTEXT since t0 (warnings first), '' if none."""
        return self.texts.reason_since(t0_s)

    # ---- receive and the long-lived task ---------------------------------------------------------------------
    def _on_message(self, msg: Any) -> None:
        if self.radio.on_message(msg):
            return
        if not self.watch.accept(msg):
            return
        now_s = now()
        msg_id = msg.get_msgId()
        self.streams.arrived(msg_id, now_s)
        if self.watch.heard(msg_id, now_s):
            self.streams.request_again()  # the link came back: the vehicle may have rebooted
        if msg_id == mavlink.MAVLINK_MSG_ID_LOCAL_POSITION_NED:
            self.vclock.add(msg.time_boot_ms, now_s)
            checked = self._clock_checked_s
            if checked is None or now_s - checked >= CLOCK_CHECK_S * _wall_scale(asyncio.get_running_loop()):
                self._check_clock(now_s)
        handler = self._handlers.get(msg.get_type())
        if handler is not None:
            handler(msg, now_s)

    def _check_clock(self, now_s: float) -> None:
        """Read the vehicle clock's fit: the rate watch's scale; follow it (a `--speedup auto` loop) or warn once
        when it differs from ours by more than MISMATCH_TOLERANCE. Spans are wall seconds on a scaled loop (the
        window holds CLOCK_WINDOW_S of wall time whatever the factor), session seconds on virtual time."""
        self._clock_checked_s = now_s
        loop = asyncio.get_running_loop()
        scale = _wall_scale(loop)
        self.vclock.window_s, self.vclock.min_span_s = CLOCK_WINDOW_S * scale, CLOCK_MIN_SPAN_S * scale
        reading = self.vclock.reading()
        # before the first fit the rate watch cannot tell a slow clock from a slow stream: it waits
        self.streams.clock_rate = reading.rate if reading is not None else None
        if reading is None:
            return
        self._check_lag(scale)
        if clock.follows_vehicle(loop):
            off = abs(reading.rate - 1.0) > FOLLOW_TOLERANCE
            if off and (self.clock_follows == 0 or reading.span_s >= FOLLOW_SPAN_S * scale):
                self._follow_clock(loop, reading)
            return
        if self.clock_mismatch is None and abs(reading.rate - 1.0) > MISMATCH_TOLERANCE:
            long_enough = self.vclock.reading(min_span_s=MISMATCH_SPAN_S * scale)
            if long_enough is not None:
                self.clock_mismatch = clock_mismatch_text(
                    long_enough.rate, long_enough.span_s / scale, clock.speedup_of(loop)
                )
                log.warning("%s", self.clock_mismatch)

    def _check_lag(self, scale: float) -> None:
        """One warning when telemetry keeps arriving late against the vehicle's own clock: not the clock's rate
        but a queue on the way (on a busy machine, our own receiver falling behind a fast simulator)."""
        delay = self.vclock.delay_s()
        lag = delay / scale if delay is not None else 0.0
        self._lagging_checks = self._lagging_checks + 1 if lag > LAG_WARN_S else 0
        if self._lagging_checks >= LAG_CHECKS and self.telemetry_lag is None:
            speedup = clock.speedup_of()
            self.telemetry_lag = (
                f"telemetry arrives {lag:.2f} s later than the vehicle's clock says it could (link loss "
                f"{self.watch.loss():.0%}): a congested link, or brainpilot cannot keep up with the vehicle"
                + (f" at {speedup:.1f}x on this machine (run the simulator slower)" if math.isfinite(speedup) else "")
            )
            log.warning("%s", self.telemetry_lag)

    def _follow_clock(self, loop: Any, reading: ClockReading) -> None:
        """`--speedup auto`: run our loop at the vehicle's pace (the fit starts again on the new scale). The first
        lock jumps to the measured pace; later corrections move at most FOLLOW_STEP per fit."""
        old = loop.speedup
        step = reading.rate if self.clock_follows == 0 else min(max(reading.rate, 1 / FOLLOW_STEP), FOLLOW_STEP)
        new = min(max(old * step, 0.05), 1000.0)
        loop.set_speedup(new)
        self.vclock.reset()
        self.streams.clock_rate = None
        self.clock_follows += 1
        log.log(
            logging.INFO if self.clock_follows == 1 else logging.DEBUG,
            "--speedup auto: the vehicle's clock runs at %.2fx real time (measured over %.1f s): brainpilot "
            "%.2fx -> %.2fx",
            old * reading.rate,
            reading.span_s / old,
            old,
            new,
        )

    @property
    def clock_locked(self) -> bool:
        """On a `--speedup auto` loop: the loop follows a measured vehicle clock (always True elsewhere)."""
        return self.clock_follows > 0 or not clock.follows_vehicle()

    async def run(self) -> None:
        """Watch the link, (re)request telemetry and home. Cancel to stop."""
        loop = asyncio.get_running_loop()
        while True:
            now_s = loop.time()
            if self.watch.check_silence(now_s):
                self.telemetry.publish(now_s)
            if self.watch.link_ok:
                self.streams.maintain(now_s, home_known=self.telemetry.home_known)
            await self.watch.wait_next_check(now_s)

    # ---- commands and waits ---------------------------------------------------------------------------------
    async def wait_heartbeat(self, timeout_s: float) -> Autopilot:
        """Wait for the first vehicle HEARTBEAT; FlightError naming the link if none arrives."""
        try:
            async with asyncio.timeout(timeout_s):
                await self.telemetry.first_heartbeat.wait()
        except TimeoutError:
            raise FlightError(f"no heartbeat from {self.link.transport.description} in {timeout_s:g} s") from None
        assert self.autopilot is not None
        return self.autopilot

    async def next_heartbeat(self, timeout_s: float) -> bool:
        """Wait for the next HEARTBEAT from the vehicle; False on timeout."""
        return await self.telemetry.next_heartbeat(timeout_s)

    async def wait_until(self, predicate: Callable[[], bool], timeout_s: float, poll_s: float = 0.05) -> bool:
        """Poll `predicate` on the loop clock until true (True) or the timeout (False)."""
        loop = asyncio.get_running_loop()
        deadline = loop.time() + timeout_s
        while not predicate():
            if loop.time() >= deadline:
                return False
            await asyncio.sleep(poll_s)
        return True

    async def wait_ready(self, timeout_s: float, prearm_grace_s: float = 10.0) -> None:
        """Wait for: position estimate, home, ArduPilot EKF using GPS, and armable (SYS_STATUS pre-arm bit).

        If everything but the pre-arm bit is fine for `prearm_grace_s`, return anyway: an arming attempt then
        brings back the autopilot's own reason (PX4 and the mock only say why when asked to arm).
        """
        await self.readiness.wait(timeout_s, prearm_grace_s)
        # --speedup auto: fly at the vehicle's pace from the start
        if not self.clock_locked and not await self.wait_until(lambda: self.clock_locked, FOLLOW_LOCK_TIMEOUT_S):
            log.warning(
                "--speedup auto: no measure of the vehicle's clock after %g s; flying at %.2fx",
                FOLLOW_LOCK_TIMEOUT_S,
                clock.speedup_of(),
            )

    # ---- verbs ------------------------------------------------------------------------------------------------
    def mode_name(self, role: ModeRole | str) -> str:
        """The mode this autopilot uses for a role: offboard, hold, land, rtl, takeoff."""
        return mode_for(self.autopilot, role)

    async def set_mode(self, name: str, force: bool = False) -> None:
        """Change mode and confirm it in HEARTBEAT (an ACK alone is not enough: ArduCopter overwrites early
        mode changes at the end of boot). Refuses to leave a landing unless `force`."""
        ap = self.autopilot or Autopilot.PX4
        try:
            target = codec.encode_mode(ap, name)
        except KeyError as exc:
            raise CommandError(f"set mode {name}", mavlink.MAV_RESULT_DENIED, detail=f"failed: {exc.args[0]}") from None
        if self.custom_mode == target and self.heartbeats:
            return
        if not force and self.state.landed_state == LANDED_LANDING and self.mode == self.mode_name(ModeRole.LAND):
            raise CommandError(f"set mode {name}", None, detail="refused: the vehicle is landing")
        p1, p2, p3 = codec.set_mode_params(ap, name, self.armed)
        loop = asyncio.get_running_loop()
        t0 = loop.time()
        for attempt in range(self.config.mode_attempts):
            await self.command(
                mavlink.MAV_CMD_DO_SET_MODE,
                p1,
                p2,
                p3,
                what=f"set mode {name}",
                done=lambda: self.custom_mode == target,
            )
            if await self.wait_until(lambda: self.custom_mode == target, self.config.mode_confirm_s):
                return
            log.warning("mode %s acknowledged but HEARTBEAT still says %s (attempt %d)", name, self.mode, attempt + 1)
        raise CommandError(
            f"set mode {name}",
            mavlink.MAV_RESULT_ACCEPTED,
            self.reason_since(t0),
            f"acknowledged but the vehicle stayed in {self.mode}",
        )

    async def arm(self, retry_for_s: float = 0.0) -> None:
        """Arm; while `retry_for_s` lasts, TEMPORARILY_REJECTED/DENIED/FAILED (boot-time checks) are retried
        once a second with the autopilot's reason logged. Confirmed in HEARTBEAT (re-sent if the ACK came but
        the HEARTBEAT does not say armed)."""
        loop = asyncio.get_running_loop()
        t0 = loop.time()
        deadline = t0 + retry_for_s
        unconfirmed = 0
        while True:
            try:
                await self.command(mavlink.MAV_CMD_COMPONENT_ARM_DISARM, 1, 0, what="arm", done=lambda: self.armed)
                if await self.wait_until(lambda: self.armed, self.config.mode_confirm_s):
                    return
                unconfirmed += 1
                if unconfirmed >= self.config.mode_attempts:
                    raise CommandError(
                        "arming",
                        mavlink.MAV_RESULT_ACCEPTED,
                        self.reason_since(t0),
                        "acknowledged but the vehicle never reported armed",
                    )
                log.warning("arm acknowledged but HEARTBEAT does not say armed; re-sending")
            except CommandError as exc:
                retryable = exc.result in (
                    mavlink.MAV_RESULT_TEMPORARILY_REJECTED,
                    mavlink.MAV_RESULT_DENIED,
                    mavlink.MAV_RESULT_FAILED,
                )
                if not retryable or loop.time() + 1.0 > deadline:
                    raise CommandError(
                        "arming", exc.result, exc.reason, exc.detail or ("denied" if retryable else "")
                    ) from None
                log.warning(
                    "arming refused (%s)%s; retrying",
                    RESULT_NAMES.get(exc.result or 0, exc.result),
                    f": {exc.reason}" if exc.reason else "",
                )
                await asyncio.sleep(1.0)

    async def disarm(self, force: bool = False) -> None:
        await self.command(
            mavlink.MAV_CMD_COMPONENT_ARM_DISARM, 0, 21196 if force else 0, what="disarm", done=lambda: not self.armed
        )
        if not await self.wait_until(lambda: not self.armed, self.config.mode_confirm_s):
            raise CommandError(
                "disarm", mavlink.MAV_RESULT_ACCEPTED, detail="acknowledged but the vehicle is still armed"
            )

    async def takeoff(self, altitude_m: float, timeout_s: float | None = None) -> None:
        """Climb to `altitude_m` above home and return once the climb has ended.

        ArduPilot: needs GUIDED and armed; p7 = metres above home. PX4: p7 is AMSL (home + altitude; NaN falls
        back to MIS_TAKEOFF_ALT); PX4 ignores horizontal offboard setpoints until the climb is over.
        """
        if not altitude_m > 0:
            raise ValueError(f"takeoff altitude must be > 0, got {altitude_m!r}")
        if self.autopilot == Autopilot.ARDUPILOT:
            if self.mode != "GUIDED":
                await self.set_mode("GUIDED")
            p7: float | None = altitude_m
            params: tuple[float | None, ...] = (0, 0, 0, 0, 0, 0, p7)
        else:
            home = self.telemetry.home_lat_lon_alt
            p7 = home[2] + altitude_m if home else None
            params = (None, None, None, None, None, None, p7)

        def climbing() -> bool:
            """The first copy worked: the vehicle left the ground (a re-sent takeoff is then refused)."""
            st = self.state
            return (
                st.landed_state in (LANDED_IN_AIR, LANDED_TAKEOFF) or -st.pos_ned_m[2] > 0.3 or st.vel_ned_m_s[2] < -0.2
            )

        await self.command(mavlink.MAV_CMD_NAV_TAKEOFF, *params, what=f"takeoff to {altitude_m:g} m", done=climbing)
        timeout_s = timeout_s if timeout_s is not None else 20.0 + altitude_m / 0.5

        def climb_over() -> bool:
            s = self.state
            return -s.pos_ned_m[2] >= altitude_m - max(0.3, 0.05 * altitude_m) and abs(s.vel_ned_m_s[2]) < 0.3

        if not await self.wait_until(climb_over, timeout_s):
            raise CommandError(
                f"takeoff to {altitude_m:g} m",
                mavlink.MAV_RESULT_ACCEPTED,
                self.reason_since(now() - timeout_s),
                f"stalled: altitude {-self.state.pos_ned_m[2]:.1f} m after {timeout_s:g} s",
            )
        if self.autopilot == Autopilot.PX4:
            await self.wait_until(lambda: self.mode != "AUTO.TAKEOFF", 5.0)

    async def land(self) -> None:
        if self.autopilot == Autopilot.PX4:
            target = codec.encode_mode(Autopilot.PX4, "AUTO.LAND")
            await self.command(
                mavlink.MAV_CMD_NAV_LAND,
                None,
                None,
                None,
                None,
                None,
                None,
                None,
                what="land",
                done=lambda: self.custom_mode == target,
            )
            if not await self.wait_until(
                lambda: self.custom_mode == target or not self.armed, self.config.mode_confirm_s
            ):
                await self.set_mode("AUTO.LAND")
        else:
            await self.set_mode(self.mode_name(ModeRole.LAND), force=True)

    def in_mode(self, role: ModeRole | str) -> bool:
        """HEARTBEAT says the vehicle is in this autopilot's mode for `role`."""
        try:
            return self.heartbeats > 0 and self.custom_mode == codec.encode_mode(
                self.autopilot or Autopilot.PX4, self.mode_name(role)
            )
        except KeyError:
            return False

    async def land_command(self) -> None:
        """MAV_CMD_NAV_LAND on either autopilot (PX4 enters AUTO.LAND, ArduCopter LAND), confirmed in HEARTBEAT
        (the land mode, or disarmed); CommandError when refused, never acknowledged or not confirmed. No fallback
        here: `gcs.flight.landing` owns the chain (this, then the land mode, then a descent by setpoints)."""

        def landing() -> bool:
            return self.in_mode(ModeRole.LAND) or not self.armed

        await self.command(mavlink.MAV_CMD_NAV_LAND, *([None] * 7), what="land", done=landing)
        if not await self.wait_until(landing, self.config.mode_confirm_s):
            raise CommandError(
                "land", mavlink.MAV_RESULT_ACCEPTED, detail=f"acknowledged but the vehicle stayed in {self.mode}"
            )

    async def set_mode_by_message(self, name: str) -> bool:
        """Ask for mode `name` with the SET_MODE message (id 11) instead of DO_SET_MODE: another path through the
        autopilot's receiver, for when commands go unanswered. No ACK is waited for (ArduPilot answers command 11,
        PX4 DO_SET_MODE); re-sent every `ack_timeout_s`, `retries` + 1 times, until HEARTBEAT shows the mode.
        True when it does."""
        ap = self.autopilot or Autopilot.PX4
        target = codec.encode_mode(ap, name)
        base = mavlink.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED | (mavlink.MAV_MODE_FLAG_SAFETY_ARMED if self.armed else 0)
        for _ in range(self.config.retries + 1):
            if self.custom_mode == target:
                return True
            self.commands.require_link(f"set mode {name}")
            self.link.send(self.link.mav.set_mode_encode(self.target_system, base, target))
            if await self.wait_until(lambda: self.custom_mode == target, self.config.ack_timeout_s):
                return True
        return self.custom_mode == target

    async def rtl(self) -> None:
        await self.set_mode(self.mode_name(ModeRole.RTL), force=True)

    async def hold(self) -> None:
        await self.set_mode(self.mode_name(ModeRole.HOLD))

    async def wait_landed_disarmed(self, timeout_s: float) -> bool:
        return await self.wait_until(lambda: not self.armed, timeout_s)

    async def start_offboard(self, streamer: Any, min_stream_s: float = 1.0) -> None:
        """Enter OFFBOARD (PX4) / GUIDED (ArduPilot) with the setpoint stream already flowing.

        PX4 refuses OFFBOARD without proof of life, so the streamer must have been sending for `min_stream_s`
        (session time) before the mode change.
        """
        streamer.enable()
        if self.autopilot == Autopilot.PX4:
            loop = asyncio.get_running_loop()
            while streamer.streaming_for_s(loop.time()) < min_stream_s:
                self.commands.require_link("start offboard")
                await asyncio.sleep(0.05)
        await self.set_mode(self.mode_name(ModeRole.OFFBOARD))

    async def stop_offboard(self, streamer: Any) -> None:
        """Hold position in the autopilot's own hold mode, then stop streaming."""
        await self.hold()
        streamer.disable()

    def close(self) -> None:
        self.link.remove_handler(self._on_message)
        self.radio.close()
        self.states.close()
        self.events.close()


@contextlib.asynccontextmanager
async def connected_session(
    target: Any, *, sysid: int, compid: int, timeout_s: float, config: SessionConfig | None = None
) -> AsyncIterator[VehicleSession]:
    """A VehicleSession on a new MavlinkLink to `target`, both running, once the vehicle's first HEARTBEAT is
    in (FlightError, one line, when the link cannot be opened or none comes in `timeout_s`): the one-shot
    commands (preflight, kill, signing setup). Everything is stopped and closed on the way out."""
    try:
        link = MavlinkLink(target, sysid=sysid, compid=compid)
        await link.open()
    except OSError as exc:
        raise FlightError(f"cannot open {target}: {exc.strerror or exc}") from None
    session = VehicleSession(link, config)
    tasks = [asyncio.create_task(link.run()), asyncio.create_task(session.run())]
    try:
        await session.wait_heartbeat(timeout_s)
        yield session
    finally:
        for t in tasks:
            t.cancel()
        await asyncio.gather(*tasks, return_exceptions=True)
        session.close()
        link.close()
