"""Reading what a child process or an adapter produces, with a deadline (never blocking a test forever)."""

from __future__ import annotations

import asyncio
import os
import select
import subprocess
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
