"""In-memory datagram pipe between two in-process MAVLink peers (the mock's test kit, like trio.testing).

Each end has `send(data)` and `set_receiver(callback)`; delivery happens on the event loop via
`call_soon`/`call_later`, never re-entrantly, with optional latency and a drop probability drawn from an
injected numpy Generator. Works on any loop, including `gcs.core.clock.VirtualTimeLoop`.
"""

from __future__ import annotations

import asyncio
from collections.abc import Callable

import numpy as np


class LoopbackEnd:
    """One end of a `loopback_pair`."""

    def __init__(self, name: str) -> None:
        self.name = name
        self.peer: LoopbackEnd | None = None
        self._receiver: Callable[[bytes], None] | None = None
        self.latency_s = 0.0
        self.loss = 0.0
        self.rng: np.random.Generator = np.random.default_rng(0)
        self.blocked = False  # simulate an outage: everything sent is dropped
        self.closed = False
        self.bytes_sent = 0

    def set_receiver(self, callback: Callable[[bytes], None] | None) -> None:
        self._receiver = callback

    def send(self, data: bytes) -> None:
        """Queue `data` for the peer (never blocks, never calls the peer synchronously)."""
        peer = self.peer
        if self.closed or peer is None or peer.closed or self.blocked:
            return
        self.bytes_sent += len(data)
        if self.loss and self.rng.random() < self.loss:
            return
        loop = asyncio.get_running_loop()
        if self.latency_s > 0:
            loop.call_later(self.latency_s, peer._deliver, bytes(data))
        else:
            loop.call_soon(peer._deliver, bytes(data))

    def _deliver(self, data: bytes) -> None:
        if not self.closed and self._receiver is not None:
            self._receiver(data)

    def close(self) -> None:
        self.closed = True


def loopback_pair(a: str = "gcs", b: str = "vehicle") -> tuple[LoopbackEnd, LoopbackEnd]:
    """Two connected ends: what one sends, the other's receiver gets."""
    end_a, end_b = LoopbackEnd(a), LoopbackEnd(b)
    end_a.peer, end_b.peer = end_b, end_a
    return end_a, end_b
