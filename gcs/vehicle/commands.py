"""The MAVLink command protocol: COMMAND_LONG to the vehicle and its COMMAND_ACK.

Owns: encoding COMMAND_LONG (unset params NaN for PX4, 0 otherwise: MAVSDK's convention), matching ACKs (by
command; addressed to us or broadcast), retries with the confirmation counter, IN_PROGRESS, timeouts, one
command of each kind in flight at a time, timeouts in the vehicle's time (a try waits until the vehicle's clock,
as `gcs.vehicle.vclock` measures it, has advanced by the timeout: a SITL that a loaded machine slows down gets
the time it needs to answer), `CommandError` (MAV_RESULT and the autopilot's STATUSTEXT reason) and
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
from gcs.vehicle.vclock import VehicleClock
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


# A try's timeout is the vehicle's time. When our loop's timeout expires with the vehicle heard meanwhile but
# its clock advanced by less than VEHICLE_SLOW of it, the try waits on for the rest (at the pace the vehicle
# showed), up to MAX_STRETCH times the timeout of our time. A vehicle heard at our pace (every real vehicle,
# the in-process mock) never stretches a try; a silent one (link lost) neither: the link watch rules then.
VEHICLE_SLOW = 0.9
MAX_STRETCH = 20.0
MIN_PACE = 1.0 / MAX_STRETCH


class Commands:
    """COMMAND_LONG to the vehicle `watch` picked; feed it every COMMAND_ACK from the vehicle (`on_ack`)."""

    def __init__(
        self,
        link: MavlinkLink,
        config: SessionConfig,
        watch: LinkWatch,
        texts: StatusTexts,
        vclock: VehicleClock | None = None,
    ) -> None:
        self.link = link
        self.config = config
        self._watch = watch
        self._texts = texts
        self._vclock = vclock
        self.sent = 0  # COMMAND_LONG frames, re-sends included
        self.retried = 0  # re-sends after an ACK timeout
        self.stretched = 0  # tries that waited on because the vehicle's clock ran slower than ours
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

    def _vehicle_mark(self, now_s: float) -> tuple[float, int] | None:
        """(the vehicle's time now, samples heard so far), or None while its clock is unknown."""
        vc = self._vclock
        vt = vc.vehicle_time_s(now_s) if vc is not None else None
        return None if vc is None or vt is None else (vt, vc.received)

    def _vehicle_left_s(self, mark: tuple[float, int] | None, t_start: float, now_s: float, timeout_s: float) -> float:
        """Our seconds a try that started at `t_start` (vehicle `mark`) still waits at `now_s`: 0 unless the
        vehicle was heard since and its clock advanced by less than VEHICLE_SLOW of `timeout_s`."""
        now_mark = self._vehicle_mark(now_s)
        waited = now_s - t_start
        if mark is None or now_mark is None or now_mark[1] == mark[1] or waited <= 0:
            return 0.0
        advanced = now_mark[0] - mark[0]
        if advanced < 0 or advanced >= VEHICLE_SLOW * timeout_s or waited >= MAX_STRETCH * timeout_s:
            return 0.0  # a reboot (its clock went back), the vehicle kept pace, or the cap
        pace = max(advanced / waited, MIN_PACE)
        return min((timeout_s - advanced) / pace, MAX_STRETCH * timeout_s - waited)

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
                phase_s = wait = timeout_s  # the phase's timeout (vehicle time); the current wait (ours)
                t_phase, mark = loop.time(), self._vehicle_mark(loop.time())
                while True:
                    try:
                        async with asyncio.timeout(wait):
                            ack = await asyncio.shield(fut)
                    except TimeoutError:
                        if fut.done():  # the ACK came in the same loop pass as the timeout (a busy GCS)
                            ack = fut.result()
                        else:
                            wait = self._vehicle_left_s(mark, t_phase, loop.time(), phase_s)
                            if wait > 0:  # the vehicle's clock has not given it the timeout yet
                                self.stretched += 1
                                continue
                            ack = None
                            break
                    if ack.result == mavlink.MAV_RESULT_IN_PROGRESS:
                        fut = loop.create_future()
                        self._acks[command] = fut
                        phase_s = wait = cfg.in_progress_timeout_s
                        t_phase, mark = loop.time(), self._vehicle_mark(loop.time())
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
