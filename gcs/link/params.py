"""Reading autopilot parameters over MAVLink (PARAM_REQUEST_READ -> PARAM_VALUE), without blocking the loop.

Owns only the request/answer exchange with retries. It does not cache a parameter table, write parameters or
decide what a value means: callers (gcs.flight.flight) do that.
"""

from __future__ import annotations

import asyncio
import contextlib
import logging
from typing import Any

from gcs.link.mavlink_link import MavlinkLink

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
