"""gcs.link.serial_transport over real ptys: pyserial opens them at any baud, a baud the port refuses is one line
naming the port and the baud, a port another program holds is one line, and the thread mode (the Windows
proactor loop's path, forced here) carries bytes both ways and survives a hang-up like the descriptor mode."""

from __future__ import annotations

import asyncio
import os

import pytest

from gcs.core.errors import UserError
from gcs.link.serial_transport import SerialTransport
from gcs.link.transport import make_transport
from gcs.link.urls import parse_url
from tests.support.io import open_pty, read_fd


async def _received(got: asyncio.Queue[bytes], want: int, timeout_s: float = 2.0) -> bytes:
    """What the transport handed in until `want` bytes (a read may split a write)."""
    data = b""
    async with asyncio.timeout(timeout_s):
        while len(data) < want:
            data += await got.get()
    return data


def _termios_speed(name: str) -> int:
    """The speed the pty was left at, read back with pyserial's own ioctl (TCGETS2 on Linux: any rate)."""
    import array
    import fcntl

    tcgets2 = 0x802C542A
    buf = array.array("i", [0] * 64)
    fd = os.open(name, os.O_RDWR | os.O_NOCTTY | os.O_NONBLOCK)
    try:
        fcntl.ioctl(fd, tcgets2, buf)
    finally:
        os.close(fd)
    return buf[10]  # c_ospeed (struct termios2: 4 flags, c_line + 19 c_cc padded = 36 B, then c_ispeed, c_ospeed)


@pytest.mark.parametrize("baud", [115200, 921600, 250000])
async def test_any_baud_the_port_takes_is_set_on_it(baud):
    master, name = open_pty()
    tr = make_transport(f"{name},{baud}")
    await tr.open()
    try:
        # the port runs at the asked-for rate, not a fallback: 250000 is no termios Bxxx constant
        assert _termios_speed(name) == baud
        got: asyncio.Queue[bytes] = asyncio.Queue()
        tr.set_receiver(got.put_nowait)
        os.write(master, b"\xfdpong")
        assert await _received(got, 5) == b"\xfdpong"
    finally:
        tr.close()
        os.close(master)


async def test_a_baud_the_port_refuses_is_one_line_naming_the_port_and_the_baud():
    master, name = open_pty()
    try:
        tr = make_transport(f"{name},4294967296")  # parses (any positive rate); termios cannot hold it
        with pytest.raises(UserError) as err:
            await tr.open()
        msg = str(err.value)
        assert "\n" not in msg and name in msg and "does not support 4294967296 baud" in msg, msg
        assert not tr.connected
    finally:
        os.close(master)


async def test_a_driver_refusing_a_rate_is_the_same_one_line(monkeypatch):
    """What pyserial raises when the driver answers EINVAL to a custom rate (a CP210x asked for 12345)."""
    import serial

    def refuse(*args, **kw):
        raise ValueError(f"Failed to set custom baud rate ({kw['baudrate']}): [Errno 22] Invalid argument")

    master, name = open_pty()
    monkeypatch.setattr(serial, "Serial", refuse)
    try:
        with pytest.raises(UserError, match=rf"^--connect {name},12345: {name} does not support 12345 baud \(Failed"):
            await make_transport(f"{name},12345").open()
    finally:
        os.close(master)


async def test_a_port_another_program_holds_is_refused_in_one_line():
    master, name = open_pty()
    first = make_transport(f"{name},57600")
    await first.open()
    try:
        with pytest.raises(UserError, match="in use by another program") as err:
            await make_transport(f"{name},57600").open()
        assert "\n" not in str(err.value)
    finally:
        first.close()
        os.close(master)


async def test_thread_mode_carries_bytes_both_ways_and_reopens_after_a_hangup(tmp_path):
    master, name = open_pty()
    dev = tmp_path / "ttyRadio"  # a stable name (like /dev/serial/by-id/...) we can repoint
    dev.symlink_to(name)
    tr = SerialTransport(parse_url(f"{dev},921600"), retry_s=0.2, io="thread")
    got: asyncio.Queue[bytes] = asyncio.Queue()
    tr.set_receiver(got.put_nowait)
    await tr.open()
    master2 = None
    try:
        assert tr._threads is not None and tr._fd is None  # no descriptor watching: the threads move the bytes
        os.write(master, b"\xfdbefore")
        assert await _received(got, 7) == b"\xfdbefore"
        tr.send(b"uplink" * 50)
        assert await read_fd(master, 300) == b"uplink" * 50

        os.close(master)  # the radio was unplugged
        master = None
        loop = asyncio.get_running_loop()
        end = loop.time() + 3.0
        while tr.connected and loop.time() < end:
            await asyncio.sleep(0.02)
        assert not tr.connected and tr.hangups == 1
        tr.send(b"dropped while disconnected")  # must not raise

        master2, name2 = open_pty()  # plugged back in (under a new pty name)
        dev.unlink()
        dev.symlink_to(name2)
        end = loop.time() + 3.0
        while not tr.connected and loop.time() < end:
            await asyncio.sleep(0.02)
        assert tr.connected and tr.reopens == 1
        os.write(master2, b"\xfdafter")
        assert await _received(got, 6) == b"\xfdafter"
        tr.send(b"again" * 10)
        assert await read_fd(master2, 50) == b"again" * 10
    finally:
        threads = tr._threads
        tr.close()
        if threads is not None:  # both edge threads end by themselves once closed
            end = asyncio.get_running_loop().time() + 2.0
            while (threads.reader.is_alive() or threads.writer.is_alive()) and asyncio.get_running_loop().time() < end:
                await asyncio.sleep(0.02)
            assert not threads.reader.is_alive() and not threads.writer.is_alive()
        for fd in (master, master2):
            if fd is not None:
                os.close(fd)
