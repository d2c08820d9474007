"""Connection URLs → `Endpoint`: what the GCS connects to, before any socket or device is opened.

Owns: parsing both URL styles (pymavlink `udpin:H:P`, `udpout:H:P`, `tcp:H:P`, `DEVICE,BAUD`; MAVSDK `udpin://H:P`,
`udpout://H:P`, `tcp://H:P`, `tcpout://H:P`, `serial://DEV:BAUD`) into a `gcs.core.endpoint.Endpoint`, their
defaults (host, 57600 baud) and the supported baud rates, with one-line `UserError`s naming `--connect` and the
problem.
Must not: open sockets or devices (`gcs.link.transport` does), or do any other I/O.
"""

from __future__ import annotations

import re

from gcs.core.endpoint import Endpoint
from gcs.core.errors import UserError

__all__ = ["Endpoint", "parse_url", "vehicle_url"]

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


def vehicle_url(url: str) -> Endpoint:
    """`--connect URL` of a command that connects to a vehicle: parsed, and refused (UserError) when it would
    listen for one (`tcpin`)."""
    try:
        endpoint = parse_url(url)
    except UserError:
        raise
    except ValueError as exc:
        raise UserError(f"--connect {url!r}: {exc}") from None
    if endpoint.kind == "tcpin":
        raise UserError(f"--connect {url!r}: the GCS connects to the vehicle; use tcp:HOST:PORT")
    return endpoint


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
