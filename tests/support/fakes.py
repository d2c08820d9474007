"""A scripted MAVLink autopilot for gcs unit tests: the test decides every answer (no physics).

Speaks through a `gcs.core.loopback.LoopbackEnd` with pymavlink's codec; `on_command(msg) -> MAV_RESULT | None`
scripts the COMMAND_ACK (None: no ACK). Everything it received is kept in `received`. `fake_link()` sets one
up on a loopback pair. `idle_link()` is our link with nobody on the other end, for units fed frames directly.
"""

from __future__ import annotations

import asyncio
from collections.abc import AsyncIterator, Callable
from contextlib import asynccontextmanager
from typing import Any

from pymavlink.dialects.v20 import ardupilotmega as mavlink

from gcs.core.loopback import LoopbackEnd, loopback_pair
from gcs.link.mavlink_link import MavlinkLink


class _Sink:
    def __init__(self, end: LoopbackEnd) -> None:
        self.end = end

    def write(self, buf: bytes) -> None:
        self.end.send(bytes(buf))


class FakeVehicle:
    def __init__(
        self,
        end: LoopbackEnd,
        autopilot: int = mavlink.MAV_AUTOPILOT_PX4,
        sysid: int = 1,
        stream_without_request: bool = True,
    ) -> None:
        self.end = end
        self.autopilot = autopilot
        self.mav = mavlink.MAVLink(_Sink(end), srcSystem=sysid, srcComponent=1)
        self.rx = mavlink.MAVLink(None)
        self.rx.robust_parsing = True
        end.set_receiver(self._on_bytes)
        self.received: list = []
        self.custom_mode = 0
        self.armed = False
        self.pos = (0.0, 0.0, 0.0)
        self.streaming = stream_without_request
        self.prearm_ok = True
        self.home = True
        self.ekf_flags = mavlink.EKF_POS_HORIZ_ABS | mavlink.EKF_ATTITUDE
        self.on_command: Callable[[object], int | None] = lambda msg: mavlink.MAV_RESULT_ACCEPTED
        self.silent = False
        self.boot_ms = 0

    def _on_bytes(self, data: bytes) -> None:
        for msg in self.rx.parse_buffer(data) or []:
            if msg.get_type() == "BAD_DATA":
                continue
            self.received.append(msg)
            if msg.get_type() == "COMMAND_LONG":
                if msg.command == mavlink.MAV_CMD_SET_MESSAGE_INTERVAL:
                    self.streaming = True
                if msg.command == mavlink.MAV_CMD_REQUEST_MESSAGE and msg.param1 == 242 and self.home:
                    self.send_home()
                result = self.on_command(msg)
                if result is not None:
                    self.ack(msg.command, result)
            elif msg.get_type() == "REQUEST_DATA_STREAM":
                self.streaming = True

    def ack(self, command: int, result: int, progress: int = 0) -> None:
        self.mav.send(self.mav.command_ack_encode(command, result, progress, 0, 245, 190))

    def statustext(self, text: str, severity: int = mavlink.MAV_SEVERITY_WARNING) -> None:
        self.mav.send(self.mav.statustext_encode(severity, text.encode()))

    def send_home(self) -> None:
        self.mav.send(self.mav.home_position_encode(473977420, 85455940, 488000, 0, 0, 0, [1, 0, 0, 0], 0, 0, 0))

    def commands(self, command: int) -> list:
        return [m for m in self.received if m.get_type() == "COMMAND_LONG" and m.command == command]

    def of_type(self, name: str) -> list:
        return [m for m in self.received if m.get_type() == name]

    async def run(self, rate_hz: float = 20.0) -> None:
        loop = asyncio.get_running_loop()
        n = 0
        t0 = loop.time()
        while True:
            self.boot_ms = int((loop.time() - t0) * 1000) + 1000
            if not self.silent:
                if n % int(rate_hz) == 0:
                    base = mavlink.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED | (
                        mavlink.MAV_MODE_FLAG_SAFETY_ARMED if self.armed else 0
                    )
                    self.mav.send(
                        self.mav.heartbeat_encode(
                            mavlink.MAV_TYPE_QUADROTOR,
                            self.autopilot,
                            base,
                            self.custom_mode,
                            mavlink.MAV_STATE_STANDBY,
                        )
                    )
                    if self.streaming:
                        prearm = mavlink.MAV_SYS_STATUS_PREARM_CHECK
                        self.mav.send(
                            self.mav.sys_status_encode(
                                prearm, prearm, prearm if self.prearm_ok else 0, 100, 12600, 100, 80, 0, 0, 0, 0, 0, 0
                            )
                        )
                        self.mav.send(self.mav.ekf_status_report_encode(self.ekf_flags, 0, 0, 0, 0, 0))
                if self.streaming:
                    x, y, z = self.pos
                    self.mav.send(self.mav.local_position_ned_encode(self.boot_ms, x, y, z, 0, 0, 0))
                    self.mav.send(self.mav.attitude_encode(self.boot_ms, 0, 0, 0.5, 0, 0, 0))
            n += 1
            await asyncio.sleep(1.0 / rate_hz)


@asynccontextmanager
async def fake_link(**fake_kwargs: Any) -> AsyncIterator[tuple[LoopbackEnd, FakeVehicle]]:
    """A `FakeVehicle(vehicle_end, **fake_kwargs)` running (`run()` as a task) on one end of a fresh loopback
    pair; yields `(gcs_end, fake)`; the task is cancelled on exit. With our session:
    `async with fake_link() as (gcs_end, fake), session_on(gcs_end) as rig:` (tests.support.mock)."""
    gcs_end, vehicle_end = loopback_pair()
    fake = FakeVehicle(vehicle_end, **fake_kwargs)
    task = asyncio.create_task(fake.run())
    try:
        yield gcs_end, fake
    finally:
        task.cancel()
        await asyncio.gather(task, return_exceptions=True)


def idle_link(**link_kwargs: Any) -> MavlinkLink:
    """`MavlinkLink(gcs_end, **link_kwargs)` on one end of a fresh loopback pair with nobody on the other, never
    opened: the link a unit needs to hang on when the test feeds it frames directly (`gcs.vehicle.watch`)."""
    gcs_end, _ = loopback_pair()
    return MavlinkLink(gcs_end, **link_kwargs)
