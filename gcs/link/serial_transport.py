"""The serial transport: a USB/UART autopilot, a telemetry radio or a pty (SITL, tests) as a byte stream on the loop.

Owns: opening the port through pyserial (8N1 raw at the endpoint's baud, any baud the driver takes: Linux sets
non-standard rates with BOTHER, macOS with IOSSIOSPEED, Windows with SetCommState; `COM5`, `/dev/cu.*`,
`/dev/ttyUSB0`; an exclusive lock on POSIX so a second program cannot silently share the radio), a baud the
port refuses as one `UserError` line naming the port and the baud (never a silent fallback to 57 600), moving
the bytes without blocking the loop, a bounded output buffer, and hang-up handling (close the dead port,
reopen it every `retry_s` until it is back: a USB autopilot rebooting, a radio unplugged and plugged in).
Two ways to move the bytes, chosen per loop: where the loop can watch a file descriptor (POSIX selector loops,
the virtual-time loop) `loop.add_reader`/`add_writer` on the port's descriptor, no threads; elsewhere (the
Windows proactor loop, or `io="thread"`) one reader and one writer thread at the edge that hand data in with
`loop.call_soon_threadsafe` and never touch anything else.
Must not: parse URLs (`gcs.link.urls`) or MAVLink, block the loop, or read a clock.
"""

from __future__ import annotations

import asyncio
import contextlib
import errno
import logging
import os
import queue
import sys
import threading
from typing import Any

import serial  # at import, not on the loop: importing pyserial reads a dozen files (~50 ms on a loaded machine)

from gcs.core.errors import UserError
from gcs.link.transport_base import TransportBase
from gcs.link.urls import Endpoint

log = logging.getLogger(__name__)

_HANGUP_ERRNOS = (errno.EIO, errno.ENXIO, errno.ENODEV, errno.EBADF)
OUT_LIMIT_B = 64 * 1024  # bytes waiting for the port beyond which new frames are dropped (a port not draining)
THREAD_READ_TIMEOUT_S = 0.1  # the reader thread's read timeout: how soon it sees close()


class BaudError(Exception):
    """The port exists but refused the baud rate (the driver or the chip cannot do it)."""


def open_port(device: str, baud: int, *, read_timeout_s: float | None = 0.0) -> Any:
    """A configured `serial.Serial` (8N1, no flow control, exclusive on POSIX). Raises `BaudError` when the
    port refuses `baud`, OSError (pyserial's SerialException is one) when it cannot be opened."""
    try:
        return serial.Serial(
            port=device,
            baudrate=baud,
            bytesize=serial.EIGHTBITS,
            parity=serial.PARITY_NONE,
            stopbits=serial.STOPBITS_ONE,
            timeout=read_timeout_s,
            write_timeout=None if read_timeout_s else 0,
            xonxoff=False,
            rtscts=False,
            dsrdtr=False,
            exclusive=None if sys.platform == "win32" else True,  # Windows ports are exclusive already
        )
    except (ValueError, OverflowError) as exc:
        # pyserial: "Invalid baud rate", "Failed to set custom baud rate (N): ..." (Linux BOTHER / macOS
        # IOSSIOSPEED refused), "Cannot configure port ... SetCommState" (Windows); OverflowError: beyond termios
        raise BaudError(str(exc)) from None


class SerialTransport(TransportBase):
    """A serial port opened through pyserial, driven by `loop.add_reader` or, where the loop has none, threads.

    A hang-up (USB autopilot rebooted or unplugged, pty whose other side closed: reads return b'' or fail
    with EIO/ENXIO/ENODEV) closes the port and reopens it every `retry_s` until it is back, as TcpTransport
    reconnects; `connected` is False meanwhile. Only the first open failing is a UserError.
    `io`: "auto" (descriptor watching where the loop supports it, else threads) or "thread".
    """

    def __init__(self, endpoint: Endpoint, retry_s: float = 0.5, io: str = "auto") -> None:
        super().__init__()
        if io not in ("auto", "thread"):
            raise ValueError(f"io must be auto or thread, got {io!r}")
        self.endpoint = endpoint
        self.description = str(endpoint)
        self.retry_s = retry_s
        self.io = io
        self._port: Any = None  # serial.Serial while open
        self._fd: int | None = None  # its descriptor in the add_reader mode
        self._threads: _PortThreads | None = None  # the thread mode
        self._out = bytearray()
        self._writing = False
        self._closed = False
        self._reopen_task: asyncio.Task[None] | None = None
        self.hangups = 0
        self.reopens = 0

    def _uses_threads(self, loop: asyncio.AbstractEventLoop) -> bool:
        if self.io == "thread":
            return True
        return sys.platform == "win32" or not isinstance(loop, asyncio.SelectorEventLoop)

    async def open(self) -> None:
        ep = self.endpoint
        try:
            self._attach(self._open())
        except BaudError as exc:
            raise UserError(
                f"--connect {self.description}: {ep.device} does not support {ep.baud} baud ({exc})"
            ) from None
        except OSError as exc:
            raise UserError(f"--connect {self.description}: cannot open {ep.device}: {_why(exc)}") from None

    def _open(self) -> Any:
        loop = asyncio.get_running_loop()
        timeout = THREAD_READ_TIMEOUT_S if self._uses_threads(loop) else 0.0
        return open_port(self.endpoint.device, self.endpoint.baud, read_timeout_s=timeout)

    def _attach(self, port: Any) -> None:
        loop = asyncio.get_running_loop()
        self._port = port
        if self._uses_threads(loop):
            self._threads = _PortThreads(port, loop, self._deliver, self._hangup, self.description)
            return
        self._fd = port.fileno()
        loop.add_reader(self._fd, self._on_readable)

    @property
    def connected(self) -> bool:
        return self._port is not None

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
        """Close the dead port (a reader on it would spin the loop) and keep reopening it."""
        if self._port is None:
            return
        self.hangups += 1
        log.warning("serial %s hung up (%s); reopening every %g s", self.description, why, self.retry_s)
        self._detach()
        self._out.clear()
        if not self._closed and (self._reopen_task is None or self._reopen_task.done()):
            self._reopen_task = asyncio.get_running_loop().create_task(
                self._reopen(), name=f"serial reopen {self.description}"
            )

    async def _reopen(self) -> None:
        while not self._closed and self._port is None:
            await asyncio.sleep(self.retry_s)
            if self._closed:
                return
            try:
                port = self._open()
            except (OSError, BaudError) as exc:
                log.debug("serial reopen %s: %s", self.description, exc)
                continue
            except Exception:  # never let the reopen loop die silently (it is not in a TaskGroup)
                log.exception("serial %s: unexpected error on reopen", self.description)
                continue
            self.reopens += 1
            log.info("serial %s reopened", self.description)
            self._attach(port)

    def send(self, data: bytes) -> None:
        if self._port is None:
            return
        self.bytes_sent += len(data)
        if self._threads is not None:
            self._threads.write(data)
            return
        if len(self._out) > OUT_LIMIT_B:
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
        port, self._port = self._port, None
        if port is None:
            return
        if self._threads is not None:
            threads, self._threads = self._threads, None
            threads.stop()  # the reader thread closes the port once both threads are out of it
            return
        fd, self._fd = self._fd, None
        if fd is not None:
            with contextlib.suppress(Exception):
                loop = asyncio.get_running_loop()
                loop.remove_reader(fd)
                if self._writing:
                    loop.remove_writer(fd)
        self._writing = False
        with contextlib.suppress(OSError):
            port.close()

    def close(self) -> None:
        self._closed = True
        if self._reopen_task is not None:
            self._reopen_task.cancel()
        self._detach()


class _PortThreads:
    """The thread mode's edge: a reader thread (blocking reads with a short timeout) and a writer thread (a
    queue, blocking writes). Data and hang-ups go to the loop with `call_soon_threadsafe`; nothing else is
    shared. `stop()` (from the loop) ends both; the reader closes the port when the writer is out of it."""

    def __init__(self, port: Any, loop: asyncio.AbstractEventLoop, on_data, on_hangup, name: str) -> None:
        self.port = port
        self.loop = loop
        self.on_data = on_data
        self.on_hangup = on_hangup
        self._stop = threading.Event()
        self._queue: queue.SimpleQueue[bytes | None] = queue.SimpleQueue()
        self._pending = 0  # bytes queued, not yet written (read and written under the GIL only: an estimate)
        self.writer = threading.Thread(target=self._write_loop, name=f"serial write {name}", daemon=True)
        self.reader = threading.Thread(target=self._read_loop, name=f"serial read {name}", daemon=True)
        self.writer.start()
        self.reader.start()

    def write(self, data: bytes) -> None:
        if self._pending > OUT_LIMIT_B:
            return
        self._pending += len(data)
        self._queue.put(bytes(data))

    def stop(self) -> None:
        self._stop.set()
        self._queue.put(None)
        for cancel in ("cancel_read", "cancel_write"):
            with contextlib.suppress(Exception):
                getattr(self.port, cancel)()

    def _post(self, callback, *args: object) -> None:
        with contextlib.suppress(RuntimeError):  # the loop is closed: nobody is listening any more
            self.loop.call_soon_threadsafe(callback, *args)

    def _read_loop(self) -> None:
        try:
            while not self._stop.is_set():
                try:
                    data = self.port.read(max(1, self.port.in_waiting))
                except (OSError, TypeError, AttributeError) as exc:  # pyserial: SerialException, or a closed port
                    if not self._stop.is_set():
                        self._post(self.on_hangup, str(exc) or type(exc).__name__)
                    return
                if data and not self._stop.is_set():
                    self._post(self.on_data, bytes(data))
        finally:
            self._stop.set()
            self._queue.put(None)
            self.writer.join()
            with contextlib.suppress(Exception):
                self.port.close()

    def _write_loop(self) -> None:
        while not self._stop.is_set():
            data = self._queue.get()
            if data is None:
                return
            self._pending -= len(data)
            try:
                self.port.write(data)
            except Exception as exc:  # noqa: BLE001 - any write failure is a hang-up for the reader to report
                log.debug("serial write: %s", exc)
                return


def _why(exc: OSError) -> str:
    """pyserial's 'could not open port X: [Errno 2] No such file or directory: X' → 'No such file or directory'."""
    text = str(exc)
    if "exclusively lock" in text:
        return "it is in use by another program (QGroundControl, MAVProxy? share the link with fly --out)"
    return os.strerror(exc.errno) if isinstance(exc.errno, int) and exc.errno > 0 else text
