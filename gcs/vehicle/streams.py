"""Telemetry requests: which streams the session wants from the vehicle, at what rates, and keeping them flowing.

Owns: the wanted streams (position and attitude at `telemetry_hz`; status, GPS, landed state and the estimator
status at `status_hz`; BATTERY_STATUS at 1 Hz), asking for them (SET_MESSAGE_INTERVAL, plus REQUEST_DATA_STREAM
groups first on ArduPilot), re-asking for missing ones every `stream_request_period_s` and after an outage or a
reboot, the rate watch (a wanted stream flowing below `rate_floor` of its rate, e.g. lowered by another GCS, is
asked for again with back-off), the radio's flow control (`gcs.vehicle.radio`: every wanted rate slowed by the
radio's slowdown down to its floor, and asked for again once it has moved by `RADIO_RESTEP` and
`stream_request_period_s` has passed), switching off `unused_streams` on our link, and asking for HOME_POSITION until
it is known.
Must not: decode telemetry, wait for ACKs (requests are fire-and-forget, re-sent until the data flows), block,
or read any clock but the loop's.
"""

from __future__ import annotations

import logging
from collections import deque

from pymavlink.dialects.v20 import ardupilotmega as mavlink

from gcs.core.clock import now
from gcs.link.codec import Autopilot
from gcs.link.mavlink_link import MavlinkLink
from gcs.vehicle.commands import Commands
from gcs.vehicle.config import SessionConfig
from gcs.vehicle.radio import RadioWatch, adapted_hz
from gcs.vehicle.watch import LinkWatch

log = logging.getLogger(__name__)

# missing one of these is worth a new request at once (the others are re-asked with them or after an outage)
ESSENTIAL_STREAMS = (
    mavlink.MAVLINK_MSG_ID_LOCAL_POSITION_NED,
    mavlink.MAVLINK_MSG_ID_ATTITUDE,
    mavlink.MAVLINK_MSG_ID_SYS_STATUS,
    mavlink.MAVLINK_MSG_ID_EKF_STATUS_REPORT,
)


# the radio's flow control slows each wanted stream down to these rates at most (position and attitude feed the
# control law and the link-loss watch; the rest only the status), and asks again once a rate is this far off
RADIO_FLOOR_HZ = {
    mavlink.MAVLINK_MSG_ID_LOCAL_POSITION_NED: 5.0,
    mavlink.MAVLINK_MSG_ID_ATTITUDE: 2.0,
}
RADIO_FLOOR_OTHER_HZ = 0.5
RADIO_RESTEP = 0.2

LOSS_NAMED = 0.02  # a measured frame loss from this fraction up is named in the rate watch's warning


def rate_shortfall(count: int, hz: float, window_s: float, rate_floor: float, loss: float) -> bool:
    """Whether `count` arrivals in `window_s` of a stream asked for at `hz` fall short of `rate_floor` of what a
    link losing `loss` of the vehicle's frames delivers, beyond chance.

    On a lossy link the count is binomial (n = hz x window_s, p = 1 - loss): a 2 Hz stream over 5 s at 20 %
    loss brings 8 frames on average and 4 or fewer about one window in twenty, which is loss, not a lowered rate.
    So the floor is `rate_floor` x n x p less two standard deviations (+1: window-edge quantization); without
    loss it is `rate_floor` x n, as before. A rate lowered by another GCS (20 Hz -> 4 Hz) still falls far below.
    """
    p = min(1.0, max(0.0, 1.0 - loss))
    n = hz * window_s
    return count + 1 < rate_floor * n * p - 2.0 * (n * p * (1.0 - p)) ** 0.5


def rate_message(name: str, got_hz: float, hz: float, loss: float) -> str:
    """The rate watch's warning: names the measured loss when there is some (loss alone does not trip the watch,
    see `rate_shortfall`, but it is what the user should look at first)."""
    if loss >= LOSS_NAMED:
        why = f"more than the link's {loss:.0%} frame loss explains: another GCS, or a link that cannot carry it?"
    else:
        why = "another GCS?"
    return f"{name} arrives at {got_hz:.1f} Hz, asked for {hz:.0f} Hz ({why}): asking again"


class Streams:
    """The telemetry the session asks `watch`'s vehicle for. `maintain` from the session's task, `arrived` on
    every message from the vehicle."""

    def __init__(
        self,
        link: MavlinkLink,
        config: SessionConfig,
        watch: LinkWatch,
        commands: Commands,
        radio: RadioWatch | None = None,
    ) -> None:
        self.link = link
        self.radio = radio
        self.radio_rerequests = 0  # SET_MESSAGE_INTERVALs sent because the radio's slowdown moved
        self._radio_asked: dict[int, float] = {}  # msg id -> the adapted rate last asked for
        self._radio_asked_s: float | None = None
        self.config = config
        self._watch = watch
        self._commands = commands
        self.rate_rerequests = 0
        # vehicle seconds per session second (gcs.vehicle.vclock, set by the session; None: not measured yet): a
        # vehicle whose clock runs at half ours sends half the rate we asked for, and that is not another GCS
        self.clock_rate: float | None = 1.0
        self._requested_s: float | None = None  # when missing streams were last checked (None: ask all)
        self._trimmed = False  # unused streams switched off once (and again if they reappear)
        self._home_requested_s: float | None = None
        self._arrivals: dict[int, deque[float]] = {}  # wanted msg id -> arrival times within rate_window_s
        self._rate_asked_s: dict[int, float] = {}  # wanted msg id -> when its interval was last requested
        self._rate_backoff_s: dict[int, float] = {}  # wanted msg id -> wait before the next low-rate re-ask

    def arrived(self, msg_id: int, now_s: float) -> None:
        arrivals = self._arrivals.get(msg_id)
        if arrivals is not None:
            arrivals.append(now_s)

    def request_again(self) -> None:
        """Ask for everything at the next `maintain` (the link came back: the vehicle may have rebooted)."""
        self._requested_s = None

    def forget(self) -> None:
        """The vehicle rebooted: our requests (and what we measured of them) died with it."""
        self._arrivals.clear()
        self._rate_asked_s.clear()
        self._rate_backoff_s.clear()
        self._radio_asked.clear()
        self._requested_s = None
        self._home_requested_s = None
        self._trimmed = False

    def wanted(self) -> list[tuple[int, float]]:
        """(msg id, Hz) the session reads, slowed by the radio's flow control (`gcs.vehicle.radio`)."""
        slowdown = self.radio.slowdown_s if self.radio is not None else 0.0
        base = self.base_wanted()
        if not slowdown:
            return base
        return [(m, adapted_hz(hz, slowdown, RADIO_FLOOR_HZ.get(m, RADIO_FLOOR_OTHER_HZ))) for m, hz in base]

    def base_wanted(self) -> list[tuple[int, float]]:
        """(msg id, Hz) the session reads, as configured."""
        c = self.config
        wanted = [
            (mavlink.MAVLINK_MSG_ID_LOCAL_POSITION_NED, c.telemetry_hz),
            (mavlink.MAVLINK_MSG_ID_ATTITUDE, c.telemetry_hz),
            (mavlink.MAVLINK_MSG_ID_SYS_STATUS, c.status_hz),
            (mavlink.MAVLINK_MSG_ID_GPS_RAW_INT, c.status_hz),
            (mavlink.MAVLINK_MSG_ID_EXTENDED_SYS_STATE, c.status_hz),
            (mavlink.MAVLINK_MSG_ID_BATTERY_STATUS, 1.0),
        ]
        if self._watch.autopilot == Autopilot.ARDUPILOT:
            wanted.append((mavlink.MAVLINK_MSG_ID_EKF_STATUS_REPORT, c.status_hz))
        else:
            wanted.append((mavlink.MAVLINK_MSG_ID_ESTIMATOR_STATUS, c.status_hz))
        return wanted

    def maintain(self, now_s: float, home_known: bool) -> None:
        """Ask for telemetry that is not flowing (fire-and-forget: re-sent every period until it arrives)."""
        period = self.config.stream_request_period_s
        if self._requested_s is None or now_s - self._requested_s >= period:
            missing = [
                (mid, hz) for mid, hz in self.wanted() if not self._watch.seen_within(mid, max(3.0 / hz, 1.0) + period)
            ]
            if missing and (self._requested_s is None or any(m in ESSENTIAL_STREAMS for m, _ in missing)):
                self._request(missing)
            elif self._requested_s is None:
                self._request(self.wanted())
            self._requested_s = now_s
        self._follow_radio(now_s)
        self._check_rates(now_s)
        if not home_known and (self._home_requested_s is None or now_s - self._home_requested_s >= period):
            self._commands.send_long(mavlink.MAV_CMD_REQUEST_MESSAGE, mavlink.MAVLINK_MSG_ID_HOME_POSITION)
            self._home_requested_s = now_s

    def _follow_radio(self, now_s: float) -> None:
        """Ask for the rates the radio's flow control now allows, when one moved by RADIO_RESTEP since we last
        asked (at most every stream_request_period_s: every request costs uplink)."""
        if self.radio is None or not self.radio.adaptive:
            return
        if self._radio_asked_s is not None and now_s - self._radio_asked_s < self.config.stream_request_period_s:
            return
        moved = []
        for msg_id, hz in self.wanted():
            asked = self._radio_asked.get(msg_id, self._base_hz(msg_id))
            if abs(hz - asked) > RADIO_RESTEP * asked:
                moved.append((msg_id, hz))
        if not moved:
            return
        self._radio_asked_s = now_s
        for msg_id, hz in moved:
            self._commands.send_long(mavlink.MAV_CMD_SET_MESSAGE_INTERVAL, msg_id, 1e6 / hz)
            self._rate_asked_s[msg_id] = now_s
            self._radio_asked[msg_id] = hz
            self.radio_rerequests += 1
        log.debug("radio slowdown %.2f s: asked for %s", self.radio.slowdown_s, moved)

    def _base_hz(self, msg_id: int) -> float:
        return dict(self.base_wanted()).get(msg_id, 1.0)

    def _check_rates(self, now_s: float) -> None:
        """Re-ask for wanted streams that flow, but too slowly (see SessionConfig.rate_window_s)."""
        cfg = self.config
        loss = self._watch.loss()
        slow = []
        for msg_id, asked_hz in self.wanted():
            hz = asked_hz * (self.clock_rate or 1.0)  # what arrives per session second at the vehicle's pace
            arrivals = self._arrivals.setdefault(msg_id, deque())
            window = max(cfg.rate_window_s, 10.0 / hz)  # >= 10 expected arrivals: counting is not noise
            while arrivals and now_s - arrivals[0] > window:
                arrivals.popleft()
            asked = self._rate_asked_s.get(msg_id)
            if asked is None or not arrivals or self.clock_rate is None:
                continue  # never asked yet (the request is on its way) / missing / a slow clock?: not judged
            if not rate_shortfall(len(arrivals), hz, window, cfg.rate_floor, loss):
                self._rate_backoff_s.pop(msg_id, None)
                continue
            wait = self._rate_backoff_s.get(msg_id, window)
            if now_s - asked >= max(wait, window):  # judged on a whole window since our last request
                slow.append((msg_id, asked_hz, len(arrivals) / window))
                self._rate_backoff_s[msg_id] = min(2.0 * wait, cfg.rate_backoff_max_s)
        for msg_id, hz, got in slow:
            name = mavlink.mavlink_map[msg_id].msgname if msg_id in mavlink.mavlink_map else str(msg_id)
            log.warning("%s", rate_message(name, got, hz, loss))
            self._commands.send_long(mavlink.MAV_CMD_SET_MESSAGE_INTERVAL, msg_id, 1e6 / hz)
            self._rate_asked_s[msg_id] = now_s
            self.rate_rerequests += 1

    def _request(self, streams: list[tuple[int, float]]) -> None:
        w = self._watch
        if w.autopilot == Autopilot.ARDUPILOT:
            # legacy groups first (ArduCopter streams nothing but HEARTBEAT until asked), then per-message rates
            groups = [
                (mavlink.MAV_DATA_STREAM_EXTENDED_STATUS, self.config.status_hz),
                (mavlink.MAV_DATA_STREAM_POSITION, self.config.telemetry_hz),
                (mavlink.MAV_DATA_STREAM_EXTRA1, self.config.telemetry_hz),
                (mavlink.MAV_DATA_STREAM_EXTRA3, self.config.status_hz),
            ]
            for stream_id, hz in groups:
                self.link.send(
                    self.link.mav.request_data_stream_encode(
                        w.target_system, w.target_component, stream_id, max(1, round(hz)), 1
                    )
                )
        asked_s = now()
        for msg_id, hz in streams:
            self._commands.send_long(mavlink.MAV_CMD_SET_MESSAGE_INTERVAL, msg_id, 1e6 / hz)
            self._rate_asked_s[msg_id] = asked_s
            self._radio_asked[msg_id] = hz
        for msg_id in self.config.unused_streams:
            if w.seen_within(msg_id, self.config.stream_request_period_s + 1.0) or not self._trimmed:
                self._commands.send_long(mavlink.MAV_CMD_SET_MESSAGE_INTERVAL, msg_id, -1)
        self._trimmed = True
