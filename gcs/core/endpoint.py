"""A parsed connection URL: the record both URL parsers return, the ground station's and the mock's.

Owns: `Endpoint` (kind, host and port or device and baud rate; `str()` in pymavlink's spelling).
Must not: parse (`gcs.link.urls.parse_url` and `sitl_mock.transports.parse_vehicle_url` each accept their own
URLs, with their own defaults and errors) or open anything.
"""

from __future__ import annotations

from dataclasses import dataclass


@dataclass(frozen=True, slots=True)
class Endpoint:
    """Where a link goes: `kind` (udpin | udpout | tcp | tcpin | serial) with host:port, or a serial device,baud."""

    kind: str
    host: str = ""
    port: int = 0
    device: str = ""
    baud: int = 0

    def __str__(self) -> str:
        if self.kind == "serial":
            return f"{self.device},{self.baud}"
        return f"{self.kind}:{self.host}:{self.port}"
