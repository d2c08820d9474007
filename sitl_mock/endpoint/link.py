"""One MAVLink link of the mock: a transport with its own encoder, parsers and stream schedule.

Owns: `Link` (per-link sequence numbers, a robust parser per byte-stream source, the message intervals and
due times, the paced parameter-list queue, counters), the vehicle's MAVLink ids, and the target-id test.
Must not: decide what is sent when (`MavlinkEndpoint.service` does) or build messages.
"""

from __future__ import annotations

from collections import deque
from collections.abc import Callable
from dataclasses import dataclass, field

from pymavlink.dialects.v20 import ardupilotmega as mavlink

from sitl_mock.transports import VehicleTransport

SYSID = 1
COMPID = mavlink.MAV_COMP_ID_AUTOPILOT1


def for_us(target_system: int, target_component: int | None = None) -> bool:
    """A message addressed to this vehicle (0 = broadcast)."""
    if target_system not in (0, SYSID):
        return False
    return target_component is None or target_component in (0, COMPID)


@dataclass
class Link:
    """One transport and its MAVLink state: encoder (own seq), a parser per byte stream, stream schedule."""

    transport: VehicleTransport
    mav: mavlink.MAVLink
    profile: dict[int, float]  # default rates, Hz (empty for ArduPilot)
    intervals_s: dict[int, float] = field(default_factory=dict)
    next_due_s: dict[int, float] = field(default_factory=dict)
    parsers: dict[object, mavlink.MAVLink] = field(default_factory=dict)
    heard_peer: bool = False
    streaming: bool = False  # PX4: started (on heartbeat, or at once on UDP)
    silent_until_heartbeat: bool = False  # PX4 on serial stays quiet until it hears one [notes §10]
    param_queue: deque = field(default_factory=deque)
    param_next_s: float = 0.0
    next_heartbeat_s: float = 0.0
    frames_in: int = 0
    bad_frames: int = 0
    index: int = 0  # the link's channel number (0: the secure one for signing, as USB on the real ones)
    on_new_parser: Callable[[mavlink.MAVLink, int], None] | None = None  # signing arms each parser
    # its telemetry radio's flow control (RADIO_STATUS.txbuf, as ArduPilot's GCS_MAVLink): added to every interval
    radio_slowdown_s: float = 0.0

    def parser(self, source: object) -> mavlink.MAVLink:
        p = self.parsers.get(source)
        if p is None:
            p = mavlink.MAVLink(None, srcSystem=SYSID, srcComponent=COMPID)
            p.robust_parsing = True
            if self.on_new_parser is not None:
                self.on_new_parser(p, self.index)
            self.parsers[source] = p
        return p

    def stop_stream(self, msg_id: int) -> None:
        self.intervals_s.pop(msg_id, None)
        self.next_due_s.pop(msg_id, None)

    def set_stream(self, msg_id: int, interval_s: float, now_s: float) -> None:
        """Stream `msg_id` every `interval_s`, the first one at `now_s`."""
        self.intervals_s[msg_id] = interval_s
        self.next_due_s[msg_id] = now_s
