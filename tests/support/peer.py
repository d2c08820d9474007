"""`GcsPeer`: a tiny independent MAVLink client (pymavlink's codec only) for talking to the mock autopilot.

It shares no code with `gcs/`, so a mock test checks the mock against MAVLink itself, not against our GCS:

```python
async with mock_link("px4") as (gcs_end, vehicle):
    peer = GcsPeer.on_loopback(gcs_end)
    peer.start_heartbeat()
    await wait_armable(peer)
    await arm(peer)
    ack = await peer.command(M.MAV_CMD_NAV_TAKEOFF, *([math.nan] * 7))
    peer.stop()
```
Also the PX4 `custom_mode` values and SET_POSITION_TARGET type masks those tests use.
"""

from __future__ import annotations

import asyncio
import math
from collections.abc import Callable

from pymavlink.dialects.v20 import ardupilotmega as mavlink

from gcs.core.loopback import LoopbackEnd

M = mavlink
PX4_OFFBOARD = 6 << 16  # PX4 custom_mode: main mode OFFBOARD
PX4_LOITER = (4 << 16) | (3 << 24)  # PX4 custom_mode: AUTO.LOITER
VEL_ONLY = 0b110111000111  # 3527: SET_POSITION_TARGET_* velocity only (pos, acc, yaw, yaw rate ignored)
POS_ONLY = 0b110111111000  # 3576: position only


class GcsPeer:
    """A MAVLink client on any byte pipe: records every message with its loop time, awaits messages."""

    def __init__(self, send_bytes: Callable[[bytes], object], sysid: int = 245, compid: int = 190) -> None:
        self.mav = M.MAVLink(None, srcSystem=sysid, srcComponent=compid)
        self.parser = M.MAVLink(None)
        self.parser.robust_parsing = True
        self._send_bytes = send_bytes
        self.log: list[tuple[float, object]] = []
        self.latest: dict[str, object] = {}
        self._waiters: list[tuple[object, asyncio.Future]] = []
        self._hb_task: asyncio.Task | None = None

    @classmethod
    def on_loopback(cls, end: LoopbackEnd, **kw) -> GcsPeer:
        """A peer sending on `end` and receiving everything `end` receives."""
        peer = cls(end.send, **kw)
        end.set_receiver(peer.feed)
        return peer

    def feed(self, data: bytes) -> None:
        t = asyncio.get_running_loop().time()
        for msg in self.parser.parse_buffer(data) or []:
            if msg.get_type() == "BAD_DATA":
                continue
            self.log.append((t, msg))
            self.latest[msg.get_type()] = msg
            for pred, fut in list(self._waiters):
                if not fut.done() and pred(msg):
                    fut.set_result(msg)

    def send(self, msg) -> None:
        self._send_bytes(msg.pack(self.mav))

    async def wait(self, mtype: str, pred=None, timeout: float = 5.0):
        """The next `mtype` message (satisfying `pred`) within `timeout` loop seconds."""
        fut = asyncio.get_running_loop().create_future()
        entry = (lambda m: m.get_type() == mtype and (pred is None or pred(m)), fut)
        self._waiters.append(entry)
        try:
            return await asyncio.wait_for(fut, timeout)
        finally:
            self._waiters.remove(entry)

    async def command(
        self,
        cmd: int,
        *params: float,
        timeout: float = 1.0,
        target=(1, 1),
    ):
        """COMMAND_LONG `cmd` (params padded to 7); its COMMAND_ACK, or TimeoutError."""
        p = list(params) + [0.0] * (7 - len(params))
        waiter = asyncio.ensure_future(self.wait("COMMAND_ACK", lambda m: m.command == cmd, timeout))
        await asyncio.sleep(0)
        self.send(M.MAVLink_command_long_message(target[0], target[1], cmd, 0, *p))
        return await waiter

    def start_heartbeat(self) -> None:
        """A 1 Hz GCS heartbeat until `stop()`."""

        async def beat():
            while True:
                self.send(M.MAVLink_heartbeat_message(M.MAV_TYPE_GCS, M.MAV_AUTOPILOT_INVALID, 0, 0, 4, 3))
                await asyncio.sleep(1.0)

        self._hb_task = asyncio.ensure_future(beat())

    def stop(self) -> None:
        if self._hb_task is not None:
            self._hb_task.cancel()

    def count(self, mtype: str, t0: float = -math.inf, t1: float = math.inf) -> int:
        """How many `mtype` messages arrived in loop time [t0, t1)."""
        return sum(1 for t, m in self.log if m.get_type() == mtype and t0 <= t < t1)

    def types(self, t0: float = -math.inf) -> set[str]:
        return {m.get_type() for t, m in self.log if t >= t0}

    def sptln(
        self,
        type_mask: int,
        pos=(0.0, 0.0, 0.0),
        vel=(0.0, 0.0, 0.0),
        yaw=0.0,
        frame=1,
        target=(1, 1),
    ) -> None:
        """One SET_POSITION_TARGET_LOCAL_NED."""
        self.send(
            M.MAVLink_set_position_target_local_ned_message(
                0, target[0], target[1], frame, type_mask, *pos, *vel, 0.0, 0.0, 0.0, yaw, 0.0
            )
        )


async def wait_armable(peer: GcsPeer, timeout: float = 60.0) -> None:
    """Until SYS_STATUS says the pre-arm checks pass (what MAVSDK's is_armable reads)."""
    await peer.wait("SYS_STATUS", lambda m: m.onboard_control_sensors_health & M.MAV_SYS_STATUS_PREARM_CHECK, timeout)


async def arm(peer: GcsPeer, timeout: float = 60.0) -> None:
    """Send arm until ACCEPTED (every 0.5 s), failing after `timeout` loop seconds."""
    loop = asyncio.get_running_loop()
    end = loop.time() + timeout
    while True:
        ack = await peer.command(M.MAV_CMD_COMPONENT_ARM_DISARM, 1)
        if ack.result == M.MAV_RESULT_ACCEPTED:
            return
        assert loop.time() < end, f"arming refused until timeout: {ack}"
        await asyncio.sleep(0.5)


def local_pos(peer: GcsPeer) -> tuple[float, float, float]:
    """The latest LOCAL_POSITION_NED (x, y, z)."""
    m = peer.latest["LOCAL_POSITION_NED"]
    return m.x, m.y, m.z
