"""The transport contract: what the MAVLink link needs from a byte transport, and the base every one shares.

Owns: the `Transport` protocol (`await open()`, a non-blocking `send(data)`, `set_receiver(cb)` called on the loop
with raw bytes, `close()`, `connected`, byte counters), the `Receiver` callback type and `TransportBase` (the
receiver slot and the byte counters, `_deliver` for incoming bytes).
Must not: open sockets or devices, parse MAVLink, block the loop, or read a clock.
"""

from __future__ import annotations

from collections.abc import Callable
from typing import Protocol

Receiver = Callable[[bytes], None]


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


class TransportBase:
    """The receiver slot and byte counters of every transport; subclasses call `_deliver` with incoming bytes."""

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
