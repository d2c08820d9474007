"""Byte transports for MAVLink on asyncio: UDP in/out, TCP client, serial (incl. pty), in-process loopback.

Owns: parsing connection URLs (pymavlink style `udpin:H:P`, `udpout:H:P`, `tcp:H:P`, `DEVICE,BAUD`; MAVSDK style
`udpin://H:P`, `udpout://H:P`, `tcp://H:P`, `tcpout://H:P`, `serial://DEV:BAUD`) and moving datagrams/bytes.
Every transport has `await open()`, a non-blocking `send(data)`, `set_receiver(cb)` (called on the loop with raw
bytes) and `close()`. Must not: parse MAVLink, block the loop, or read a clock.
"""

from __future__ import annotations

import asyncio
import contextlib
import errno
import logging
import os
import re
from collections.abc import Callable
from dataclasses import dataclass
from typing import TYPE_CHECKING, Any, Protocol

from gcs.core.errors import UserError

if TYPE_CHECKING:
    from gcs.core.loopback import LoopbackEnd

log = logging.getLogger(__name__)

Receiver = Callable[[bytes], None]

_BAUDS = (
    1200,
    2400,
    4800,
    9600,
    19200,
    38400,
    57600,
    115200,
    230400,
    460800,
    500000,
    921600,
    1000000,
    1500000,
    2000000,
    3000000,
)


class Transport(Protocol):
    """What the MAVLink codec needs from a link."""

    description: str
    bytes_sent: int
    bytes_received: int

    async def open(self) -> None: ...
    def send(self, data: bytes) -> None: ...
    def set_receiver(self, callback: Receiver | None) -> None: ...
    def close(self) -> None: ...
    @property
    def connected(self) -> bool: ...


@dataclass(frozen=True, slots=True)
class Endpoint:
    """A parsed connection URL: kind is udpin | udpout | tcp | tcpin | serial."""

    kind: str
    host: str = ""
    port: int = 0
    device: str = ""
    baud: int = 0

    def __str__(self) -> str:
        if self.kind == "serial":
            return f"{self.device},{self.baud}"
        return f"{self.kind}:{self.host}:{self.port}"


def parse_url(url: str) -> Endpoint:
    """Parse a connection URL (both styles); raises UserError naming the problem."""
    text = url.strip()
    if not text:
        raise UserError("--connect: empty connection URL")
    m = re.fullmatch(r"(udpin|udpout|udp|tcp|tcpout|tcpin|serial)://(.*)", text)
    if m:
        scheme, rest = m.groups()
        if scheme == "serial":
            dev, sep, baud = rest.rpartition(":")
            if not sep:
                dev, baud = rest, "57600"
            return Endpoint("serial", device=dev, baud=_baud(baud, url))
        kind = {"udp": "udpin", "tcpout": "tcp"}.get(scheme, scheme)
        host, port = _host_port(rest, url, default_host="0.0.0.0" if kind in ("udpin", "tcpin") else "127.0.0.1")
        return Endpoint(kind, host=host, port=port)
    m = re.fullmatch(r"(udpin|udpout|udp|tcp|tcpin):(.*)", text)
    if m:
        scheme, rest = m.groups()
        kind = {"udp": "udpin"}.get(scheme, scheme)
        host, port = _host_port(rest, url, default_host="0.0.0.0" if kind in ("udpin", "tcpin") else "127.0.0.1")
        return Endpoint(kind, host=host, port=port)
    if "," in text:
        dev, _, baud = text.rpartition(",")
        return Endpoint("serial", device=dev, baud=_baud(baud, url))
    if text.startswith("/dev/") or text.upper().startswith("COM"):
        return Endpoint("serial", device=text, baud=57600)
    raise UserError(
        f"--connect {url!r}: unknown connection URL (expected udpin:H:P, udpout:H:P, tcp:H:P, "
        f"DEVICE,BAUD, udpin://H:P, tcp://H:P or serial://DEV:BAUD)"
    )


def _host_port(rest: str, url: str, default_host: str) -> tuple[str, int]:
    host, sep, port = rest.rpartition(":")
    if not sep:
        raise UserError(f"--connect {url!r}: missing :PORT")
    try:
        p = int(port)
    except ValueError:
        raise UserError(f"--connect {url!r}: port {port!r} is not a number") from None
    if not 0 < p < 65536:
        raise UserError(f"--connect {url!r}: port {p} out of range 1..65535")
    return host or default_host, p


def _baud(text: str, url: str) -> int:
    try:
        baud = int(text)
    except ValueError:
        raise UserError(f"--connect {url!r}: baud rate {text!r} is not a number") from None
    if baud not in _BAUDS:
        raise UserError(f"--connect {url!r}: unsupported baud rate {baud}")
    return baud


class _Base:
    description = ""

    def __init__(self) -> None:
        self._receiver: Receiver | None = None
        self.bytes_sent = 0
        self.bytes_received = 0

    def set_receiver(self, callback: Receiver | None) -> None:
        self._receiver = callback

    def _deliver(self, data: bytes) -> None:
        self.bytes_received += len(data)
        if self._receiver is not None:
            self._receiver(data)


class _Datagram(asyncio.DatagramProtocol):
    def __init__(self, owner: UdpTransport) -> None:
        self.owner = owner

    def datagram_received(self, data: bytes, addr: tuple[str | Any, int]) -> None:
        self.owner._on_datagram(data, addr)

    def error_received(self, exc: Exception) -> None:
        # ICMP port unreachable while the peer is not up yet: normal for udpout before the vehicle starts.
        log.debug("udp error: %s", exc)


class UdpTransport(_Base):
    """`udpin` binds and answers whoever sent last until told which peer is the vehicle; `udpout` sends to a
    fixed address from an ephemeral port.

    udpin pinning: while delivering a datagram, `pin_current_source()` makes its sender the only reply address
    (the session calls it, through `MavlinkLink.pin_sender`, on every HEARTBEAT of its vehicle, so the pin
    follows the vehicle if its address changes). Datagrams from other peers (a second GCS, a tool) are still
    delivered, and counted in `other_peer_datagrams`, but never redirect the uplink.
    """

    def __init__(self, endpoint: Endpoint) -> None:
        super().__init__()
        self.endpoint = endpoint
        self.description = str(endpoint)
        self._tr: asyncio.DatagramTransport | None = None
        self._remote: tuple[str, int] | None = (endpoint.host, endpoint.port) if endpoint.kind == "udpout" else None
        self._pinned = False
        self._rx_addr: tuple[str, int] | None = None  # sender of the datagram being delivered
        self.peers: dict[tuple[str, int], int] = {}  # udpin: datagrams per sender address
        self.other_peer_datagrams = 0

    async def open(self) -> None:
        loop = asyncio.get_running_loop()
        try:
            if self.endpoint.kind == "udpin":
                self._tr, _ = await loop.create_datagram_endpoint(
                    lambda: _Datagram(self), local_addr=(self.endpoint.host, self.endpoint.port)
                )
            else:
                self._tr, _ = await loop.create_datagram_endpoint(
                    lambda: _Datagram(self), remote_addr=(self.endpoint.host, self.endpoint.port)
                )
        except OSError as exc:
            raise UserError(f"--connect {self.description}: cannot open UDP socket: {exc.strerror or exc}") from None

    @property
    def connected(self) -> bool:
        return self._tr is not None and self._remote is not None

    def _on_datagram(self, data: bytes, addr: tuple[Any, ...]) -> None:
        addr = (addr[0], addr[1])
        if self.endpoint.kind == "udpin":
            self.peers[addr] = self.peers.get(addr, 0) + 1
            if not self._pinned:
                self._remote = addr
            elif addr != self._remote:
                self.other_peer_datagrams += 1
        self._rx_addr = addr
        try:
            self._deliver(data)
        finally:
            self._rx_addr = None

    def pin_current_source(self) -> None:
        """udpin: reply only to the sender of the datagram being delivered (call from the receiver)."""
        addr = self._rx_addr
        if self.endpoint.kind != "udpin" or addr is None or (self._pinned and addr == self._remote):
            return
        if self._pinned:
            was = self._remote
            assert was is not None  # set whenever _pinned is
            log.warning("udp %s: the vehicle now talks from %s:%d (was %s:%d)", self.description, *addr, *was)
        else:
            log.info("udp %s: vehicle at %s:%d", self.description, *addr)
        self._remote, self._pinned = addr, True

    def send(self, data: bytes) -> None:
        if self._tr is None or self._remote is None or self._tr.is_closing():
            return  # udpin cannot talk first; nothing to do until the vehicle has spoken
        self.bytes_sent += len(data)
        if self.endpoint.kind == "udpout":
            self._tr.sendto(data)
        else:
            self._tr.sendto(data, self._remote)

    def close(self) -> None:
        if self._tr is not None:
            self._tr.close()


class _Stream(asyncio.Protocol):
    def __init__(self, owner: TcpTransport) -> None:
        self.owner = owner

    def data_received(self, data: bytes) -> None:
        self.owner._deliver(data)

    def connection_lost(self, exc: Exception | None) -> None:
        self.owner._on_lost()


class TcpTransport(_Base):
    """TCP client that keeps reconnecting (ArduPilot SITL's tcp:5760 accepts one client at a time)."""

    def __init__(self, endpoint: Endpoint, retry_s: float = 0.5) -> None:
        super().__init__()
        self.endpoint = endpoint
        self.description = str(endpoint)
        self.retry_s = retry_s
        self._tr: asyncio.Transport | None = None
        self._task: asyncio.Task[None] | None = None
        self._closed = False
        self._lost = asyncio.Event()

    async def open(self) -> None:
        self._task = asyncio.get_running_loop().create_task(self._keep_connected(), name=f"tcp {self.description}")

    async def _keep_connected(self) -> None:
        loop = asyncio.get_running_loop()
        while not self._closed:
            try:
                self._lost.clear()
                self._tr, _ = await loop.create_connection(
                    lambda: _Stream(self), self.endpoint.host, self.endpoint.port
                )
                log.info("tcp connected to %s", self.description)
                await self._lost.wait()
                self._tr = None
            except OSError as exc:
                log.debug("tcp connect %s: %s", self.description, exc)
            except Exception:  # never let the reconnect loop die silently (it is not in a TaskGroup)
                log.exception("tcp %s: unexpected error; reconnecting", self.description)
                self._tr = None
            if not self._closed:
                await asyncio.sleep(self.retry_s)

    def _on_lost(self) -> None:
        self._tr = None
        self._lost.set()

    @property
    def connected(self) -> bool:
        return self._tr is not None

    def send(self, data: bytes) -> None:
        tr = self._tr
        if tr is None or tr.is_closing():
            return
        if tr.get_write_buffer_size() > 64 * 1024:
            return  # peer not reading: drop rather than grow without bound
        self.bytes_sent += len(data)
        tr.write(data)

    def close(self) -> None:
        self._closed = True
        if self._tr is not None:
            self._tr.close()
        if self._task is not None:
            self._task.cancel()


_HANGUP_ERRNOS = (errno.EIO, errno.ENXIO, errno.ENODEV, errno.EBADF)


class SerialTransport(_Base):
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


class LoopbackTransport(_Base):
    """Adapts a `gcs.core.loopback.LoopbackEnd` (in-process flights, any loop incl. virtual time)."""

    def __init__(self, end: LoopbackEnd) -> None:
        super().__init__()
        self.end = end
        self.description = f"loopback:{getattr(end, 'name', 'end')}"

    async def open(self) -> None:
        self.end.set_receiver(self._deliver)

    @property
    def connected(self) -> bool:
        return not self.end.closed

    def send(self, data: bytes) -> None:
        self.bytes_sent += len(data)
        self.end.send(data)

    def close(self) -> None:
        self.end.set_receiver(None)


def make_transport(target: str | Endpoint | LoopbackEnd) -> Transport:
    """A transport for a URL string, an `Endpoint`, or a loopback end (anything with send/set_receiver)."""
    if hasattr(target, "send") and hasattr(target, "set_receiver") and not isinstance(target, (str, Endpoint)):
        return LoopbackTransport(target)
    ep = target if isinstance(target, Endpoint) else parse_url(str(target))
    if ep.kind in ("udpin", "udpout"):
        return UdpTransport(ep)
    if ep.kind == "tcp":
        return TcpTransport(ep)
    if ep.kind == "serial":
        return SerialTransport(ep)
    raise UserError(
        f"--connect {ep}: {ep.kind} (server) connections are not supported by the GCS; "
        f"use tcp:HOST:PORT to connect to the vehicle"
    )
