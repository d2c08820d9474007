"""The mission protocol's client (upload, download, clear a list of items of one `mission_type`), never blocking.

Owns: the exchanges of the MAVLink mission micro-service [notes §7, devguide services/mission]: upload =
MISSION_COUNT -> the vehicle's MISSION_REQUEST_INT(seq) (or legacy MISSION_REQUEST: answered alike) <->
MISSION_ITEM_INT -> MISSION_ACK; download = MISSION_REQUEST_LIST -> MISSION_COUNT -> MISSION_REQUEST_INT(seq)
<-> MISSION_ITEM_INT (or legacy MISSION_ITEM) -> our MISSION_ACK; clear = MISSION_CLEAR_ALL -> MISSION_ACK.
Timeouts per the devguide (1.5 s for a transaction's first answer, 0.25 s per item), each request re-sent
up to `retries` times (on an upload the last message we sent is re-sent: the vehicle re-requests what it
lacks); any MISSION_ACK with an error ends the transaction (`MissionError` with its MAV_MISSION_RESULT).
`MissionItem` is the item as MISSION_ITEM_INT carries it; `read_home` (HOME_POSITION on request), the point a
fence is drawn around. Must not: know what the items mean (the fence:
gcs.vehicle.fence) or decide anything.
"""

from __future__ import annotations

import asyncio
import logging
from dataclasses import dataclass
from typing import Any

from gcs.core.errors import FlightError
from gcs.link.mavlink_link import MavlinkLink, mavlink

log = logging.getLogger(__name__)

TIMEOUT_S = 1.5  # the devguide's default for a transaction's first answer
ITEM_TIMEOUT_S = 0.25  # ... and for each item
RETRIES = 5
MISSION = 0
FENCE = 1  # MAV_MISSION_TYPE_FENCE
RALLY = 2

_RESULTS = {
    0: "accepted",
    1: "error",
    2: "unsupported frame",
    3: "unsupported command",
    4: "no space",
    5: "invalid",
    6: "invalid param1",
    7: "invalid param2",
    8: "invalid param3",
    9: "invalid param4",
    10: "invalid x",
    11: "invalid y",
    12: "invalid param7",
    13: "invalid sequence",
    14: "denied",
    15: "cancelled",
}


def result_name(code: int) -> str:
    return _RESULTS.get(code, f"result {code}")


class MissionError(FlightError):
    """A mission transaction that failed: the vehicle's MISSION_ACK said no (`result` its MAV_MISSION_RESULT),
    or it stopped answering (`result` None)."""

    def __init__(self, text: str, result: int | None = None) -> None:
        super().__init__(text)
        self.result = result


@dataclass(frozen=True, slots=True)
class MissionItem:
    """One item as MISSION_ITEM_INT carries it (x, y: lat, lon deg*1e7 in global frames); seq = its index."""

    command: int
    param1: float
    x: int
    y: int
    frame: int = 5  # MAV_FRAME_GLOBAL_INT
    param2: float = 0.0
    param3: float = 0.0
    param4: float = 0.0
    z: float = 0.0


class _Inbox:
    """The vehicle's mission messages of one type, queued while a transaction runs."""

    def __init__(self, link: MavlinkLink, target_system: int, mission_type: int) -> None:
        self.link = link
        self.queue: asyncio.Queue[Any] = asyncio.Queue()
        self.target_system = target_system
        self.mission_type = mission_type

    def __call__(self, msg: Any) -> None:
        if msg.get_type() not in (
            "MISSION_ACK",
            "MISSION_COUNT",
            "MISSION_REQUEST_INT",
            "MISSION_REQUEST",
            "MISSION_ITEM_INT",
            "MISSION_ITEM",
        ):
            return
        if msg.get_srcSystem() != self.target_system or getattr(msg, "mission_type", 0) != self.mission_type:
            return
        if getattr(msg, "target_system", 0) not in (0, self.link.sysid):
            return
        self.queue.put_nowait(msg)

    def __enter__(self) -> _Inbox:
        self.link.add_handler(self)
        return self

    def __exit__(self, *exc: object) -> None:
        self.link.remove_handler(self)

    async def next(self, timeout_s: float) -> Any | None:
        try:
            async with asyncio.timeout(timeout_s):
                return await self.queue.get()
        except TimeoutError:
            return None


def _check_ack(msg: Any, what: str) -> None:
    if msg.type != 0:
        raise MissionError(f"{what}: the vehicle answered {result_name(msg.type)}", msg.type)


async def _exchange(
    inbox: _Inbox,
    request: Any,
    want: tuple[str, ...],
    wait_s: float,
    retries: int,
    what: str,
    seq: int | None = None,
) -> Any:
    """Send `request` until a message of a `want` type (and `seq`, if given) answers, re-sending after `wait_s`
    of silence, `retries` times; a MISSION_ACK with an error ends it (`_check_ack`), an ACCEPTED one is the
    answer only when MISSION_ACK is wanted (else it is left over from an earlier transaction)."""
    loop = asyncio.get_running_loop()
    for _ in range(retries + 1):
        inbox.link.send(request)
        deadline = loop.time() + wait_s
        while (left := deadline - loop.time()) > 0:
            msg = await inbox.next(left)
            if msg is None:
                break
            kind = msg.get_type()
            if kind == "MISSION_ACK":
                _check_ack(msg, what)
            if kind in want and (seq is None or int(msg.seq) == seq):
                return msg
    raise MissionError(f"{what}: no answer from the vehicle after {retries} retries")


async def upload(
    link: MavlinkLink,
    target_system: int,
    target_component: int,
    items: list[MissionItem],
    mission_type: int = FENCE,
    *,
    timeout_s: float = TIMEOUT_S,
    item_timeout_s: float = ITEM_TIMEOUT_S,
    retries: int = RETRIES,
) -> None:
    """Write `items` as the vehicle's list of `mission_type` (an empty list clears it); returns once the
    vehicle ACKed it (MAV_MISSION_ACCEPTED). MissionError otherwise."""
    mav, n = link.mav, len(items)
    what = f"mission upload ({n} items, type {mission_type})"
    last = mav.mission_count_encode(target_system, target_component, n, mission_type)
    sent_last_item = n == 0
    wait_s = timeout_s
    with _Inbox(link, target_system, mission_type) as inbox:
        link.send(last)
        tries = 0
        while True:
            msg = await inbox.next(wait_s)
            if msg is None:
                tries += 1
                if tries > retries:
                    raise MissionError(f"{what}: no answer from the vehicle after {retries} retries")
                log.debug("%s: timeout, re-sending %s", what, last.get_type())
                link.send(last)
                continue
            kind = msg.get_type()
            if kind == "MISSION_ACK":
                _check_ack(msg, what)
                if sent_last_item:
                    return
                continue  # an ACCEPTED left over from an earlier transaction
            if kind in ("MISSION_REQUEST_INT", "MISSION_REQUEST"):
                seq = int(msg.seq)
                if not 0 <= seq < n:
                    raise MissionError(f"{what}: the vehicle asked for item {seq}", 13)
                it = items[seq]
                last = mav.mission_item_int_encode(
                    target_system,
                    target_component,
                    seq,
                    it.frame,
                    it.command,
                    0,
                    1,
                    it.param1,
                    it.param2,
                    it.param3,
                    it.param4,
                    it.x,
                    it.y,
                    it.z,
                    mission_type,
                )
                link.send(last)
                sent_last_item = sent_last_item or seq == n - 1
                tries = 0
                wait_s = item_timeout_s if seq < n - 1 else timeout_s


async def download(
    link: MavlinkLink,
    target_system: int,
    target_component: int,
    mission_type: int = FENCE,
    *,
    timeout_s: float = TIMEOUT_S,
    item_timeout_s: float = ITEM_TIMEOUT_S,
    retries: int = RETRIES,
) -> list[MissionItem]:
    """The vehicle's list of `mission_type` (empty when it has none); MissionError if it stops answering."""
    mav = link.mav
    what = f"mission download (type {mission_type})"
    with _Inbox(link, target_system, mission_type) as inbox:
        count_msg = await _exchange(
            inbox,
            mav.mission_request_list_encode(target_system, target_component, mission_type),
            ("MISSION_COUNT",),
            timeout_s,
            retries,
            what,
        )
        items: list[MissionItem] = []
        for seq in range(int(count_msg.count)):
            msg = await _exchange(
                inbox,
                mav.mission_request_int_encode(target_system, target_component, seq, mission_type),
                ("MISSION_ITEM_INT", "MISSION_ITEM"),
                item_timeout_s,
                retries,
                what,
                seq,
            )
            legacy = msg.get_type() == "MISSION_ITEM"
            x, y = (round(msg.x * 1e7), round(msg.y * 1e7)) if legacy else (int(msg.x), int(msg.y))
            items.append(
                MissionItem(msg.command, msg.param1, x, y, msg.frame, msg.param2, msg.param3, msg.param4, float(msg.z))
            )
        link.send(mav.mission_ack_encode(target_system, target_component, mavlink.MAV_MISSION_ACCEPTED, mission_type))
        return items


async def clear(
    link: MavlinkLink,
    target_system: int,
    target_component: int,
    mission_type: int = FENCE,
    *,
    timeout_s: float = TIMEOUT_S,
    retries: int = RETRIES,
) -> None:
    """MISSION_CLEAR_ALL of `mission_type`, until the vehicle ACKs it; MissionError if it refuses or is silent."""
    what = f"mission clear (type {mission_type})"
    with _Inbox(link, target_system, mission_type) as inbox:
        request = link.mav.mission_clear_all_encode(target_system, target_component, mission_type)
        await _exchange(inbox, request, ("MISSION_ACK",), timeout_s, retries, what)


async def read_home(
    link: MavlinkLink,
    target_system: int,
    target_component: int,
    *,
    timeout_s: float = TIMEOUT_S,
    retries: int = RETRIES,
) -> tuple[float, float, float, tuple[float, float, float]] | None:
    """The vehicle's home, which a fence is drawn around: (lat deg, lon deg, alt m AMSL, its local NED m),
    from HOME_POSITION asked for by MAV_CMD_REQUEST_MESSAGE; None if it never came."""
    fut: asyncio.Future[Any] = asyncio.get_running_loop().create_future()

    def on_message(msg: Any) -> None:
        if msg.get_type() == "HOME_POSITION" and msg.get_srcSystem() == target_system and not fut.done():
            fut.set_result(msg)

    link.add_handler(on_message)
    try:
        for _ in range(retries + 1):
            link.send(
                link.mav.command_long_encode(
                    target_system,
                    target_component,
                    mavlink.MAV_CMD_REQUEST_MESSAGE,
                    0,
                    mavlink.MAVLINK_MSG_ID_HOME_POSITION,
                    0,
                    0,
                    0,
                    0,
                    0,
                    0,
                )
            )
            try:
                async with asyncio.timeout(timeout_s):
                    msg = await asyncio.shield(fut)
            except TimeoutError:
                continue
            return msg.latitude * 1e-7, msg.longitude * 1e-7, msg.altitude / 1000.0, (msg.x, msg.y, msg.z)
        return None
    finally:
        link.remove_handler(on_message)
        if not fut.done():
            fut.cancel()
