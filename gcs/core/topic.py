"""`Topic[T]`: the in-process "uORB" — the latest value plus bounded fan-out subscriptions.

Publishing never blocks and never waits for readers: each subscriber has its own small queue and, when it
is full, the oldest value is dropped (a slow Rerun or zenoh sink can never stall the control path).
`close()` ends every subscriber's iteration (trio channel semantics on asyncio.Queue).
"""

from __future__ import annotations

import asyncio
from collections.abc import AsyncIterator
from typing import Generic, TypeVar

T = TypeVar("T")
_CLOSED = object()


class _Mailbox(asyncio.Queue[object]):
    """One subscriber's queue: unbounded, kept to `limit` values by `Topic.publish` (plus the close marker)."""

    def __init__(self, limit: int) -> None:
        super().__init__()
        self.limit = limit


class Topic(Generic[T]):
    def __init__(self, name: str = "") -> None:
        self.name = name
        self._latest: T | None = None
        self._queues: list[_Mailbox] = []
        self._closed = False
        self.published = 0
        self.dropped = 0  # values a slow subscriber never saw

    def latest(self) -> T | None:
        return self._latest

    def publish(self, value: T) -> None:
        if self._closed:
            return
        self._latest = value
        self.published += 1
        for q in self._queues:
            if q.qsize() >= q.limit:
                q.get_nowait()
                self.dropped += 1
            q.put_nowait(value)

    async def subscribe(self, maxsize: int = 1, replay_latest: bool = False) -> AsyncIterator[T]:
        """Iterate over published values; at most `maxsize` are buffered (drop-oldest)."""
        q = _Mailbox(max(1, maxsize))
        if replay_latest and self._latest is not None:
            q.put_nowait(self._latest)
        self._queues.append(q)
        try:
            while True:
                value = await q.get()
                if value is _CLOSED:
                    return
                yield value  # type: ignore[misc]  # anything but the close marker was published as a T
        finally:
            if q in self._queues:
                self._queues.remove(q)

    def close(self) -> None:
        self._closed = True
        for q in self._queues:
            q.put_nowait(_CLOSED)
