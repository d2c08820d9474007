"""gcs.link.transport + gcs.link.mavlink_link: URL parsing, UDP/TCP/pty transports, heartbeat, loss, tlog."""

from __future__ import annotations

import asyncio
import os
import socket
import struct
import subprocess
import sys
from pathlib import Path

import pytest
from pymavlink.dialects.v20 import ardupilotmega as mavlink

from gcs.core import clock
from gcs.core.errors import UserError
from gcs.link.mavlink_link import MavlinkLink, SenderStats
from gcs.link.transport import Endpoint, SerialTransport, TcpTransport, UdpTransport, make_transport, parse_url
from tests.support.fakes import fake_link
from tests.support.ports import free_port

VENV_BIN = Path(sys.executable).parent


@pytest.mark.parametrize(
    "url,expected",
    [
        ("udpin:0.0.0.0:14540", Endpoint("udpin", "0.0.0.0", 14540)),
        ("udpin::14540", Endpoint("udpin", "0.0.0.0", 14540)),
        ("udp:127.0.0.1:14550", Endpoint("udpin", "127.0.0.1", 14550)),
        ("udpout:127.0.0.1:14580", Endpoint("udpout", "127.0.0.1", 14580)),
        ("tcp:127.0.0.1:5760", Endpoint("tcp", "127.0.0.1", 5760)),
        ("udpin://0.0.0.0:14540", Endpoint("udpin", "0.0.0.0", 14540)),
        ("udpin://:14540", Endpoint("udpin", "0.0.0.0", 14540)),
        ("udpout://10.0.0.2:14550", Endpoint("udpout", "10.0.0.2", 14550)),
        ("tcp://127.0.0.1:5760", Endpoint("tcp", "127.0.0.1", 5760)),
        ("tcpout://127.0.0.1:5762", Endpoint("tcp", "127.0.0.1", 5762)),
        ("serial:///dev/ttyUSB0:57600", Endpoint("serial", device="/dev/ttyUSB0", baud=57600)),
        ("/dev/ttyACM0,115200", Endpoint("serial", device="/dev/ttyACM0", baud=115200)),
        ("/dev/ttyUSB1", Endpoint("serial", device="/dev/ttyUSB1", baud=57600)),
        # any baud parses (the port decides when it opens); Windows and macOS device names
        ("/dev/ttyUSB0,921600", Endpoint("serial", device="/dev/ttyUSB0", baud=921600)),
        ("/dev/ttyAMA0,250000", Endpoint("serial", device="/dev/ttyAMA0", baud=250000)),
        ("COM5", Endpoint("serial", device="COM5", baud=57600)),
        ("COM5,115200", Endpoint("serial", device="COM5", baud=115200)),
        ("serial://COM5:921600", Endpoint("serial", device="COM5", baud=921600)),
        ("\\\\.\\COM12,57600", Endpoint("serial", device="\\\\.\\COM12", baud=57600)),
        ("/dev/cu.usbserial-D30A2B3C", Endpoint("serial", device="/dev/cu.usbserial-D30A2B3C", baud=57600)),
        ("/dev/cu.usbmodem14101,115200", Endpoint("serial", device="/dev/cu.usbmodem14101", baud=115200)),
        ("serial:///dev/cu.usbmodem01:57600", Endpoint("serial", device="/dev/cu.usbmodem01", baud=57600)),
    ],
)
def test_parse_url_accepts_both_styles(url, expected):
    assert parse_url(url) == expected


@pytest.mark.parametrize(
    "url,fragment",
    [
        ("", "empty"),
        ("udpin:0.0.0.0", "PORT"),
        ("tcp:host:notaport", "not a number"),
        ("udpout:h:70000", "range"),
        ("/dev/ttyUSB0,fast", "baud rate 'fast' is not a number"),
        ("/dev/ttyUSB0,0", "must be positive"),
        (",57600", "no serial device"),
        ("COMPASS", "unknown"),
        ("http://x:1", "unknown"),
        ("foo", "unknown"),
    ],
)
def test_parse_url_rejects_with_one_line(url, fragment):
    with pytest.raises(UserError, match=fragment) as info:
        parse_url(url)
    assert "\n" not in str(info.value)


async def test_udp_out_to_in_both_ways():
    port = free_port()
    server = UdpTransport(parse_url(f"udpin:127.0.0.1:{port}"))
    client = UdpTransport(parse_url(f"udpout:127.0.0.1:{port}"))
    got_s, got_c = asyncio.Queue(), asyncio.Queue()
    server.set_receiver(got_s.put_nowait)
    client.set_receiver(got_c.put_nowait)
    await server.open()
    await client.open()
    try:
        server.send(b"dropped: udpin cannot talk first")
        client.send(b"hello")
        assert await asyncio.wait_for(got_s.get(), 2) == b"hello"
        server.send(b"back")  # answers the last sender
        assert await asyncio.wait_for(got_c.get(), 2) == b"back"
        assert server.bytes_sent == 4 and client.bytes_received == 4
    finally:
        server.close()
        client.close()


async def test_udp_in_loses_nothing_while_the_loop_is_held_up():
    """A busy machine holds the GCS's loop for a moment while a 10x SITL keeps sending: the datagrams wait in
    the socket (receive buffer raised from the ~200 KB default, which holds a few hundred small datagrams)
    instead of being dropped. Here 3000 MAVLink-sized datagrams (the default buffer holds 256) arrive while the
    loop is not reading. The kernel caps the buffer at net.core.rmem_max: where that is below what we ask, the
    socket must have the cap (and the burst is what the cap holds)."""
    import socket
    from pathlib import Path

    from gcs.link.transport import UDP_RCVBUF_B

    rmem_max = Path("/proc/sys/net/core/rmem_max")
    cap = int(rmem_max.read_text()) if rmem_max.exists() else UDP_RCVBUF_B
    port = free_port()
    server = UdpTransport(parse_url(f"udpin:127.0.0.1:{port}"))
    got: list[bytes] = []
    server.set_receiver(got.append)
    await server.open()
    sock = server._tr.get_extra_info("socket")  # type: ignore[union-attr]  # open() made it
    assert sock.getsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF) >= min(UDP_RCVBUF_B, cap)  # Linux doubles it
    n = 3000 if cap >= UDP_RCVBUF_B else 200
    sender = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    try:
        for i in range(n):  # all sent from this one callback: the loop reads none of them meanwhile
            sender.sendto(i.to_bytes(2, "big") + bytes(98), ("127.0.0.1", port))
        for _ in range(500):
            if len(got) == n:
                break
            await asyncio.sleep(0.01)
        assert len(got) == n and int.from_bytes(got[-1][:2], "big") == n - 1
    finally:
        sender.close()
        server.close()


async def test_tcp_client_reconnects_after_the_server_restarts():
    port = free_port(socket.SOCK_STREAM)
    received = asyncio.Queue()

    async def handle(reader, writer):
        writer.write(b"hi")
        await writer.drain()
        received.put_nowait(await reader.read(100))
        writer.close()

    server = await asyncio.start_server(handle, "127.0.0.1", port)
    client = TcpTransport(parse_url(f"tcp:127.0.0.1:{port}"), retry_s=0.05)
    got = asyncio.Queue()
    client.set_receiver(got.put_nowait)
    await client.open()
    try:
        assert await asyncio.wait_for(got.get(), 2) == b"hi"
        client.send(b"one")
        assert await asyncio.wait_for(received.get(), 2) == b"one"
        # the server closed that connection: the client must come back by itself
        assert await asyncio.wait_for(got.get(), 2) == b"hi"
        client.send(b"two")
        assert await asyncio.wait_for(received.get(), 2) == b"two"
    finally:
        client.close()
        server.close()
        await server.wait_closed()


async def test_serial_transport_carries_bytes_both_ways_over_a_pty():
    master, slave = os.openpty()
    os.set_blocking(master, False)
    name = os.ttyname(slave)
    tr = make_transport(f"{name},115200")
    assert isinstance(tr, SerialTransport)
    got = asyncio.Queue()
    tr.set_receiver(got.put_nowait)
    await tr.open()
    try:
        os.write(master, b"\xfdabc")
        assert await asyncio.wait_for(got.get(), 2) == b"\xfdabc"
        tr.send(b"xyz" * 100)
        data = b""
        for _ in range(100):
            try:
                data += os.read(master, 4096)
            except BlockingIOError:
                pass
            if len(data) >= 300:
                break
            await asyncio.sleep(0.01)
        assert data == b"xyz" * 100
    finally:
        tr.close()
        os.close(master)
        os.close(slave)


def test_serial_open_failure_is_a_user_error():
    async def main():
        await make_transport("/dev/does-not-exist-xyz,57600").open()

    with pytest.raises(UserError, match="cannot open"):
        asyncio.run(main())


def test_sequence_gaps_count_as_lost_across_the_wrap_and_a_late_frame_does_not():
    s = SenderStats()
    for seq in [250, 251, 252, 255, 0, 1, 5]:  # lost 253, 254, 2, 3, 4 (wrap included)
        s.update(seq)
    assert (s.received, s.lost) == (7, 5)
    assert s.loss == pytest.approx(5 / 12)
    s.update(4)  # a duplicate/reordered frame is not counted as 255 lost
    assert s.lost == 5


def test_heartbeat_carries_our_ids_loss_is_estimated_and_the_tlog_has_both_directions(tmp_path):
    tlog = tmp_path / "flight.tlog"

    async def main():
        async with fake_link() as (gcs_end, vehicle):
            gcs_end.peer.loss = 0.25  # vehicle -> GCS direction
            link = MavlinkLink(gcs_end, sysid=200, compid=191, tlog=tlog)
            await link.open()
            task = asyncio.create_task(link.run())
            await asyncio.sleep(30.0)
            task.cancel()
            link.close()
            return link, vehicle

    link, vehicle = clock.run(main(), speedup=float("inf"))
    hbs = vehicle.of_type("HEARTBEAT")
    assert 29 <= len(hbs) <= 32  # 1 Hz over 30 s of virtual time
    hb = hbs[0]
    assert (hb.type, hb.autopilot) == (mavlink.MAV_TYPE_GCS, mavlink.MAV_AUTOPILOT_INVALID)
    assert (hb.get_srcSystem(), hb.get_srcComponent()) == (200, 191)
    assert 0.18 < link.loss_of(1, 1) < 0.32
    # tlog: 8-byte big-endian µs stamp + frame, both directions, monotonic stamps
    data = tlog.read_bytes()
    stamps, sources, i = [], set(), 0
    parser = mavlink.MAVLink(None)
    while i < len(data):
        (stamp,) = struct.unpack(">Q", data[i : i + 8])
        length = data[i + 9]
        frame = data[i + 8 : i + 8 + 12 + length + (13 if data[i + 10] & 1 else 0)]
        (msg,) = parser.parse_buffer(frame)
        stamps.append(stamp)
        sources.add(msg.get_srcSystem())
        i += 8 + len(frame)
    assert sources == {1, 200}
    assert stamps == sorted(stamps) and 29e6 < stamps[-1] - stamps[0] < 31e6


def test_tlog_opens_with_mavlogdump(tmp_path):
    tlog = tmp_path / "t.tlog"

    async def main():
        async with fake_link() as (gcs_end, _vehicle):
            link = MavlinkLink(gcs_end, tlog=tlog)
            await link.open()
            task = asyncio.create_task(link.run())
            await asyncio.sleep(3.0)
            # flushed within a second, before close
            assert tlog.stat().st_size > 0
            task.cancel()
            link.close()

    clock.run(main(), speedup=float("inf"))
    out = subprocess.run(
        [str(VENV_BIN / "mavlogdump.py"), "--types", "HEARTBEAT", str(tlog)], capture_output=True, text=True, timeout=60
    )
    assert out.returncode == 0, out.stderr
    lines = [ln for ln in out.stdout.splitlines() if "HEARTBEAT" in ln]
    assert any("MAV_TYPE_GCS" in ln or "type : 6" in ln for ln in lines)
    assert any("MAV_TYPE_QUADROTOR" in ln or "type : 2" in ln for ln in lines)
