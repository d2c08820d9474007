"""Protocol-review fixes in gcs.link: a serial device that hangs up, udpin with a second sender, loss estimates
across long gaps."""

from __future__ import annotations

import asyncio
import os
import resource

import pytest
from pymavlink.dialects.v20 import ardupilotmega as mavlink

from gcs.core import clock
from gcs.link.mavlink_link import MavlinkLink, SenderStats
from gcs.link.transport import SerialTransport, make_transport
from tests.support.io import open_pty, read_fd
from tests.support.mock import mock_link, session_on
from tests.support.ports import free_port


# ---- 4: serial hang-up ---------------------------------------------------------------------------------------------
async def test_serial_hangup_does_not_spin_and_reopens_when_the_device_is_back(tmp_path):
    master, name = open_pty()
    dev = tmp_path / "ttyAutopilot"  # a stable name (like /dev/serial/by-id/...) we can repoint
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

    tr._on_readable = counting  # what the transport registers with loop.add_reader
    await tr.open()
    master2 = None
    try:
        os.write(master, b"\xfdbefore")
        assert await asyncio.wait_for(got.get(), 2) == b"\xfdbefore"
        assert tr.connected

        os.close(master)  # the autopilot rebooted / the USB cable was pulled
        master = None
        cpu0 = resource.getrusage(resource.RUSAGE_SELF).ru_utime
        w0 = wakeups[0]
        await asyncio.sleep(0.4)
        n = wakeups[0] - w0
        cpu = resource.getrusage(resource.RUSAGE_SELF).ru_utime - cpu0
        assert n <= 3, n  # the reviewer measured ~150k callbacks in 0.5 s before the fix
        assert cpu < 0.2, cpu
        assert not tr.connected and getattr(tr, "hangups", 0) == 1
        tr.send(b"dropped while disconnected")  # must not raise

        await asyncio.sleep(0.6)  # reopen attempts on a path that is gone fail quietly
        assert not tr.connected

        master2, name2 = open_pty()  # the device is back (under a new pty name)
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
        assert await read_fd(master2, 60) == b"uplink" * 10
    finally:
        tr.close()
        for fd in (master, master2):
            if fd is not None:
                os.close(fd)


async def test_serial_close_stops_reopening(tmp_path):
    master, name = open_pty()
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

    def datagram_received(self, data: bytes, addr) -> None:
        self.msgs.extend(m for m in (self.rx.parse_buffer(data) or []) if m.get_type() != "BAD_DATA")


class _UdpSink:
    def __init__(self, tr: asyncio.DatagramTransport, addr: tuple[str, int]) -> None:
        self.tr, self.addr = tr, addr

    def write(self, buf: bytes) -> None:
        self.tr.sendto(bytes(buf), self.addr)


async def test_udpin_second_sender_does_not_steal_the_uplink():
    port = free_port()
    loop = asyncio.get_running_loop()
    peers = []
    try:
        async with session_on(f"udpin:127.0.0.1:{port}", heartbeat_period_s=0.1) as rig:
            link, session = rig.link, rig.session
            for _ in range(2):
                tr, proto = await loop.create_datagram_endpoint(_Peer, local_addr=("127.0.0.1", 0))
                peers.append((tr, proto))
            (vtr, vehicle), (itr, intruder) = peers
            vmav = mavlink.MAVLink(_UdpSink(vtr, ("127.0.0.1", port)), srcSystem=1, srcComponent=1)
            imav = mavlink.MAVLink(_UdpSink(itr, ("127.0.0.1", port)), srcSystem=255, srcComponent=190)

            async def beat(mav, hb, period_s):
                while True:
                    mav.send(hb)
                    await asyncio.sleep(period_s)

            rig.spawn(
                beat(
                    vmav,
                    vmav.heartbeat_encode(
                        mavlink.MAV_TYPE_QUADROTOR, mavlink.MAV_AUTOPILOT_PX4, 0, 0, mavlink.MAV_STATE_STANDBY
                    ),
                    0.2,
                )
            )
            await session.wait_heartbeat(2.0)
            # a second GCS (QGC/MAVProxy) starts sending to the same port, more often than the vehicle
            rig.spawn(
                beat(
                    imav,
                    imav.heartbeat_encode(
                        mavlink.MAV_TYPE_GCS, mavlink.MAV_AUTOPILOT_INVALID, 0, 0, mavlink.MAV_STATE_ACTIVE
                    ),
                    0.05,
                )
            )
            await asyncio.sleep(0.3)
            n_vehicle = len(vehicle.msgs)
            await asyncio.sleep(1.0)
            got_vehicle = len(vehicle.msgs) - n_vehicle
            got_intruder = len(intruder.msgs)
            stats = link.senders.get((255, 190))
            return_value = (
                got_vehicle,
                got_intruder,
                stats.received if stats else 0,
                getattr(link.transport, "other_peer_datagrams", 0),
            )
    finally:
        for tr, _ in peers:
            tr.close()
    got_vehicle, got_intruder, intruder_parsed, other = return_value
    assert got_vehicle >= 8  # our 10 Hz heartbeat (and requests) keep reaching the vehicle
    assert got_intruder == 0  # nothing of ours went to the second sender
    assert intruder_parsed >= 15 and other >= 15  # its traffic is still parsed, and counted


# ---- 7: loss estimates across long gaps, duplicates apart -----------------------------------------------------------
def _feed(stats, frames):
    for seq, t in frames:
        stats.update(seq % 256, t)


def test_a_3_s_outage_at_100_hz_counts_about_300_lost_frames():
    s = SenderStats()
    frames = [(n, n * 0.01) for n in range(1000)]  # 10 s at 100 Hz ...
    frames = [f for f in frames if not 400 <= f[0] < 700]  # ... with 3 s (300 frames) lost
    _feed(s, frames)
    assert s.received == 700
    assert 280 <= s.lost <= 320, s.lost  # seq alone says 44 (300 mod 256)
    assert s.loss == pytest.approx(0.3, abs=0.02)


def test_exactly_256_frames_lost_is_not_zero_loss():
    s = SenderStats()
    frames = [(n, n * 0.01) for n in range(600) if not 200 <= n < 456]  # 2.56 s, seq gap 0 mod 256
    _feed(s, frames)
    assert 240 <= s.lost <= 272, s.lost


def test_duplicates_are_counted_apart_and_a_restart_is_followed():
    s = SenderStats()
    t = 0.0
    for n in range(50):
        s.update(n, t)
        if n % 5 == 0:
            s.update(n, t + 0.001)  # the same frame again via a second radio
        if n % 7 == 0 and n:
            s.update(n - 1, t + 0.002)  # a late copy of the one before
        t += 0.02
    assert s.lost == 0 and s.received == 50 and s.duplicates == 10 + 7
    for n in range(20):  # the sender rebooted: seq restarts at 0
        s.update(n, t)
        t += 0.02
    assert s.lost == 0 and s.received == 70 and s.duplicates == 17


def test_link_loss_of_the_mock_through_a_3_s_outage():
    async def main():
        async with mock_link("px4", seed=8, boot_to_armable_s=0.2) as (gcs_end, vehicle):
            link = MavlinkLink(gcs_end)
            await link.open()
            task = asyncio.create_task(link.run())
            try:
                await asyncio.sleep(5.0)
                sent0 = vehicle.endpoint.links[0].mav.total_packets_sent
                rx0 = link.senders[(1, 1)].received
                vehicle.outage(3.0)
                await asyncio.sleep(8.0)
                sent = vehicle.endpoint.links[0].mav.total_packets_sent - sent0
                rx = link.senders[(1, 1)].received - rx0
                return sent, rx, link.senders[(1, 1)]
            finally:
                task.cancel()
                link.close()

    sent, rx, stats = clock.run(main(), float("inf"))
    true_lost = sent - rx
    assert true_lost > 256  # a gap that seq numbers alone cannot measure
    assert stats.lost == pytest.approx(true_lost, rel=0.1), (stats.lost, true_lost)


def test_a_late_or_duplicate_heartbeat_is_not_handed_on():
    """Found by the chaos soak: a HEARTBEAT from before a mode change, delivered late (reordered), was read as the
    vehicle leaving OFFBOARD, a false takeover. Late and duplicate copies are counted, not handed on; a sender
    that restarts its seq is followed from its third frame."""

    async def main():
        from gcs.core.loopback import loopback_pair

        gcs_end, vehicle_end = loopback_pair()
        link = MavlinkLink(gcs_end)
        await link.open()
        seen: list[tuple[int, int]] = []
        link.add_handler(lambda m: seen.append((m.get_seq(), m.custom_mode)) if m.get_type() == "HEARTBEAT" else None)
        task = asyncio.create_task(link.run())

        class _Sink:
            def write(self, buf: bytes) -> None:
                vehicle_end.send(bytes(buf))

        px4 = mavlink.MAVLink(_Sink(), srcSystem=1, srcComponent=1)

        def heartbeat(seq: int, custom_mode: int) -> bytes:
            px4.seq = seq
            msg = mavlink.MAVLink_heartbeat_message(2, 12, 0x9D, custom_mode, 4, 3)
            return msg.pack(px4)

        frames = [
            heartbeat(10, 0x3040000),
            heartbeat(12, 0x6000000),
            heartbeat(11, 0x3040000),
            heartbeat(12, 0x6000000),
        ]
        for f in frames:  # LOITER, OFFBOARD, the LOITER one late, the OFFBOARD one again
            vehicle_end.send(f)
            await asyncio.sleep(0.01)
        for seq in range(3):  # the autopilot rebooted: seq from 0 again
            vehicle_end.send(heartbeat(seq, 0x3040000))
            await asyncio.sleep(0.01)
        task.cancel()
        await asyncio.gather(task, return_exceptions=True)
        link.close()
        return seen, link.late_frames

    seen, late = clock.run(main(), float("inf"))
    assert seen[:2] == [(10, 0x3040000), (12, 0x6000000)]
    assert seen[2:] == [(2, 0x3040000)] and late == 4  # the late and the duplicate copy; the restart's first two
