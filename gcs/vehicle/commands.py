"""The MAVLink command protocol: COMMAND_LONG to the vehicle and its COMMAND_ACK.

Owns: encoding COMMAND_LONG (unset params NaN for PX4, 0 otherwise: MAVSDK's convention), matching ACKs (by
command; addressed to us or broadcast), retries with the confirmation counter, IN_PROGRESS, timeouts, one
command of each kind in flight at a time, `CommandError` (MAV_RESULT and the autopilot's STATUSTEXT reason) and
`LinkLostError`, and the send/retry counters.
Must not: know what a command means (the session's verbs do), decode other telemetry, block, or read any clock
but the loop's.
"""

from __future__ import annotations

import asyncio
import logging
import math
from collections.abc import Callable
from typing import Any

from pymavlink.dialects.v20 import ardupilotmega as mavlink

from gcs.core.errors import FlightError
from gcs.link.codec import Autopilot
from gcs.link.mavlink_link import MavlinkLink
from gcs.vehicle.config import SessionConfig
from gcs.vehicle.events import StatusTexts
from gcs.vehicle.watch import LinkWatch

log = logging.getLogger(__name__)

RESULT_NAMES = {
    0: "ACCEPTED",
    1: "TEMPORARILY_REJECTED",
    2: "DENIED",
    3: "UNSUPPORTED",
    4: "FAILED",
    5: "IN_PROGRESS",
    6: "CANCELLED",
    7: "COMMAND_LONG_ONLY",
    8: "COMMAND_INT_ONLY",
    9: "UNSUPPORTED_MAV_FRAME",
}


class CommandError(FlightError):
    """A command the autopilot refused or never acknowledged. `result` is the MAV_RESULT (None: no ACK)."""

    def __init__(self, what: str, result: int | None, reason: str = "", detail: str = "") -> None:
        self.what = what
        self.result = result
        self.reason = reason
        self.detail = detail
        res = "no COMMAND_ACK" if result is None else RESULT_NAMES.get(result, str(result))
        text = f"{what} {detail or 'failed'} ({res})"  # detail reads as a predicate: "denied", "failed: ..."
        if reason:
            text += f": {reason}"
        super().__init__(text)


class LinkLostError(FlightError):
    """Commanding while the link is down."""


class Commands:
    """COMMAND_LONG to the vehicle `watch` picked; feed it every COMMAND_ACK from the vehicle (`on_ack`)."""

    def __init__(self, link: MavlinkLink, config: SessionConfig, watch: LinkWatch, texts: StatusTexts) -> None:
        self.link = link
        self.config = config
        self._watch = watch
        self._texts = texts
        self.sent = 0  # COMMAND_LONG frames, re-sends included
        self.retried = 0  # re-sends after an ACK timeout
        self._acks: dict[int, asyncio.Future] = {}
        self._locks: dict[int, asyncio.Lock] = {}

    def _param(self, value: float | None) -> float:
        if value is not None:
            return float(value)
        return math.nan if self._watch.autopilot == Autopilot.PX4 else 0.0  # MAVSDK's convention for unset params

    def send_long(self, command: int, *params: float | None, confirmation: int = 0) -> None:
        """Send one COMMAND_LONG (fire and forget); missing params count as unset."""
        p = [self._param(v) for v in params] + [self._param(None)] * (7 - len(params))
        self.sent += 1
        self.link.send(
            self.link.mav.command_long_encode(
                self._watch.target_system, self._watch.target_component, command, confirmation, *p
            )
        )

    def on_ack(self, msg: Any, now_s: float) -> None:
        tgt = getattr(msg, "target_system", 0)
        if tgt not in (0, self.link.sysid):
            return
        fut = self._acks.get(msg.command)
        if fut is not None and not fut.done():
            fut.set_result(msg)

    def require_link(self, what: str) -> None:
        """LinkLostError unless the vehicle was found and is heard."""
        if not self._watch.target_system:
            raise LinkLostError(f"{what}: no vehicle heartbeat yet")
        if not self._watch.link_ok:
            raise LinkLostError(f"{what}: link lost")

    async def command(
        self,
        command: int,
        *params: float | None,
        what: str = "",
        done: Callable[[], bool] | None = None,
        retries: int | None = None,
        timeout_s: float | None = None,
    ) -> Any:
        """Send COMMAND_LONG and wait for its ACK; returns the ACK (or None when `done()` confirmed it).

        Re-sent with confirmation+1 on every ACK timeout. After an IN_PROGRESS ack it waits up to
        `in_progress_timeout_s` for the final one. A refusal raises CommandError with the STATUSTEXT reason -
        unless it answers a re-send and `done()` shows the first copy already worked (PX4 rejects a duplicate).
        """
        what = what or f"command {command}"
        cfg = self.config
        retries = cfg.retries if retries is None else retries
        timeout_s = cfg.ack_timeout_s if timeout_s is None else timeout_s
        self.require_link(what)
        lock = self._locks.setdefault(command, asyncio.Lock())
        loop = asyncio.get_running_loop()
        async with lock:
            t0 = loop.time()
            for attempt in range(retries + 1):
                self.require_link(what)
                if attempt:
                    self.retried += 1
                    log.debug("%s: no ACK, retry %d/%d", what, attempt, retries)
                fut = loop.create_future()
                self._acks[command] = fut
                self.send_long(command, *params, confirmation=min(attempt, 255))
                wait = timeout_s
                while True:
                    try:
                        async with asyncio.timeout(wait):
                            ack = await asyncio.shield(fut)
                    except TimeoutError:
                        ack = None
                        break
                    if ack.result == mavlink.MAV_RESULT_IN_PROGRESS:
                        fut = loop.create_future()
                        self._acks[command] = fut
                        wait = cfg.in_progress_timeout_s
                        continue
                    break
                self._acks.pop(command, None)
                if ack is None:
                    if done is not None and done():
                        return None
                    continue
                if ack.result == mavlink.MAV_RESULT_ACCEPTED:
                    return ack
                if attempt and done is not None and done():
                    return ack
                raise CommandError(what, ack.result, self._texts.reason_since(t0))
            if done is not None and done():
                return None
            raise CommandError(what, None, self._texts.reason_since(t0), f"failed after {retries + 1} tries")
