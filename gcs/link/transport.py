"""Byte transports for MAVLink on asyncio: UDP in/out, TCP client, in-process loopback, and `make_transport`.

Owns: `make_transport` (a connection URL, an `Endpoint` or a loopback end → the transport for it; URLs are parsed
by `gcs.link.urls`, serial devices and ptys are `gcs.link.serial_transport`), UDP (udpin peer pinning, udpout, a
receive buffer that outlasts a held-up loop),
the reconnecting TCP client, the TCP server (`fly --out tcpin:`, for programs that connect to us) and the
loopback adapter, each implementing `gcs.link.transport_base.Transport`.
Must not: parse MAVLink, block the loop, or read a clock.
"""

from __future__ import annotations

import asyncio
import contextlib
import logging
import socket
from typing import TYPE_CHECKING, Any

from gcs.core.errors import UserError
from gcs.link.serial_transport import SerialTransport
from gcs.link.transport_base import Transport, TransportBase
from gcs.link.urls import Endpoint, parse_url

if TYPE_CHECKING:
    from gcs.core.loopback import LoopbackEnd

__all__ = [
    "Endpoint",
    "LoopbackTransport",
    "SerialTransport",
    "TcpServerTransport",
    "TcpTransport",
    "Transport",
    "UdpTransport",
    "make_transport",
    "parse_url",
]

log = logging.getLogger(__name__)

UDP_RCVBUF_B = 4 << 20  # asked-for UDP receive buffer (bytes)


class _Datagram(asyncio.DatagramProtocol):
    def __init__(self, owner: UdpTransport) -> None:
        self.owner = owner

    def datagram_received(self, data: bytes, addr: tuple[str | Any, int]) -> None:
        self.owner._on_datagram(data, addr)

    def error_received(self, exc: Exception) -> None:
        # ICMP port unreachable while the peer is not up yet: normal for udpout before the vehicle starts.
        log.debug("udp error: %s", exc)


class UdpTransport(TransportBase):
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
        sock = self._tr.get_extra_info("socket")
        if sock is not None:
            # the default (~200 KB, a few hundred small datagrams: a tenth of a second of a 10x SITL) overflows
            # whenever the loop is held up for a moment on a busy machine, and the datagrams are lost; a larger
            # buffer absorbs the stall like a TCP stream's does (the kernel caps it at net.core.rmem_max)
            with contextlib.suppress(OSError):
                sock.setsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF, UDP_RCVBUF_B)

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


class TcpTransport(TransportBase):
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


class _ServedStream(asyncio.Protocol):
    def __init__(self, owner: TcpServerTransport) -> None:
        self.owner = owner
        self.transport: asyncio.Transport | None = None

    def connection_made(self, transport: asyncio.BaseTransport) -> None:
        self.transport = transport  # type: ignore[assignment]  # a stream server's transports are Transports
        self.owner.clients.add(self)
        log.info("tcp %s: client %s connected", self.owner.description, transport.get_extra_info("peername"))

    def data_received(self, data: bytes) -> None:
        self.owner._deliver(data)

    def connection_lost(self, exc: Exception | None) -> None:
        self.owner.clients.discard(self)


class TcpServerTransport(TransportBase):
    """`tcpin:H:P`: a TCP server for programs that connect to us (a QGroundControl TCP link to `fly --out`);
    every connected client gets every frame, and what any client sends is received. Not for the vehicle link:
    the GCS connects to the vehicle (`vehicle_url` refuses tcpin)."""

    def __init__(self, endpoint: Endpoint) -> None:
        super().__init__()
        self.endpoint = endpoint
        self.description = str(endpoint)
        self.clients: set[_ServedStream] = set()
        self._server: asyncio.Server | None = None

    async def open(self) -> None:
        loop = asyncio.get_running_loop()
        try:
            self._server = await loop.create_server(
                lambda: _ServedStream(self), self.endpoint.host, self.endpoint.port, reuse_address=True
            )
        except OSError as exc:
            raise UserError(f"--connect {self.description}: cannot listen: {exc.strerror or exc}") from None

    @property
    def connected(self) -> bool:
        return bool(self.clients)

    def send(self, data: bytes) -> None:
        for client in list(self.clients):
            tr = client.transport
            if tr is None or tr.is_closing() or tr.get_write_buffer_size() > 64 * 1024:
                continue  # a client that stops reading loses frames rather than growing our buffer
            self.bytes_sent += len(data)
            tr.write(data)

    def close(self) -> None:
        for client in list(self.clients):
            if client.transport is not None:
                client.transport.close()
        if self._server is not None:
            self._server.close()


class LoopbackTransport(TransportBase):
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


def make_transport(target: str | Endpoint | LoopbackEnd, *, serve: bool = False) -> Transport:
    """A transport for a URL string, an `Endpoint`, or a loopback end (anything with send/set_receiver).
    `serve`: a `tcpin` URL is a TCP server (`fly --out`); without it, refused (the GCS connects to vehicles)."""
    if hasattr(target, "send") and hasattr(target, "set_receiver") and not isinstance(target, (str, Endpoint)):
        return LoopbackTransport(target)
    ep = target if isinstance(target, Endpoint) else parse_url(str(target))
    if ep.kind in ("udpin", "udpout"):
        return UdpTransport(ep)
    if ep.kind == "tcp":
        return TcpTransport(ep)
    if ep.kind == "serial":
        return SerialTransport(ep)
    if ep.kind == "tcpin" and serve:
        return TcpServerTransport(ep)
    raise UserError(
        f"--connect {ep}: {ep.kind} (server) connections are not supported by the GCS; "
        f"use tcp:HOST:PORT to connect to the vehicle"
    )
