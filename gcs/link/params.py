"""Reading autopilot parameters over MAVLink (PARAM_REQUEST_READ -> PARAM_VALUE), without blocking the loop.

Owns the request/answer exchanges with retries: read one (`read_param`, `read_one`), read the whole table
(`read_all`: PARAM_REQUEST_LIST, missing indices re-requested by index), write with the PARAM_VALUE echo
(`write_param`, the type kept), the integer encodings (PX4 byte-wise, ArduPilot C-cast [notes §7]), and
`vehicle_link`, the open link to the first autopilot that the one-shot commands (param, fence) work on. It does
not cache a table, read files or decide what a value means: callers (gcs.flight.flight, gcs.app.param) do that.
"""

from __future__ import annotations

import asyncio
import contextlib
import logging
import struct
from collections.abc import AsyncIterator, Callable, Collection
from dataclasses import dataclass
from typing import Any

from gcs.core.errors import FlightError
from gcs.link.mavlink_link import MavlinkLink, mavlink

log = logging.getLogger(__name__)


async def read_param(
    link: MavlinkLink, target_system: int, target_component: int, name: str, *, timeout_s: float = 1.0, tries: int = 3
) -> float | None:
    """The value of parameter `name` on the target, or None if it never answered (or has no such parameter:
    both autopilots stay silent then). Each try waits `timeout_s` of session time."""
    loop = asyncio.get_running_loop()
    fut: asyncio.Future[float] = loop.create_future()

    def on_message(msg: Any) -> None:
        if (
            msg.get_type() == "PARAM_VALUE"
            and msg.get_srcSystem() == target_system
            and str(msg.param_id).rstrip("\x00") == name
            and not fut.done()
        ):
            fut.set_result(float(msg.param_value))

    link.add_handler(on_message)
    try:
        for _ in range(max(1, tries)):
            link.send(link.mav.param_request_read_encode(target_system, target_component, name.encode("ascii"), -1))
            with contextlib.suppress(TimeoutError):
                async with asyncio.timeout(timeout_s):
                    return await asyncio.shield(fut)
        return None
    finally:
        link.remove_handler(on_message)
        if not fut.done():
            fut.cancel()


# -- the whole table, one parameter with its type, and writes ---------------------------------------------------

INT_TYPES = frozenset(range(1, 9))  # MAV_PARAM_TYPE UINT8 .. INT64
REAL32 = 9
_STRUCT = {1: "<B", 2: "<b", 3: "<H", 4: "<h", 5: "<I", 6: "<i"}


@dataclass(frozen=True)
class Param:
    """One parameter as the vehicle reported it: `value` decoded, `ptype` the MAV_PARAM_TYPE it came with."""

    name: str
    value: float
    ptype: int
    index: int


def decode_value(wire: float, ptype: int, bytewise: bool) -> float:
    """PARAM_VALUE.param_value -> the value. `bytewise` (PX4): integer types carry their bits in the float;
    otherwise (ArduPilot) the float is the C-cast value [notes §7]."""
    if bytewise and ptype in _STRUCT:
        raw = struct.pack("<f", wire)
        fmt = _STRUCT[ptype]
        return float(struct.unpack(fmt, raw[: struct.calcsize(fmt)])[0])
    return float(wire)


def encode_value(value: float, ptype: int, bytewise: bool) -> float:
    """The value -> PARAM_SET.param_value (inverse of `decode_value`)."""
    if bytewise and ptype in _STRUCT:
        fmt = _STRUCT[ptype]
        raw = struct.pack(fmt, int(value)).ljust(4, b"\x00")
        return float(struct.unpack("<f", raw)[0])
    return float(value)


def _name(raw: Any) -> str:
    if isinstance(raw, bytes):
        raw = raw.decode("ascii", "replace")
    return str(raw).split("\x00", 1)[0]


def _param_of(msg: Any, bytewise: bool) -> Param:
    return Param(
        _name(msg.param_id), decode_value(msg.param_value, msg.param_type, bytewise), msg.param_type, msg.param_index
    )


Progress = Callable[[int, int], None]


async def read_all(
    link: MavlinkLink,
    target_system: int,
    target_component: int,
    *,
    bytewise: bool,
    timeout_s: float = 1.0,
    tries: int = 5,
    batch: int = 32,
    progress: Progress | None = None,
) -> list[Param] | None:
    """Every parameter, in index order, or None if the vehicle never answered the list request.

    PARAM_REQUEST_LIST (re-sent up to `tries` times until a first PARAM_VALUE arrives), then, once the stream
    has been quiet for `timeout_s`, the missing indices are re-requested by PARAM_REQUEST_READ with their
    index, `batch` at a time; gives up (None) after `tries` quiet rounds that brought nothing new. PX4's
    off-spec hash PARAM_VALUE (index beyond param_count) is ignored. `progress(received, count)` on every new
    parameter."""
    loop = asyncio.get_running_loop()
    got: dict[int, Param] = {}
    count: list[int] = []
    changed = asyncio.Event()

    def on_message(msg: Any) -> None:
        if msg.get_type() != "PARAM_VALUE" or msg.get_srcSystem() != target_system:
            return
        if target_component and msg.get_srcComponent() != target_component:
            return
        n = int(msg.param_count)
        if not count:
            count.append(n)
        idx = int(msg.param_index)
        if not 0 <= idx < count[0] or idx in got:
            return
        got[idx] = _param_of(msg, bytewise)
        changed.set()
        if progress is not None:
            progress(len(got), count[0])

    async def quiet(want: Collection[int] = ()) -> None:
        """Until every parameter (or every index in `want`) arrived, or nothing new for `timeout_s`."""
        while not (count and len(got) >= count[0]) and not (want and all(i in got for i in want)):
            changed.clear()
            try:
                async with asyncio.timeout(timeout_s):
                    await changed.wait()
            except TimeoutError:
                return

    link.add_handler(on_message)
    try:
        for _ in range(max(1, tries)):
            link.send(link.mav.param_request_list_encode(target_system, target_component))
            await quiet()
            if count:
                break
        if not count:
            return None
        fruitless = 0
        while len(got) < count[0]:
            before = len(got)
            missing = [i for i in range(count[0]) if i not in got][:batch]
            for idx in missing:
                link.send(link.mav.param_request_read_encode(target_system, target_component, b"", idx))
            started = loop.time()
            await quiet(missing)
            log.debug("re-requested %d missing parameters in %.2f s", len(missing), loop.time() - started)
            fruitless = 0 if len(got) > before else fruitless + 1
            if fruitless >= max(1, tries):
                return None
        return [got[i] for i in range(count[0])]
    finally:
        link.remove_handler(on_message)


async def read_one(
    link: MavlinkLink,
    target_system: int,
    target_component: int,
    name: str,
    *,
    bytewise: bool,
    timeout_s: float = 1.0,
    tries: int = 3,
) -> Param | None:
    """Parameter `name` with its type, or None when the vehicle stays silent (no answer, or no such name)."""
    return await _exchange(
        link,
        target_system,
        name,
        lambda: link.mav.param_request_read_encode(target_system, target_component, name.encode("ascii"), -1),
        bytewise=bytewise,
        timeout_s=timeout_s,
        tries=tries,
    )


async def write_param(
    link: MavlinkLink,
    target_system: int,
    target_component: int,
    name: str,
    value: float,
    ptype: int,
    *,
    bytewise: bool,
    timeout_s: float = 1.0,
    tries: int = 3,
) -> Param | None:
    """PARAM_SET `name` = `value` as MAV_PARAM_TYPE `ptype` (the type the vehicle reported: kept), re-sent until
    the vehicle's PARAM_VALUE echo arrives; returns that echo (the value the vehicle now has, which is not
    `value` when it refused or clamped the write), or None if no echo came in `tries` tries."""
    wire = encode_value(value, ptype, bytewise)
    echo = None
    # A PARAM_VALUE does not say whether it answers our PARAM_SET or an earlier read (a late reply to a
    # re-sent PARAM_REQUEST_READ carries the old value): an echo with another value is asked again, so only a
    # vehicle that keeps answering with it has refused or clamped the write.
    for _ in range(max(1, tries)):
        echo = await _exchange(
            link,
            target_system,
            name,
            lambda: link.mav.param_set_encode(target_system, target_component, name.encode("ascii"), wire, ptype),
            bytewise=bytewise,
            timeout_s=timeout_s,
            tries=tries,
        )
        if echo is None or abs(echo.value - value) <= 1e-6 * max(1.0, abs(value)):
            return echo
    return echo


async def _exchange(
    link: MavlinkLink,
    target_system: int,
    name: str,
    request: Callable[[], Any],
    *,
    bytewise: bool,
    timeout_s: float,
    tries: int,
) -> Param | None:
    loop = asyncio.get_running_loop()
    fut: asyncio.Future[Param] = loop.create_future()

    def on_message(msg: Any) -> None:
        if (
            msg.get_type() == "PARAM_VALUE"
            and msg.get_srcSystem() == target_system
            and _name(msg.param_id) == name
            and not fut.done()
        ):
            fut.set_result(_param_of(msg, bytewise))

    link.add_handler(on_message)
    try:
        for _ in range(max(1, tries)):
            link.send(request())
            with contextlib.suppress(TimeoutError):
                async with asyncio.timeout(timeout_s):
                    return await asyncio.shield(fut)
        return None
    finally:
        link.remove_handler(on_message)
        if not fut.done():
            fut.cancel()


async def wait_autopilot(link: MavlinkLink, timeout_s: float) -> tuple[int, int, bool] | None:
    """(sysid, compid, is PX4) of the first autopilot HEARTBEAT (replies are pinned to its sender), or None
    after `timeout_s`. PX4 encodes integer parameters byte-wise, ArduPilot C-casts [notes §7]."""
    fut: asyncio.Future[tuple[int, int, bool]] = asyncio.get_running_loop().create_future()

    def on_message(msg: Any) -> None:
        if msg.get_type() == "HEARTBEAT" and msg.autopilot != mavlink.MAV_AUTOPILOT_INVALID and not fut.done():
            link.pin_sender()
            fut.set_result((msg.get_srcSystem(), msg.get_srcComponent(), msg.autopilot == mavlink.MAV_AUTOPILOT_PX4))

    link.add_handler(on_message)
    try:
        async with asyncio.timeout(timeout_s):
            return await fut
    except TimeoutError:
        return None
    finally:
        link.remove_handler(on_message)


@contextlib.asynccontextmanager
async def vehicle_link(
    target: Any, *, sysid: int, compid: int, timeout_s: float
) -> AsyncIterator[tuple[MavlinkLink, int, int, bool]]:
    """An open MavlinkLink to `target` (URL or transport) with its run task (GCS heartbeat, tlog), and the
    first autopilot's (sysid, compid, is PX4) from `wait_autopilot`; FlightError (one line) when it cannot be
    opened or no heartbeat comes in `timeout_s`. Everything is closed on the way out."""
    try:
        link = MavlinkLink(target, sysid=sysid, compid=compid)
        await link.open()
    except OSError as exc:
        raise FlightError(f"cannot open {target}: {exc.strerror or exc}") from None
    runner = asyncio.create_task(link.run())
    try:
        vehicle = await wait_autopilot(link, timeout_s)
        if vehicle is None:
            raise FlightError(f"no vehicle heartbeat in {timeout_s:g} s on {target}")
        yield (link, *vehicle)
    finally:
        runner.cancel()
        with contextlib.suppress(asyncio.CancelledError):
            await runner
        link.close()
