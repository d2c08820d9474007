"""The serial transport: a USB/UART autopilot or a pty (SITL, tests) as a non-blocking byte stream on the loop.

Owns: opening the device raw (termios 8N1 at the endpoint's baud, no echo, non-canonical; a non-tty such as a
FIFO is used as it is), reading and writing through `loop.add_reader`/`add_writer` (no threads) with a bounded
output buffer, and hang-up handling (close the dead device, reopen it every `retry_s` until it is back).
Must not: parse URLs (`gcs.link.urls`) or MAVLink, block the loop, or read a clock.
"""

from __future__ import annotations

import asyncio
import contextlib
import errno
import logging
import os

from gcs.core.errors import UserError
from gcs.link.transport_base import TransportBase
from gcs.link.urls import Endpoint

log = logging.getLogger(__name__)

_HANGUP_ERRNOS = (errno.EIO, errno.ENXIO, errno.ENODEV, errno.EBADF)


class SerialTransport(TransportBase):
    """A serial device or pty opened non-blocking and driven by `loop.add_reader` (no threads).

    A hang-up (USB autopilot rebooted or unplugged, pty whose other side closed: reads return b'' or fail
    with EIO/ENXIO/ENODEV) closes the device and reopens it every `retry_s` until it is back, as TcpTransport
    reconnects; `connected` is False meanwhile. Only the first open failing is a UserError.
    """

    def __init__(self, endpoint: Endpoint, retry_s: float = 0.5) -> None:
        super().__init__()
        self.endpoint = endpoint
        self.description = str(endpoint)
        self.retry_s = retry_s
        self._fd: int | None = None
        self._out = bytearray()
        self._writing = False
        self._closed = False
        self._reopen_task: asyncio.Task[None] | None = None
        self.hangups = 0
        self.reopens = 0

    def _open_fd(self) -> int:
        import termios

        fd = os.open(self.endpoint.device, os.O_RDWR | os.O_NOCTTY | os.O_NONBLOCK)
        try:
            attrs = termios.tcgetattr(fd)
            attrs[0] = 0  # iflag: raw
            attrs[1] = 0  # oflag
            attrs[2] = termios.CS8 | termios.CREAD | termios.CLOCAL
            attrs[3] = 0  # lflag: no echo, non-canonical
            speed = getattr(termios, f"B{self.endpoint.baud}", termios.B57600)
            attrs[4] = attrs[5] = speed
            attrs[6][termios.VMIN] = 0
            attrs[6][termios.VTIME] = 0
            termios.tcsetattr(fd, termios.TCSANOW, attrs)
        except termios.error:
            pass  # not a tty (e.g. a FIFO in tests): raw bytes still flow
        return fd

    async def open(self) -> None:
        try:
            fd = self._open_fd()
        except OSError as exc:
            raise UserError(
                f"--connect {self.description}: cannot open {self.endpoint.device}: {exc.strerror}"
            ) from None
        self._attach(fd)

    def _attach(self, fd: int) -> None:
        self._fd = fd
        asyncio.get_running_loop().add_reader(fd, self._on_readable)

    @property
    def connected(self) -> bool:
        return self._fd is not None

    def _on_readable(self) -> None:
        if self._fd is None:
            return
        try:
            data = os.read(self._fd, 4096)
        except (BlockingIOError, InterruptedError):
            return
        except OSError as exc:
            if exc.errno in _HANGUP_ERRNOS:
                self._hangup(exc.strerror or str(exc))
                return
            raise
        if not data:  # readable but nothing to read: end of file, the device is gone
            self._hangup("end of file")
            return
        self._deliver(data)

    def _hangup(self, why: str) -> None:
        """Close the dead device (a reader on it would spin the loop) and keep reopening it."""
        self.hangups += 1
        log.warning("serial %s hung up (%s); reopening every %g s", self.description, why, self.retry_s)
        self._detach()
        self._out.clear()
        if not self._closed and (self._reopen_task is None or self._reopen_task.done()):
            self._reopen_task = asyncio.get_running_loop().create_task(
                self._reopen(), name=f"serial reopen {self.description}"
            )

    async def _reopen(self) -> None:
        while not self._closed and self._fd is None:
            await asyncio.sleep(self.retry_s)
            if self._closed:
                return
            try:
                fd = self._open_fd()
            except OSError as exc:
                log.debug("serial reopen %s: %s", self.description, exc.strerror or exc)
                continue
            except Exception:  # never let the reopen loop die silently (it is not in a TaskGroup)
                log.exception("serial %s: unexpected error on reopen", self.description)
                continue
            self.reopens += 1
            log.info("serial %s reopened", self.description)
            self._attach(fd)

    def send(self, data: bytes) -> None:
        if self._fd is None:
            return
        self.bytes_sent += len(data)
        if len(self._out) > 64 * 1024:
            return
        self._out += data
        self._flush()

    def _flush(self) -> None:
        if self._fd is None:
            return
        while self._out:
            try:
                n = os.write(self._fd, self._out)
            except BlockingIOError:
                n = 0
            except OSError as exc:
                if exc.errno in _HANGUP_ERRNOS:
                    self._hangup(exc.strerror or str(exc))
                    return
                log.warning("serial write %s: %s", self.description, exc)
                self._out.clear()
                n = 0
            if n == 0:
                break
            del self._out[:n]
        loop = asyncio.get_running_loop()
        if self._out and not self._writing:
            loop.add_writer(self._fd, self._flush)
            self._writing = True
        elif not self._out and self._writing:
            loop.remove_writer(self._fd)
            self._writing = False

    def _detach(self) -> None:
        if self._fd is None:
            return
        fd, self._fd = self._fd, None
        with contextlib.suppress(Exception):
            loop = asyncio.get_running_loop()
            loop.remove_reader(fd)
            if self._writing:
                loop.remove_writer(fd)
        self._writing = False
        with contextlib.suppress(OSError):
            os.close(fd)

    def close(self) -> None:
        self._closed = True
        if self._reopen_task is not None:
            self._reopen_task.cancel()
        self._detach()
