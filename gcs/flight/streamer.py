"""The setpoint stream: its own task sending SET_POSITION_TARGET_LOCAL_NED at a fixed rate.

Owns: the send rate (default 20 Hz, bounded by a link budget in bytes/s), staleness (a newest setpoint older
than `stale_s` becomes hold-at-the-position-where-it-went-stale: an old velocity is never replayed), passing
every outgoing setpoint through `gcs.flight.safety.SafetyEnvelope` (clamps are counted there), and proof of life for
PX4 offboard (`streaming_for_s`). Producers just `submit()` (or publish to `source`); they never wait on us.
Downlink grace (opt-in, `downlink_grace_s`): a downlink that goes quiet (SiK radio stream slowdown, PX4 rate
scaling) is reported lost by the session after its link_timeout_s, but the uplink may well be fine; stopping the
stream then makes PX4 leave OFFBOARD one COM_OF_LOSS_T later. With a grace the streamer keeps sending a position
hold at the last known position for that much longer (QGC declares loss after 3.5 s, MAVSDK after 3 s), then
goes silent. Over a real two-way outage the holds are simply lost.
Radio flow control (`gcs.vehicle.radio`, the session's `radio`): with adaptation on, the interval between periodic
sends grows by the radio's slowdown (ArduPilot's law on RADIO_STATUS.txbuf), never below `RADIO_FLOOR_HZ` of the
autopilot (PX4 leaves OFFBOARD below 2 Hz; ArduCopter's GUIDED velocity targets time out after GUID_TIMEOUT, 3 s),
warning once when the rate comes within RADIO_WARN_FACTOR of that floor; the adapted rate's min and mean are
kept for the summary. Without a radio reporting the rate is the fixed one, to the bit.
Must not: change modes, decide policy, or send while the link is lost beyond the grace.
"""

from __future__ import annotations

import asyncio
import dataclasses
import logging
import math
from collections import deque

from gcs.core.angles import wrap_pi
from gcs.core.topic import Topic
from gcs.core.types import Setpoint, VehicleState
from gcs.flight.safety import SafetyEnvelope
from gcs.link import codec
from gcs.link.codec import Autopilot
from gcs.vehicle.radio import adapted_hz

log = logging.getLogger(__name__)

SPTLN_FRAME_BYTES = 65  # SET_POSITION_TARGET_LOCAL_NED, MAVLink 2 unsigned (78 signed)
DEFAULT_RATE_HZ = 20.0
DEFAULT_STALE_S = 0.5
MIN_RATE_HZ = 2.0  # PX4 leaves offboard below ~2 Hz
OTHER_UPLINK_B_S = 21.0 + 15.0  # GCS heartbeat (21 B at 1 Hz) + an allowance for commands and requests
IMMEDIATE_SHARE = 0.25  # immediate sends may exceed the periodic rate by this share over any 1 s
# the radio's flow control never slows setpoints below this (PX4: > 2 Hz with a margin for the radio's loss)
RADIO_FLOOR_HZ = {Autopilot.PX4: 3.0, Autopilot.ARDUPILOT: 2.0}
RADIO_WARN_FACTOR = 1.5  # warn once when the adapted rate comes within this factor of the floor
DOWNLINK_GRACE_S = 1.3  # suggested grace: with the session's 1.5 s link timeout, holds for 2.8 s of silence


class SetpointStreamer:
    """Streams the newest setpoint to `session`'s vehicle. Run `run()` as a long-lived task."""

    def __init__(
        self,
        session,
        envelope: SafetyEnvelope | None = None,
        rate_hz: float = DEFAULT_RATE_HZ,
        stale_s: float = DEFAULT_STALE_S,
        budget_bytes_s: float | None = None,
        downlink_grace_s: float = 0.0,
    ) -> None:
        if not rate_hz > 0 or not stale_s > 0:
            raise ValueError(f"rate_hz and stale_s must be > 0, got {rate_hz!r}, {stale_s!r}")
        if not 0.0 <= downlink_grace_s <= 5.0:
            raise ValueError(f"downlink_grace_s must be in 0..5 s, got {downlink_grace_s!r}")
        self.downlink_grace_s = float(downlink_grace_s)
        self._blind_hold: Setpoint | None = None
        self.blind_holds_sent = 0  # holds sent while the downlink was quiet (within the grace)
        self.session = session
        self.envelope = envelope or SafetyEnvelope()
        self.requested_rate_hz = float(rate_hz)
        self.rate_hz = float(rate_hz)
        self.budget_bytes_s = budget_bytes_s
        if budget_bytes_s is not None:
            if not budget_bytes_s > 0:
                raise ValueError(f"budget_bytes_s must be > 0, got {budget_bytes_s!r}")
            # the budget covers the whole uplink: the 1 Hz heartbeat and command traffic come first, and
            # immediate sends (fresh BCI commands) may add IMMEDIATE_SHARE on top of the periodic rate
            spare = budget_bytes_s - OTHER_UPLINK_B_S
            self.rate_hz = min(self.rate_hz, spare / (SPTLN_FRAME_BYTES * (1.0 + IMMEDIATE_SHARE)))
            if self.rate_hz < rate_hz:
                log.warning(
                    "setpoint rate limited to %.1f Hz by the link budget of %.0f B/s", self.rate_hz, budget_bytes_s
                )
            if self.rate_hz < MIN_RATE_HZ:
                raise ValueError(
                    f"link budget {budget_bytes_s:g} B/s allows only {max(self.rate_hz, 0.0):.1f} Hz "
                    f"of setpoints; PX4 needs >= {MIN_RATE_HZ:g} Hz"
                )
        self.stale_s = float(stale_s)
        self.source: Topic[Setpoint] | None = None  # optional: read the newest value from a topic
        self.sent: Topic[Setpoint] = Topic("setpoint_sent")  # what actually left (after safety)
        self._latest: Setpoint | None = None
        self._enabled = False
        self._streaming_since: float | None = None
        self._hold: Setpoint | None = None
        self.setpoints_sent = 0
        self.holds_sent = 0
        self.stale_events = 0
        self.rejected = 0
        self._t0: float | None = None
        self._next_t = 0.0
        self._last_send_t: float | None = None
        self.immediate_sends = 0
        self._immediate_times: deque[float] = deque()  # immediate sends within the last second
        self._last_chosen: Setpoint | None = None
        self.radio = getattr(session, "radio", None)  # gcs.vehicle.radio.RadioWatch (None: a session without one)
        self.radio_floor_warned = False
        self.rate_min_hz: float | None = None  # the periodic rate while sending (adapted): min, and the time
        self._rate_sends = 0  # ... over which the mean is sends / time
        self._rate_time_s = 0.0

    # ---- producer side ------------------------------------------------------------------------------------------
    def submit(self, sp: Setpoint) -> None:
        """Make `sp` the newest setpoint (its `t_s` is the session time it was computed)."""
        self._latest = sp

    def hold_position(self) -> None:
        """The producer ended on purpose: from the next tick on, hold where the vehicle is (no stale warning)."""
        self._latest = None
        self._hold = None
        if self.source is not None:
            self.source = None

    def newest(self) -> Setpoint | None:
        if self.source is not None:
            topical = self.source.latest()
            if topical is not None and (self._latest is None or topical.t_s >= self._latest.t_s):
                return topical
        return self._latest

    # ---- control ----------------------------------------------------------------------------------------------
    def enable(self) -> None:
        if not self._enabled:
            self._enabled = True
            self._streaming_since = None

    def disable(self) -> None:
        self._enabled = False
        self._streaming_since = None

    @property
    def enabled(self) -> bool:
        return self._enabled

    def streaming_for_s(self, now_s: float) -> float:
        """How long setpoints have been flowing without a gap (0 when not streaming)."""
        return 0.0 if self._streaming_since is None else now_s - self._streaming_since

    @property
    def holding(self) -> bool:
        return self._hold is not None

    # ---- the task ---------------------------------------------------------------------------------------------
    def choose(self, now_s: float, state: VehicleState) -> tuple[Setpoint, bool]:
        """The setpoint to send now (before safety) and whether it is the stale-hold. Pure apart from the
        hold latch."""
        sp = self.newest()
        self._last_chosen = sp
        if sp is not None and (now_s - sp.t_s <= self.stale_s or _is_hold(sp)):
            self._hold = None
            return sp, False
        if self._hold is None:
            if sp is not None:  # a stale hold; none yet (before the first) or none on purpose is only a hold
                self.stale_events += 1
                log.warning("newest setpoint is %.2f s old: holding position", now_s - sp.t_s)
            self._hold = Setpoint(
                t_s=now_s, pos_ned_m=state.pos_ned_m, vel_ned_m_s=(0.0, 0.0, 0.0), yaw_rad=state.yaw_rad
            )
        return self._hold, True

    def floor_hz(self) -> float:
        """The lowest rate the radio's flow control may take the setpoints to."""
        return min(self.rate_hz, RADIO_FLOOR_HZ.get(self.session.autopilot or Autopilot.PX4, MIN_RATE_HZ))

    def current_rate_hz(self) -> float:
        """The periodic rate now: the fixed rate, slowed by the radio's flow control."""
        slowdown = self.radio.slowdown_s if self.radio is not None else 0.0
        if not slowdown:
            return self.rate_hz
        floor = self.floor_hz()
        rate = adapted_hz(self.rate_hz, slowdown, floor)
        if not self.radio_floor_warned and 1.0 / (1.0 / self.rate_hz + slowdown) <= RADIO_WARN_FACTOR * floor:
            self.radio_floor_warned = True
            st = self.radio.latest if self.radio is not None else None
            log.warning(
                "radio: setpoints slowed to %.1f Hz (its buffer %s free): they will not go below %.1f Hz, what "
                "%s needs; a faster air rate, ECC off or less telemetry would help",
                rate,
                f"{st.txbuf_pct}%" if st is not None else "?",
                floor,
                (self.session.autopilot or Autopilot.PX4).value,
            )
        return rate

    @property
    def rate_mean_hz(self) -> float | None:
        """The mean periodic rate while sending (sends per second of streaming)."""
        return self._rate_sends / self._rate_time_s if self._rate_time_s > 0 else None

    async def run(self) -> None:
        loop = asyncio.get_running_loop()
        self._next_t = loop.time()
        while True:
            now = loop.time()
            if now >= self._next_t - 1e-9:
                rate = self.current_rate_hz()
                period = 1.0 / rate
                if self._tick(now):
                    self._rate_sends += 1
                    self._rate_time_s += period
                    self.rate_min_hz = rate if self.rate_min_hz is None else min(self.rate_min_hz, rate)
                self._next_t += period
                if self._next_t < now - period:  # we were starved (debugger, overload): don't burst to catch up
                    self._next_t = now + period
            await asyncio.sleep(max(0.0, self._next_t - loop.time()))

    def send_now(self) -> bool:
        """Send the newest setpoint at once (a fresh BCI command must not wait for the next tick).

        The periodic schedule restarts from here, so a command costs at most one extra frame. Over any
        second at most IMMEDIATE_SHARE x rate immediate sends happen (at least one; the link budget
        reserves that share); beyond it a command waits for the next tick.
        """
        loop = asyncio.get_running_loop()
        now = loop.time()
        if not self.session.link_ok:
            return False  # blind holds (downlink grace) go out at the periodic rate only
        window = self._immediate_times
        while window and now - window[0] >= 1.0:
            window.popleft()
        rate = self.current_rate_hz()
        if len(window) + 1 > max(1.0, rate * IMMEDIATE_SHARE) or self.newest() is self._last_chosen:
            return False  # over the share of immediate sends, or nothing new to send
        if not self._tick(now):
            return False
        window.append(now)
        self.immediate_sends += 1
        self._next_t = now + 1.0 / rate
        return True

    def _in_grace(self, now: float) -> bool:
        """The link counts as lost, but we were streaming and the downlink has been quiet for less than the
        session's link timeout + downlink_grace_s."""
        s = self.session
        return (
            self.downlink_grace_s > 0
            and self._streaming_since is not None
            and s.last_rx_s is not None
            and now - s.last_rx_s < s.config.link_timeout_s + self.downlink_grace_s
        )

    def _tick(self, now: float) -> bool:
        s = self.session
        if not self._enabled or s.autopilot is None or not (s.link_ok or self._in_grace(now)):
            self._streaming_since = None
            self._blind_hold = None
            return False
        blind = not s.link_ok  # within the downlink grace: hold at the last known position
        if not blind:
            self._blind_hold = None
        state = s.state
        if blind:
            if self._blind_hold is None:
                log.warning(
                    "no data from the vehicle: streaming a hold at the last known position for up to %.1f s",
                    s.config.link_timeout_s + self.downlink_grace_s - (now - s.last_rx_s),
                )
                self._blind_hold = Setpoint(
                    t_s=now, pos_ned_m=state.pos_ned_m, vel_ned_m_s=(0.0, 0.0, 0.0), yaw_rad=state.yaw_rad
                )
            sp, is_hold = self._blind_hold, True
            self.blind_holds_sent += 1
        else:
            sp, is_hold = self.choose(now, state)
        safe = self.envelope.apply(sp, state, count=not is_hold)
        if safe.yaw_rad is not None:
            safe = _replace_yaw(safe, wrap_pi(safe.yaw_rad))
        if self._t0 is None:
            self._t0 = now
        boot_ms = int((now - self._t0) * 1000)
        autopilot = s.autopilot or Autopilot.PX4
        try:  # positions leave in the autopilot's local frame (the session's origin added back)
            fields = codec.setpoint_fields(
                s.to_vehicle_frame(safe), autopilot, boot_ms, s.target_system, s.target_component
            )
        except codec.SetpointError as exc:
            self.rejected += 1
            if self.rejected == 1:
                log.error("setpoint not sendable (%s): holding instead", exc)
            fields = codec.setpoint_fields(
                s.to_vehicle_frame(self.envelope.hold_setpoint(now, state)),
                autopilot,
                boot_ms,
                s.target_system,
                s.target_component,
            )
        s.link.send(s.link.mav.set_position_target_local_ned_encode(**fields))
        self.setpoints_sent += 1
        self.holds_sent += is_hold
        if self._streaming_since is None:
            self._streaming_since = now
        self._last_send_t = now
        self.sent.publish(safe)
        return True


def _is_hold(sp: Setpoint) -> bool:
    """A position hold (no motion asked): replaying it is what staleness would do anyway."""
    return (
        sp.pos_ned_m is not None
        and sp.acc_ned_m_s2 is None
        and sp.yaw_rate_rad_s is None
        and (sp.vel_ned_m_s is None or sp.vel_ned_m_s == (0.0, 0.0, 0.0))
    )


def _replace_yaw(sp: Setpoint, yaw: float) -> Setpoint:
    if math.isclose(yaw, sp.yaw_rad or 0.0):
        return sp
    return dataclasses.replace(sp, yaw_rad=yaw)
