"""Connection URLs → `Endpoint`: what the GCS connects to, before any socket or device is opened.

Owns: parsing both URL styles (pymavlink `udpin:H:P`, `udpout:H:P`, `tcp:H:P`, `DEVICE,BAUD`; MAVSDK `udpin://H:P`,
`udpout://H:P`, `tcp://H:P`, `tcpout://H:P`, `serial://DEV:BAUD`) into a `gcs.core.endpoint.Endpoint`, their
defaults (host, 57600 baud), serial device names (POSIX `/dev/...` including macOS `/dev/cu.*`, Windows `COM5`
and `\\\\.\\COM12`), with one-line `UserError`s naming `--connect` and the problem. Any positive baud rate
parses: whether the port can do it is the port's answer when it opens (`gcs.link.serial_transport`).
Must not: open sockets or devices (`gcs.link.transport` does), or do any other I/O.
"""

from __future__ import annotations

import re

from gcs.core.endpoint import Endpoint
from gcs.core.errors import UserError

__all__ = ["Endpoint", "parse_url", "vehicle_url"]

DEFAULT_BAUD = 57600  # a bare device (`/dev/ttyUSB0`, `COM5`): the SiK radio's default SERIAL_SPEED

# a device name without a baud: POSIX (`/dev/ttyUSB0`, macOS `/dev/cu.usbserial-0001`) or Windows (`COM5`, and
# `\\.\COM12`, the form Windows needs from COM10 on)
_DEVICE = re.compile(r"/dev/\S+|(?:\\\\\.\\)?COM\d+", re.IGNORECASE)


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
                dev, baud = rest, str(DEFAULT_BAUD)
            return Endpoint("serial", device=_device(dev, url), baud=_baud(baud, url))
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
        return Endpoint("serial", device=_device(dev, url), baud=_baud(baud, url))
    if _DEVICE.fullmatch(text):
        return Endpoint("serial", device=text, baud=DEFAULT_BAUD)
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
    if baud <= 0:
        raise UserError(f"--connect {url!r}: baud rate {baud} must be positive")
    return baud


def _device(text: str, url: str) -> str:
    device = text.strip()
    if not device:
        raise UserError(f"--connect {url!r}: no serial device before the baud rate")
    return device
