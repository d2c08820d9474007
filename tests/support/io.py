"""Reading what a child process or an adapter produces, with a deadline (never blocking a test forever)."""

from __future__ import annotations

import asyncio
import os
import select
import subprocess
import threading
import time
from typing import Any


def read_pty(fd: int, proc: subprocess.Popen, timeout_s: float) -> bytes:
    """Everything `proc` writes to the pty master `fd` until it closes the pty, exits, or `timeout_s` passes."""
    out = bytearray()
    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline:
        ready, _, _ = select.select([fd], [], [], 0.1)
        if ready:
            try:
                chunk = os.read(fd, 65536)
            except OSError:  # EIO: the child closed the pty
                break
            if not chunk:
                break
            out += chunk
        elif proc.poll() is not None:
            break
    return bytes(out)


async def collect(adapter: Any, n: int, timeout_s: float) -> list[Any]:
    """The first `n` commands of an opened BCI adapter (TimeoutError if they do not come within `timeout_s`)."""
    out: list[Any] = []

    async def go() -> None:
        async for cmd in adapter.commands():
            out.append(cmd)
            if len(out) >= n:
                return

    async with asyncio.timeout(timeout_s):
        await go()
    return out


class PtyCable:
    """Two pty pairs joined master-to-master by a relay thread: a null-modem cable between two serial ports
    (`paths`: the two device names). `close()` ends the relay and closes every descriptor."""

    def __init__(self) -> None:
        import termios
        import tty

        self.m1, self.s1 = os.openpty()
        self.m2, self.s2 = os.openpty()
        self.paths = (os.ttyname(self.s1), os.ttyname(self.s2))
        for fd in (self.s1, self.s2):
            tty.setraw(fd, termios.TCSANOW)
        self.relayed = 0  # bytes carried (both ways)
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._relay, daemon=True)
        self._thread.start()

    def _relay(self) -> None:
        peer = {self.m1: self.m2, self.m2: self.m1}
        while not self._stop.is_set():
            ready, _, _ = select.select([self.m1, self.m2], [], [], 0.05)
            for fd in ready:
                try:
                    data = os.read(fd, 4096)
                except OSError:
                    continue
                if data:
                    os.write(peer[fd], data)
                    self.relayed += len(data)

    def close(self) -> None:
        self._stop.set()
        self._thread.join(2)
        for fd in (self.m1, self.s1, self.m2, self.s2):
            try:
                os.close(fd)
            except OSError:
                pass

    def __enter__(self) -> PtyCable:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()


def open_pty() -> tuple[int, str]:
    """A pty pair: (the non-blocking master fd the test reads and writes, the device name a transport opens)."""
    master, slave = os.openpty()
    os.set_blocking(master, False)
    name = os.ttyname(slave)
    os.close(slave)  # only the transport holds the device side
    return master, name


async def read_fd(fd: int, want: int, timeout_s: float = 2.0) -> bytes:
    """Up to `want` bytes from the non-blocking `fd`, polling on the loop until `timeout_s` of loop time."""
    data = b""
    loop = asyncio.get_running_loop()
    end = loop.time() + timeout_s
    while len(data) < want and loop.time() < end:
        try:
            data += os.read(fd, 4096)
        except BlockingIOError:
            await asyncio.sleep(0.01)
    return data
