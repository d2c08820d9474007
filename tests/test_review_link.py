"""Protocol-review fixes in gcs.link: a serial device that hangs up, udpin with a second sender, loss estimates
across long gaps."""
from __future__ import annotations

import asyncio
import os
import resource

from pymavlink.dialects.v20 import ardupilotmega as mavlink

from gcs.link.transport import SerialTransport, make_transport


def _pty() -> tuple[int, str]:
    master, slave = os.openpty()
    os.set_blocking(master, False)
    name = os.ttyname(slave)
    os.close(slave)          # only the transport holds the device side
    return master, name


async def _read_all(fd: int, want: int, timeout_s: float = 2.0) -> bytes:
    data = b""
    loop = asyncio.get_running_loop()
    end = loop.time() + timeout_s
    while len(data) < want and loop.time() < end:
        try:
            data += os.read(fd, 4096)
        except BlockingIOError:
            await asyncio.sleep(0.01)
    return data


# ---- 4: serial hang-up ---------------------------------------------------------------------------------------------
async def test_serial_hangup_does_not_spin_and_reopens_when_the_device_is_back(tmp_path):
    master, name = _pty()
    dev = tmp_path / "ttyAutopilot"          # a stable name (like /dev/serial/by-id/...) we can repoint
    dev.symlink_to(name)
    tr = make_transport(f"{dev},115200")
    assert isinstance(tr, SerialTransport)
    got: asyncio.Queue[bytes] = asyncio.Queue()
    tr.set_receiver(got.put_nowait)
    wakeups = [0]
    on_readable = tr._on_readable

    def counting() -> None:
        wakeups[0] += 1
        on_readable()
    tr._on_readable = counting               # what the transport registers with loop.add_reader
    await tr.open()
    master2 = None
    try:
        os.write(master, b"\xfdbefore")
        assert await asyncio.wait_for(got.get(), 2) == b"\xfdbefore"
        assert tr.connected

        os.close(master)                     # the autopilot rebooted / the USB cable was pulled
        master = None
        cpu0 = resource.getrusage(resource.RUSAGE_SELF).ru_utime
        w0 = wakeups[0]
        await asyncio.sleep(0.4)
        n = wakeups[0] - w0
        cpu = resource.getrusage(resource.RUSAGE_SELF).ru_utime - cpu0
        assert n <= 3, n                      # the reviewer measured ~150k callbacks in 0.5 s before the fix
        assert cpu < 0.2, cpu
        assert not tr.connected and getattr(tr, "hangups", 0) == 1
        tr.send(b"dropped while disconnected")   # must not raise

        await asyncio.sleep(0.6)              # reopen attempts on a path that is gone fail quietly
        assert not tr.connected

        master2, name2 = _pty()               # the device is back (under a new pty name)
        dev.unlink()
        dev.symlink_to(name2)
        loop = asyncio.get_running_loop()
        end = loop.time() + 3.0
        while not tr.connected and loop.time() < end:
            await asyncio.sleep(0.05)
        assert tr.connected and tr.reopens == 1
        os.write(master2, b"\xfdafter")
        assert await asyncio.wait_for(got.get(), 2) == b"\xfdafter"
        tr.send(b"uplink" * 10)
        assert await _read_all(master2, 60) == b"uplink" * 10
    finally:
        tr.close()
        for fd in (master, master2):
            if fd is not None:
                os.close(fd)


async def test_serial_close_stops_reopening(tmp_path):
    master, name = _pty()
    dev = tmp_path / "tty"
    dev.symlink_to(name)
    tr = make_transport(f"{dev},57600")
    await tr.open()
    os.close(master)
    await asyncio.sleep(0.1)
    assert not tr.connected
    tr.close()
    task = tr._reopen_task
    await asyncio.sleep(0.05)
    assert task is not None and task.done()


# ---- 6: udpin replies to the vehicle, not to whoever sent last ------------------------------------------------------
class _Peer(asyncio.DatagramProtocol):
    def __init__(self) -> None:
        self.rx = mavlink.MAVLink(None)
        self.rx.robust_parsing = True
        self.msgs: list = []

    def datagram_received(self, data: bytes, addr) -> None:  # type: ignore[no-untyped-def]
        self.msgs.extend(m for m in (self.rx.parse_buffer(data) or []) if m.get_type() != "BAD_DATA")


class _UdpSink:
    def __init__(self, tr: asyncio.DatagramTransport, addr: tuple[str, int]) -> None:
        self.tr, self.addr = tr, addr

    def write(self, buf: bytes) -> None:
        self.tr.sendto(bytes(buf), self.addr)


async def test_udpin_second_sender_does_not_steal_the_uplink():
    from gcs.link.mavlink_link import MavlinkLink
    from gcs.session import VehicleSession
    from tests.conftest import free_port

    port = free_port()
    link = MavlinkLink(f"udpin:127.0.0.1:{port}", heartbeat_period_s=0.1)
    session = VehicleSession(link)
    await link.open()
    loop = asyncio.get_running_loop()
    tasks = [asyncio.create_task(link.run()), asyncio.create_task(session.run())]
    peers = []
    try:
        for _ in range(2):
            tr, proto = await loop.create_datagram_endpoint(_Peer, local_addr=("127.0.0.1", 0))
            peers.append((tr, proto))
        (vtr, vehicle), (itr, intruder) = peers
        vmav = mavlink.MAVLink(_UdpSink(vtr, ("127.0.0.1", port)), srcSystem=1, srcComponent=1)
        imav = mavlink.MAVLink(_UdpSink(itr, ("127.0.0.1", port)), srcSystem=255, srcComponent=190)

        async def beat(mav, hb, period_s):  # type: ignore[no-untyped-def]
            while True:
                mav.send(hb)
                await asyncio.sleep(period_s)
        tasks.append(asyncio.create_task(beat(vmav, vmav.heartbeat_encode(
            mavlink.MAV_TYPE_QUADROTOR, mavlink.MAV_AUTOPILOT_PX4, 0, 0, mavlink.MAV_STATE_STANDBY), 0.2)))
        await session.wait_heartbeat(2.0)
        # a second GCS (QGC/MAVProxy) starts sending to the same port, more often than the vehicle
        tasks.append(asyncio.create_task(beat(imav, imav.heartbeat_encode(
            mavlink.MAV_TYPE_GCS, mavlink.MAV_AUTOPILOT_INVALID, 0, 0, mavlink.MAV_STATE_ACTIVE), 0.05)))
        await asyncio.sleep(0.3)
        n_vehicle = len(vehicle.msgs)
        await asyncio.sleep(1.0)
        got_vehicle = len(vehicle.msgs) - n_vehicle
        got_intruder = len(intruder.msgs)
        stats = link.senders.get((255, 190))
        return_value = (got_vehicle, got_intruder, stats.received if stats else 0,
                        getattr(link.transport, "other_peer_datagrams", 0))
    finally:
        for t in tasks:
            t.cancel()
        await asyncio.gather(*tasks, return_exceptions=True)
        session.close()
        link.close()
        for tr, _ in peers:
            tr.close()
    got_vehicle, got_intruder, intruder_parsed, other = return_value
    assert got_vehicle >= 8            # our 10 Hz heartbeat (and requests) keep reaching the vehicle
    assert got_intruder == 0           # nothing of ours went to the second sender
    assert intruder_parsed >= 15 and other >= 15     # its traffic is still parsed, and counted
