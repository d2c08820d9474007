"""The one module that owns "what time is it": event loops whose clock runs scaled or virtual.

Every component waits with `asyncio.sleep`/`loop.call_at` and reads `loop.time()`; nothing else reads a
clock. Choosing the loop therefore chooses the speed of the whole process:

- the default asyncio loop: real time (1x);
- `ScaledTimeLoop(n)`: `loop.time()` runs n times faster than the monotonic clock and every timeout is
  shortened by n, so a GCS with `--speedup n` against `brainpilot sim --speedup n` behaves as at 1x;
- `VirtualTimeLoop()`: time only moves when every task is waiting on a timer; it then jumps to the next
  timer (trio's MockClock idea). Use it with in-memory transports only: an in-process mock and GCS run a
  60 s flight in a fraction of a second, deterministically.
"""

from __future__ import annotations

import asyncio
import selectors
import time
from collections.abc import Coroutine
from typing import Any, TypeVar

T = TypeVar("T")

_EPOLL_RESOLUTION_S = 0.002  # shorter waits do not use epoll's timeout at all
_EPOLL_SLACK_S = 0.0011  # epoll's timeout granularity (1 ms, rounded up) plus margin


class ScaledTimeLoop(asyncio.SelectorEventLoop):
    """Event loop whose clock runs `speedup` times faster than wall time."""

    def __init__(self, speedup: float = 1.0) -> None:
        super().__init__()
        if not speedup > 0:
            self.close()
            raise ValueError(f"speedup must be > 0, got {speedup!r}")
        self.speedup = float(speedup)
        self._t0 = time.monotonic()
        selector: selectors.BaseSelector = self._selector  # type: ignore[attr-defined]  # private in typeshed
        select = selector.select
        factor = self.speedup

        def scaled_select(timeout: float | None = None) -> list[tuple[selectors.SelectorKey, int]]:
            if timeout is None:
                return select(None)
            wall = timeout / factor
            if wall <= 0:
                return select(0)
            # epoll rounds every timeout up to a whole millisecond, so a timer would fire 0-1 ms late (1 ms of
            # jitter on a 50 Hz stream, and at high speedups every short timer stretched to 1 ms of wall
            # time). Wait on epoll for all but the last millisecond, then sleep the rest precisely and poll
            # again: I/O during the long part still wakes the loop at once; in the last millisecond it waits
            # at most that millisecond, right before the timer runs anyway.
            deadline = time.monotonic() + wall
            events = select(wall - _EPOLL_SLACK_S) if wall >= _EPOLL_RESOLUTION_S else select(0)
            if events:
                return events
            rest = deadline - time.monotonic()
            if rest > 0:
                time.sleep(rest)
            return select(0)

        selector.select = scaled_select  # type: ignore[method-assign]  # every wait of the loop passes here

    def time(self) -> float:
        return (time.monotonic() - self._t0) * self.speedup


class VirtualTimeLoop(asyncio.SelectorEventLoop):
    """Event loop on a virtual clock that jumps to the next timer whenever nothing is runnable.

    Real I/O still works (it is polled with a zero timeout), but waiting for a socket never lets time pass,
    so only in-memory peers belong in a virtual-time process. If nothing at all is scheduled the loop
    blocks on real I/O, like a normal loop.
    """

    speedup = float("inf")

    def __init__(self, start_s: float = 0.0) -> None:
        super().__init__()
        self._now = float(start_s)
        selector: selectors.BaseSelector = self._selector  # type: ignore[attr-defined]  # private in typeshed
        select = selector.select

        def virtual_select(timeout: float | None = None) -> list[tuple[selectors.SelectorKey, int]]:
            events = select(0)
            if events or timeout is None:
                return events if events or timeout == 0 else select(None)
            if timeout > 0:
                self._now += timeout
            return events

        selector.select = virtual_select  # type: ignore[method-assign]  # every wait of the loop passes here

    def time(self) -> float:
        return self._now


def make_loop(speedup: float | None) -> asyncio.AbstractEventLoop:
    """Loop for a speedup: None/1 → real time, a number → scaled, `float('inf')` → virtual time."""
    if speedup is None:
        speedup = 1.0
    if speedup == float("inf"):
        return VirtualTimeLoop()
    return ScaledTimeLoop(speedup)


def run(coro: Coroutine[Any, Any, T], speedup: float | None = None) -> T:
    """`asyncio.run` on the loop `make_loop(speedup)` chooses."""
    with asyncio.Runner(loop_factory=lambda: make_loop(speedup)) as runner:
        return runner.run(coro)


def speedup_of(loop: asyncio.AbstractEventLoop | None = None) -> float:
    """How many session seconds pass per wall second on this loop (inf for virtual time)."""
    loop = loop or asyncio.get_running_loop()
    return float(getattr(loop, "speedup", 1.0))


def now() -> float:
    """Session time in seconds (the running loop's clock)."""
    return asyncio.get_running_loop().time()
