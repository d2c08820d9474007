"""Which component on the link is the vehicle, and whether it is still heard.

Owns: picking the vehicle from the first HEARTBEAT that says autopilot (component `SessionConfig.target_component`;
a GCS, gimbal, ADS-B, companion, Remote ID or camera never counts), the autopilot flavour it reports, dropping
other components sharing its sysid (counted, their STATUSTEXT logged), when each message id was last heard
(`seen_within`), the link-loss watch (lost after `link_timeout_s` of silence, regained on the next message, both
announced) and waking the session's task when the watch or the vehicle's state calls for it.
Must not: decode telemetry, send anything, block, or read any clock but the loop's.
"""

from __future__ import annotations

import asyncio
import contextlib
import logging
from typing import Any

from pymavlink.dialects.v20 import ardupilotmega as mavlink

from gcs.core.clock import now
from gcs.core.topic import Topic
from gcs.link import codec
from gcs.link.codec import Autopilot
from gcs.link.mavlink_link import MavlinkLink
from gcs.vehicle.config import SessionConfig
from gcs.vehicle.events import EventKind, SessionEvent, announce

log = logging.getLogger(__name__)

CHECK_PERIOD_S = 0.25  # the session's task looks at the link at least this often
_NOT_A_VEHICLE = (
    mavlink.MAV_TYPE_GCS,
    mavlink.MAV_TYPE_GIMBAL,
    mavlink.MAV_TYPE_ADSB,
    mavlink.MAV_TYPE_ONBOARD_CONTROLLER,
    mavlink.MAV_TYPE_ODID,
    mavlink.MAV_TYPE_CAMERA,
)


class LinkWatch:
    """The vehicle's identity on `link` and the link's liveness. `accept` then `heard` every message."""

    def __init__(self, link: MavlinkLink, config: SessionConfig, events: Topic[SessionEvent]) -> None:
        self.link = link
        self.config = config
        self._events = events
        self.autopilot: Autopilot | None = None
        self.target_system = 0
        self.target_component = 0
        self.vehicle_type = 0
        self.last_rx_s: float | None = None
        self.link_ok = False  # heard from the vehicle within link_timeout_s
        self.link_losses = 0
        self.other_component_msgs = 0  # from the vehicle's sysid but not its autopilot: ignored
        self._seen: dict[int, float] = {}  # msg id -> session time last received
        self._wake = asyncio.Event()

    def _is_vehicle_heartbeat(self, msg: Any) -> bool:
        return (
            msg.get_srcComponent() == self.config.target_component
            and msg.autopilot != mavlink.MAV_AUTOPILOT_INVALID
            and msg.type not in _NOT_A_VEHICLE
        )

    def accept(self, msg: Any) -> bool:
        """True for a message from the vehicle. The first vehicle HEARTBEAT picks it (announced)."""
        mtype = msg.get_type()
        src = msg.get_srcSystem()
        if mtype == "HEARTBEAT" and not self.target_system and self._is_vehicle_heartbeat(msg):
            self.target_system, self.target_component = src, msg.get_srcComponent()
            self.autopilot = Autopilot.from_heartbeat(msg.autopilot)
            self.vehicle_type = msg.type
            log.info("vehicle %d/%d: %s (type %d)", src, self.target_component, self.autopilot.value, msg.type)
            announce(self._events, EventKind.AUTOPILOT, self.autopilot.value)
        if not self.target_system or src != self.target_system:
            return False
        if msg.get_srcComponent() != self.target_component:
            self.other_component_msgs += 1
            if mtype == "STATUSTEXT":  # e.g. a Remote ID module's complaint: worth a log line, no more
                log.info("vehicle component %d: %s", msg.get_srcComponent(), codec.statustext_text(msg))
            return False
        return True

    def heard(self, msg_id: int, now_s: float) -> bool:
        """Note a message from the vehicle; True when it ends a link loss (announced)."""
        self._seen[msg_id] = now_s
        self.last_rx_s = now_s
        if self.link_ok:
            return False
        regained = self.link_losses > 0
        self.link_ok = True
        if regained:
            log.warning("link regained")
            announce(self._events, EventKind.LINK_REGAINED, "link regained")
        self._wake.set()
        return regained

    def pin_sender(self) -> None:
        """The vehicle's HEARTBEAT is being handled: on udpin, reply to its address, not whoever sent last."""
        self.link.pin_sender()

    def seen_within(self, msg_id: int, age_s: float) -> bool:
        t = self._seen.get(msg_id)
        return t is not None and now() - t <= age_s

    def forget_telemetry(self) -> None:
        """The vehicle rebooted: nothing but its HEARTBEAT counts as heard any more."""
        for msg_id in list(self._seen):
            if msg_id != mavlink.MAVLINK_MSG_ID_HEARTBEAT:
                del self._seen[msg_id]

    def loss(self) -> float:
        """Fraction of the vehicle's frames lost on the link (sequence numbers); 0 before it is found."""
        return self.link.loss_of(self.target_system, self.target_component) if self.target_system else 0.0

    def check_silence(self, now_s: float) -> bool:
        """True when the link has just been lost: `link_timeout_s` without a message (announced)."""
        if not (
            self.link_ok and self.last_rx_s is not None and now_s - self.last_rx_s >= self.config.link_timeout_s - 1e-6
        ):
            return False
        self.link_ok = False
        self.link_losses += 1
        log.warning("link lost: no data from the vehicle for %.1f s", now_s - self.last_rx_s)
        announce(self._events, EventKind.LINK_LOST, f"no data from the vehicle for {now_s - self.last_rx_s:.1f} s")
        return True

    def wake(self) -> None:
        """Make the session's task look again now."""
        self._wake.set()

    async def wait_next_check(self, now_s: float) -> None:
        """Sleep until the next check: after CHECK_PERIOD_S, exactly when the link would time out (so loss is
        reported at once), or on `wake()`, whichever comes first."""
        loop = asyncio.get_running_loop()
        wake = now_s + CHECK_PERIOD_S
        if self.link_ok and self.last_rx_s is not None:
            wake = min(wake, self.last_rx_s + self.config.link_timeout_s)
        self._wake.clear()
        # asyncio.timeout, not wait_for: Python 3.11's wait_for swallows a cancellation that arrives
        # together with the awaited result, and a long-lived task must always stop when cancelled
        with contextlib.suppress(TimeoutError):
            async with asyncio.timeout(max(1e-3, wake - loop.time())):
                await self._wake.wait()
