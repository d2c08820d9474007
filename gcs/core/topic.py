"""`Topic[T]`: the in-process "uORB" — the latest value plus bounded fan-out subscriptions.

Publishing never blocks and never waits for readers: each subscriber has its own small queue and, when it
is full, the oldest value is dropped (a slow Rerun or zenoh sink can never stall the control path).
`close()` ends every subscriber's iteration (trio channel semantics on asyncio.Queue).
"""

from __future__ import annotations

import asyncio
from collections.abc import Callable
from typing import Generic, TypeVar

T = TypeVar("T")
_CLOSED = object()


class Subscription(Generic[T]):
    """One reader of a topic: `async for value in sub`, or `drain()` what is queued (e.g. at shutdown).

    Holds at most `maxsize` values (drop-oldest). Leaves the topic when the topic closes, when `close()` is
    called, or when a reader waiting on it is cancelled.
    """

    def __init__(self, topic: Topic[T], maxsize: int) -> None:
        self._topic = topic
        self._queue: asyncio.Queue = asyncio.Queue()  # bounded by `offer`: `limit` values, plus the close marker
        self.limit = max(1, maxsize)
        self.dropped = 0  # values dropped from this subscription before they were read

    def offer(self, value: T) -> bool:
        """Queue `value`; False when the oldest value had to be dropped for it."""
        full = self._queue.qsize() >= self.limit
        if full:
            self._queue.get_nowait()
            self.dropped += 1
        self._queue.put_nowait(value)
        return not full

    def __aiter__(self) -> Subscription[T]:
        return self

    async def __anext__(self) -> T:
        try:
            value = await self._queue.get()
        except BaseException:
            self.close()
            raise
        if value is _CLOSED:
            self.close()
            raise StopAsyncIteration
        return value

    async def forward(self, fn: Callable[[T], None]) -> None:
        """Call `fn` with every value until the topic closes; on the way out (closed or cancelled) also with
        what is still queued, so a reader cancelled with its flight misses nothing already published."""
        try:
            async for value in self:
                fn(value)
        finally:
            for value in self.drain():
                fn(value)

    def drain(self) -> list[T]:
        """The values queued now, without waiting (the close marker is dropped)."""
        out = []
        while not self._queue.empty():
            value = self._queue.get_nowait()
            if value is not _CLOSED:
                out.append(value)
        return out

    def close(self) -> None:
        self._topic._leave(self)


class Topic(Generic[T]):
    def __init__(self, name: str = "") -> None:
        self.name = name
        self._latest: T | None = None
        self._subscriptions: list[Subscription[T]] = []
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
        for sub in self._subscriptions:
            if not sub.offer(value):
                self.dropped += 1

    def subscribe(self, maxsize: int = 1, replay_latest: bool = False) -> Subscription[T]:
        """A new subscription holding at most `maxsize` values (drop-oldest); it receives what is published
        from now on (and, with `replay_latest`, the newest value first)."""
        sub: Subscription[T] = Subscription(self, maxsize)
        if self._closed:
            sub._queue.put_nowait(_CLOSED)
            return sub
        if replay_latest and self._latest is not None:
            sub.offer(self._latest)
        self._subscriptions.append(sub)
        return sub

    def _leave(self, sub: Subscription[T]) -> None:
        if sub in self._subscriptions:
            self._subscriptions.remove(sub)

    def close(self) -> None:
        self._closed = True
        for sub in self._subscriptions:
            sub._queue.put_nowait(_CLOSED)
