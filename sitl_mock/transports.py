"""Server-side byte transports for the mock autopilot, named like pymavlink connection strings.

Owns: opening `udpout:H:P`, `udpin:H:P`, `tcpin:H:P`, serial `DEVICE,BAUD` and the in-memory loopback end as
non-blocking asyncio transports, plus the link faults every one of them can inject (per-direction loss,
latency, outages, and for the chaos soak jitter, reordered and duplicated frames and loss bursts, each counted
in `fault_counts`). Must not: parse or build MAVLink (the endpoint does), block the loop, or read a clock other
than the running loop's.

Every transport delivers `(data, source)` to one receiver callback. `source` identifies the byte stream the data
belongs to (a TCP client, a UDP peer) so the endpoint can keep one MAVLink parser per stream. `send(data)` goes
to every connected peer (the last UDP sender, every TCP client).

Names: this is the vehicle (server) side and shares no code with `gcs.link`, so its names say so —
`VehicleTransport` and its `Vehicle*Transport` subclasses, `parse_vehicle_url` — and never read as the ground
station's `gcs.link.transport_base.Transport`, `gcs.link.urls.parse_url` or `gcs.link`'s Loopback/Serial transports.
"""

from __future__ import annotations

import asyncio
import ipaddress
import os
import socket
from collections import Counter
from collections.abc import Callable
from dataclasses import dataclass
from typing import Any, cast

import numpy as np

from gcs.core.endpoint import Endpoint
from gcs.core.errors import UserError
from gcs.core.loopback import LoopbackEnd

Receiver = Callable[[bytes, object], None]

_BAUDS = (9600, 19200, 38400, 57600, 115200, 230400, 460800, 500000, 921600, 1000000, 1500000, 2000000)


@dataclass(frozen=True, slots=True)
class LinkFaults:
    """Faults applied by a transport. Probabilities are per send()/receive chunk; latency in loop seconds.

    Both directions alike: `jitter_s` adds a uniform 0..jitter_s delay per frame (frames closer together than
    that overtake each other); `reorder` holds a frame back by `reorder_delay_s` so the ones after it arrive
    first; `duplicate` delivers a frame twice; `burst` starts a run of `burst_frames` lost frames (a fade),
    on top of the independent `loss_*`. All zero: no random draw is made for them (seeded runs unchanged)."""

    loss_tx: float = 0.0
    loss_rx: float = 0.0
    latency_tx_s: float = 0.0
    latency_rx_s: float = 0.0
    jitter_s: float = 0.0
    reorder: float = 0.0
    reorder_delay_s: float = 0.05
    duplicate: float = 0.0
    burst: float = 0.0
    burst_frames: int = 20


class TransportSpec(Endpoint):
    """A parsed `--mavlink` URL: kind is udpout | udpin | tcpin | serial (the vehicle's side)."""

    __slots__ = ()


def parse_vehicle_url(url: str) -> TransportSpec:
    """Parse a pymavlink-style connection string; raises UserError naming the bad part."""
    text = url.strip()
    for kind in ("udpout", "udpin", "tcpin", "udp", "tcp"):
        if text.startswith(kind + ":"):
            rest = text[len(kind) + 1 :]
            if kind == "udp":
                kind = "udpin"  # pymavlink: udp: == udpin:
            if kind == "tcp":
                raise UserError(f"--mavlink {url!r}: the mock is a server, use tcpin:HOST:PORT")
            host, sep, port_s = rest.rpartition(":")
            if not sep or not host:
                raise UserError(f"--mavlink {url!r}: expected {kind}:HOST:PORT")
            try:
                port = int(port_s)
            except ValueError:
                raise UserError(f"--mavlink {url!r}: port {port_s!r} is not a number") from None
            if not 0 <= port <= 65535 or (port == 0 and kind == "udpout"):
                raise UserError(f"--mavlink {url!r}: port {port} out of range")
            if host == "localhost":
                host = "127.0.0.1"
            try:
                ipaddress.ip_address(host)
            except ValueError:
                raise UserError(f"--mavlink {url!r}: {host!r} is not an IP address") from None
            return TransportSpec(kind, host=host, port=port)
    if "," in text or text.startswith("/dev/"):
        device, _, baud_s = text.partition(",")
        baud_s = baud_s.strip() or "115200"
        try:
            baud = int(baud_s)
        except ValueError:
            raise UserError(f"--mavlink {url!r}: baud {baud_s!r} is not a number") from None
        if baud not in _BAUDS:
            raise UserError(f"--mavlink {url!r}: unsupported baud {baud} (one of {', '.join(map(str, _BAUDS))})")
        if not device:
            raise UserError(f"--mavlink {url!r}: expected DEVICE,BAUD")
        return TransportSpec("serial", device=device, baud=baud)
    raise UserError(f"--mavlink {url!r}: expected udpout:H:P, udpin:H:P, tcpin:H:P or DEVICE,BAUD")


class VehicleTransport:
    """Base: fault injection and receiver plumbing; subclasses implement `_send_now` and `start`/`close`."""

    kind = "base"
    #: whether a fresh listener counts as "someone is there" (PX4 streams at once on UDP, like SITL)
    datagram = False

    def __init__(self, faults: LinkFaults = LinkFaults(), rng: np.random.Generator | None = None) -> None:
        self.faults = faults
        self.rng = rng if rng is not None else np.random.default_rng(0)
        self.outage = False
        #: faults that happened: lost, burst_lost, reordered, duplicated (frames), per direction ("tx."/"rx.")
        self.fault_counts: Counter[str] = Counter()
        self._burst_left = {"tx": 0, "rx": 0}
        self._receiver: Receiver | None = None
        self.bytes_sent = 0
        self.bytes_received = 0
        self.closed = False

    # -- wiring ------------------------------------------------------------------------------------
    def set_receiver(self, receiver: Receiver | None) -> None:
        self._receiver = receiver

    async def start(self) -> None:
        """Open sockets/devices (raises UserError if the address is unusable)."""

    def close(self) -> None:
        self.closed = True

    def describe(self) -> str:
        return self.kind

    @property
    def has_peer(self) -> bool:
        return True

    # -- data path ---------------------------------------------------------------------------------
    def send(self, data: bytes) -> None:
        """Send one chunk (one MAVLink frame) to the peer(s), subject to loss/latency/outage. Never blocks."""
        if self.closed or self.outage:
            return
        f = self.faults
        if f.loss_tx and self.rng.random() < f.loss_tx:
            self.fault_counts["tx.lost"] += 1
            return
        self._pass("tx", f.latency_tx_s, self._send_if_open, data)

    def _pass(self, way: str, latency_s: float, deliver: Callable[..., None], data: bytes, *args: object) -> None:
        """Deliver `data` (now or after `latency_s`), through the soak's faults when any is set."""
        f = self.faults
        if f.burst or f.jitter_s or f.reorder or f.duplicate:
            if self._burst_left[way] > 0 or (f.burst and self.rng.random() < f.burst):
                self._burst_left[way] = (self._burst_left[way] or max(1, f.burst_frames)) - 1
                self.fault_counts[f"{way}.burst_lost"] += 1
                return
            copies = 1
            if f.duplicate and self.rng.random() < f.duplicate:
                copies = 2
                self.fault_counts[f"{way}.duplicated"] += 1
            for _ in range(copies):
                delay = latency_s
                if f.jitter_s:
                    delay += float(self.rng.uniform(0.0, f.jitter_s))
                if f.reorder and self.rng.random() < f.reorder:
                    delay += f.reorder_delay_s
                    self.fault_counts[f"{way}.reordered"] += 1
                asyncio.get_running_loop().call_later(delay, deliver, bytes(data), *args)
            return
        if latency_s > 0:
            asyncio.get_running_loop().call_later(latency_s, deliver, bytes(data), *args)
        else:
            deliver(data, *args)

    def _send_if_open(self, data: bytes) -> None:
        if not self.closed and not self.outage:
            self.bytes_sent += len(data)
            self._send_now(data)

    def _send_now(self, data: bytes) -> None:
        raise NotImplementedError

    def _received(self, data: bytes, source: object) -> None:
        if self.closed or self.outage or not data:
            return
        f = self.faults
        if f.loss_rx and self.rng.random() < f.loss_rx:
            self.fault_counts["rx.lost"] += 1
            return
        self._pass("rx", f.latency_rx_s, self._deliver, data, source)

    def _deliver(self, data: bytes, source: object) -> None:
        if self.closed or self.outage or self._receiver is None:
            return
        self.bytes_received += len(data)
        self._receiver(data, source)


class VehicleLoopbackTransport(VehicleTransport):
    """The vehicle side of a `gcs.core.loopback` pair (the GCS holds the other end)."""

    kind = "loopback"
    datagram = True

    def __init__(self, end: LoopbackEnd, **kw) -> None:
        super().__init__(**kw)
        self.end = end
        end.set_receiver(lambda data: self._received(data, self.end))

    def _send_now(self, data: bytes) -> None:
        self.end.send(data)

    def close(self) -> None:
        super().close()
        self.end.set_receiver(None)

    def describe(self) -> str:
        return f"loopback:{self.end.name}"


class _UdpProtocol(asyncio.DatagramProtocol):
    def __init__(self, owner: _VehicleUdpTransport) -> None:
        self.owner = owner

    def datagram_received(self, data: bytes, addr: tuple[Any, ...]) -> None:
        self.owner._on_datagram(data, addr)

    def error_received(self, exc: Exception) -> None:  # ICMP port unreachable etc.: keep going
        pass


class _VehicleUdpTransport(VehicleTransport):
    datagram = True

    def __init__(self, spec: TransportSpec, **kw) -> None:
        super().__init__(**kw)
        self.spec = spec
        self._udp: asyncio.DatagramTransport | None = None
        self.peer: tuple[str, int] | None = None
        self.local: tuple[str, int] | None = None

    def _on_datagram(self, data: bytes, addr: tuple[Any, ...]) -> None:
        self.peer = (addr[0], addr[1])
        self._received(data, ("udp", self.peer))

    def _send_now(self, data: bytes) -> None:
        if self._udp is not None and self.peer is not None and not self._udp.is_closing():
            try:
                self._udp.sendto(data, self.peer)
            except OSError:
                pass

    def close(self) -> None:
        super().close()
        if self._udp is not None:
            self._udp.close()

    @property
    def has_peer(self) -> bool:
        return self.peer is not None


class VehicleUdpOutTransport(_VehicleUdpTransport):
    """`udpout:H:P`: bind an ephemeral port, send to H:P first, then reply to whoever answers."""

    kind = "udpout"

    async def start(self) -> None:
        loop = asyncio.get_running_loop()
        bind_host = "127.0.0.1" if ipaddress.ip_address(self.spec.host).is_loopback else "0.0.0.0"
        try:
            self._udp, _ = await loop.create_datagram_endpoint(
                lambda: _UdpProtocol(self), local_addr=(bind_host, 0), family=socket.AF_INET
            )
        except OSError as exc:
            raise UserError(f"--mavlink {self.spec}: cannot open a UDP socket: {exc.strerror}") from None
        self.local = self._udp.get_extra_info("sockname")[:2]
        self.peer = (self.spec.host, self.spec.port)

    def describe(self) -> str:
        return f"udpout:{self.spec.host}:{self.spec.port}"


class VehicleUdpInTransport(_VehicleUdpTransport):
    """`udpin:H:P`: bind H:P and talk to the last sender (silent until someone sends)."""

    kind = "udpin"

    async def start(self) -> None:
        loop = asyncio.get_running_loop()
        try:
            self._udp, _ = await loop.create_datagram_endpoint(
                lambda: _UdpProtocol(self), local_addr=(self.spec.host, self.spec.port), family=socket.AF_INET
            )
        except OSError as exc:
            raise UserError(f"--mavlink {self.spec}: cannot bind: {exc.strerror}") from None
        self.local = self._udp.get_extra_info("sockname")[:2]

    def describe(self) -> str:
        host, port = self.local or (self.spec.host, self.spec.port)
        return f"udpin:{host}:{port}"


class _TcpClient(asyncio.Protocol):
    def __init__(self, owner: VehicleTcpInTransport) -> None:
        self.owner = owner
        self.transport: asyncio.Transport | None = None

    def connection_made(self, transport: asyncio.BaseTransport) -> None:
        self.transport = cast(asyncio.Transport, transport)  # a stream protocol's transport is a Transport
        sock = transport.get_extra_info("socket")
        if sock is not None:
            try:
                sock.setsockopt(socket.IPPROTO_TCP, socket.TCP_NODELAY, 1)
            except OSError:
                pass
        self.owner.clients.add(self)

    def data_received(self, data: bytes) -> None:
        self.owner._received(data, self)

    def connection_lost(self, exc: Exception | None) -> None:
        self.owner.clients.discard(self)
        self.owner._client_gone(self)


class VehicleTcpInTransport(VehicleTransport):
    """`tcpin:H:P`: a TCP server; every connected client gets every frame (ArduPilot SITL's SERIAL0)."""

    kind = "tcpin"

    def __init__(self, spec: TransportSpec, **kw) -> None:
        super().__init__(**kw)
        self.spec = spec
        self.clients: set[_TcpClient] = set()
        self._server: asyncio.base_events.Server | None = None
        self.local: tuple[str, int] | None = None
        self.on_client_gone: Callable[[object], None] | None = None

    async def start(self) -> None:
        loop = asyncio.get_running_loop()
        try:
            self._server = await loop.create_server(
                lambda: _TcpClient(self), self.spec.host, self.spec.port, family=socket.AF_INET, reuse_address=True
            )
        except OSError as exc:
            raise UserError(f"--mavlink {self.spec}: cannot listen: {exc.strerror}") from None
        self.local = self._server.sockets[0].getsockname()[:2]

    def _client_gone(self, client: _TcpClient) -> None:
        if self.on_client_gone is not None:
            self.on_client_gone(client)

    def _send_now(self, data: bytes) -> None:
        for client in list(self.clients):
            t = client.transport
            if t is None or t.is_closing():
                continue
            # a client that stops reading must not make us buffer without bound
            if t.get_write_buffer_size() > 1 << 20:
                continue
            t.write(data)

    def close(self) -> None:
        super().close()
        for client in list(self.clients):
            if client.transport is not None:
                client.transport.close()
        if self._server is not None:
            self._server.close()

    @property
    def has_peer(self) -> bool:
        return bool(self.clients)

    def describe(self) -> str:
        host, port = self.local or (self.spec.host, self.spec.port)
        return f"tcpin:{host}:{port}"


class VehicleSerialTransport(VehicleTransport):
    """`DEVICE,BAUD`: a tty opened raw and non-blocking, read via `loop.add_reader` (works on a pty)."""

    kind = "serial"

    def __init__(self, spec: TransportSpec, **kw) -> None:
        super().__init__(**kw)
        self.spec = spec
        self.fd: int | None = None
        self._out = bytearray()
        self._writing = False

    async def start(self) -> None:
        import termios
        import tty

        try:
            fd = os.open(self.spec.device, os.O_RDWR | os.O_NOCTTY | os.O_NONBLOCK)
        except OSError as exc:
            raise UserError(f"--mavlink {self.spec}: cannot open {self.spec.device}: {exc.strerror}") from None
        try:
            tty.setraw(fd)
            attrs = termios.tcgetattr(fd)
            speed = getattr(termios, f"B{self.spec.baud}", None)
            if speed is not None:
                attrs[4] = attrs[5] = speed
            attrs[2] |= termios.CLOCAL | termios.CREAD
            termios.tcsetattr(fd, termios.TCSANOW, attrs)
        except termios.error:
            pass  # not every device (e.g. some pty masters) takes every setting
        self.fd = fd
        asyncio.get_running_loop().add_reader(fd, self._on_readable)

    def _on_readable(self) -> None:
        try:
            data = os.read(self.fd, 4096)  # type: ignore[arg-type]  # read only while registered: fd is open
        except BlockingIOError:
            return
        except OSError:
            data = b""
        if data:
            self._received(data, self)

    def _send_now(self, data: bytes) -> None:
        if self.fd is None:
            return
        if len(self._out) > 1 << 16:  # the other side is not reading: drop, like a full UART buffer
            return
        self._out += data
        self._flush()

    def _flush(self) -> None:
        loop = asyncio.get_running_loop()
        while self._out and self.fd is not None:
            try:
                n = os.write(self.fd, self._out)
            except BlockingIOError:
                break
            except OSError:
                self._out.clear()
                break
            del self._out[:n]
        if self._out and not self._writing and self.fd is not None:
            loop.add_writer(self.fd, self._flush)
            self._writing = True
        elif not self._out and self._writing and self.fd is not None:
            loop.remove_writer(self.fd)
            self._writing = False

    def close(self) -> None:
        super().close()
        if self.fd is not None:
            loop = asyncio.get_running_loop()
            loop.remove_reader(self.fd)
            if self._writing:
                loop.remove_writer(self.fd)
            os.close(self.fd)
            self.fd = None

    def describe(self) -> str:
        return f"{self.spec.device},{self.spec.baud}"


def open_transport(
    target: str | LoopbackEnd | VehicleTransport,
    faults: LinkFaults = LinkFaults(),
    rng: np.random.Generator | None = None,
) -> VehicleTransport:
    """A transport (not yet started) for a URL, a loopback end or an existing VehicleTransport."""
    if isinstance(target, VehicleTransport):
        return target
    if isinstance(target, LoopbackEnd):
        return VehicleLoopbackTransport(target, faults=faults, rng=rng)
    spec = parse_vehicle_url(target)
    cls = {
        "udpout": VehicleUdpOutTransport,
        "udpin": VehicleUdpInTransport,
        "tcpin": VehicleTcpInTransport,
        "serial": VehicleSerialTransport,
    }[spec.kind]
    return cls(spec, faults=faults, rng=rng)
