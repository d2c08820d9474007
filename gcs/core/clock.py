"""The one module that owns "what time is it": event loops whose clock runs scaled or virtual.

Every component waits with `asyncio.sleep`/`loop.call_at` and reads `loop.time()`; nothing else reads a
clock. Choosing the loop therefore chooses the speed of the whole process:

- the default asyncio loop: real time (1x);
- `ScaledTimeLoop(n)`: `loop.time()` runs n times faster than the monotonic clock and every timeout is
  shortened by n, so a GCS with `--speedup n` against `brainpilot sim --speedup n` behaves as at 1x.
  `set_speedup(m)` changes the factor while it runs (loop time stays continuous and monotonic: the origin is
  rebased); a loop made with `follow=True` (`--speedup auto`, `make_loop(AUTO)`) is one whose factor the
  vehicle session retunes to the vehicle's measured clock (`gcs.vehicle.vclock`); `add_poller(fn, period)`
  runs `fn` after every wait of the loop and bounds each wait to `period` (a source without a file
  descriptor: an LSL inlet with `pull=loop`; on other loops a repeating timer does it);
- `VirtualTimeLoop()`: time only moves when every task is waiting on a timer; it then jumps to the next
  timer (trio's MockClock idea). Use it with in-memory transports only: an in-process mock and GCS run a
  60 s flight in a fraction of a second, deterministically.
"""

from __future__ import annotations

import asyncio
import itertools
import math
import select
import selectors
import time
from collections.abc import Callable, Coroutine
from typing import Any, TypeVar

T = TypeVar("T")

_EPOLL_RESOLUTION_S = 0.002  # shorter waits do not use epoll's timeout at all
_EPOLL_SLACK_S = 0.0011  # epoll's timeout granularity (1 ms, rounded up) plus margin
_VIRTUAL_POLL_EVERY = 16  # a virtual-time loop with callbacks ready polls real I/O on every 17th turn only


AUTO = "auto"  # `--speedup auto`: a scaled loop that follows the vehicle's clock


class ScaledTimeLoop(asyncio.SelectorEventLoop):
    """Event loop whose clock runs `speedup` times faster than wall time (`set_speedup` changes it; `follow`:
    the vehicle session may, to keep pace with the vehicle's clock)."""

    def __init__(self, speedup: float = 1.0, *, follow: bool = False) -> None:
        super().__init__()
        if not speedup > 0:
            self.close()
            raise ValueError(f"speedup must be > 0, got {speedup!r}")
        self.speedup = float(speedup)
        self.follow = follow
        self._t0 = time.monotonic()
        self._base_s = 0.0  # loop time at _t0 (moves when the factor changes)
        self._pollers: dict[int, tuple[Callable[[], None], float]] = {}  # id -> (fn, wall period): add_poller
        self._poller_ids = itertools.count()
        selector: selectors.BaseSelector = self._selector  # type: ignore[attr-defined]  # private in typeshed
        select = selector.select

        def polled_select(timeout: float | None = None) -> list[tuple[selectors.SelectorKey, int]]:
            if self._pollers:
                period = min(p for _, p in self._pollers.values())
                if timeout is None or timeout / self.speedup > period:
                    # a poller's wake-up: epoll for at most its period (I/O still wakes the loop at once)
                    events = select(period)
                    _run_pollers(self._pollers)
                    return events
            events = scaled_select(timeout)
            if self._pollers:
                _run_pollers(self._pollers)
            return events

        def scaled_select(timeout: float | None = None) -> list[tuple[selectors.SelectorKey, int]]:
            if timeout is None:
                return select(None)
            wall = timeout / self.speedup
            if wall <= 0:
                return select(0)
            # epoll rounds every timeout up to a whole millisecond, so a timer would fire 0-1 ms late (1 ms of
            # jitter on a 50 Hz stream, and at high speedups every short timer stretched to 1 ms of wall
            # time). Wait on epoll for all but the last millisecond, then wait the rest precisely on the same
            # file descriptors (`_wait_io`: select(2)'s timeout is in microseconds) and poll again: I/O wakes
            # the loop at once in both parts (a blind sleep there held back a BCI sample or a datagram for up
            # to that millisecond before every timer).
            deadline = time.monotonic() + wall
            events = select(wall - _EPOLL_SLACK_S) if wall >= _EPOLL_RESOLUTION_S else select(0)
            if events:
                return events
            rest = deadline - time.monotonic()
            if rest > 0:
                _wait_io(selector, rest)
            return select(0)

        selector.select = polled_select  # type: ignore[method-assign]  # every wait of the loop passes here

    def time(self) -> float:
        return self._base_s + (time.monotonic() - self._t0) * self.speedup

    def add_poller(self, fn: Callable[[], None], period_s: float) -> Callable[[], None]:
        """Call `fn` after every wait of the loop, and wait at most `period_s` of wall time while it is
        registered (a source without a file descriptor, e.g. an LSL inlet, polled on the loop). `fn` runs
        inside the loop's select: it must be quick and only schedule work (`loop.call_soon`). Returns the
        function that removes it."""
        if not (period_s > 0 and math.isfinite(period_s)):
            raise ValueError(f"period_s must be a finite number > 0, got {period_s!r}")
        key = next(self._poller_ids)
        self._pollers[key] = (fn, float(period_s))

        def remove() -> None:
            self._pollers.pop(key, None)

        return remove

    def set_speedup(self, speedup: float) -> None:
        """Run at `speedup` from now on. Loop time goes on from where it is (never jumps, never goes back);
        timers keep their loop-time deadlines, and the slow-callback limit keeps its wall-time length."""
        if not (speedup > 0 and math.isfinite(speedup)):
            raise ValueError(f"speedup must be a finite number > 0, got {speedup!r}")
        wall = time.monotonic()
        self._base_s += (wall - self._t0) * self.speedup
        self._t0 = wall
        self.slow_callback_duration *= speedup / self.speedup
        self.speedup = float(speedup)


class VirtualTimeLoop(asyncio.SelectorEventLoop):
    """Event loop on a virtual clock that jumps to the next timer whenever nothing is runnable.

    Real I/O still works (it is polled with a zero timeout before time moves, and every few turns while
    callbacks are ready), but waiting for a socket never lets time pass, so only in-memory peers belong in a
    virtual-time process. If nothing at all is scheduled the loop
    blocks on real I/O, like a normal loop.
    """

    speedup = float("inf")

    def __init__(self, start_s: float = 0.0) -> None:
        super().__init__()
        self._now = float(start_s)
        selector: selectors.BaseSelector = self._selector  # type: ignore[attr-defined]  # private in typeshed
        select = selector.select
        skipped = 0

        def virtual_select(timeout: float | None = None) -> list[tuple[selectors.SelectorKey, int]]:
            nonlocal skipped
            if timeout == 0 and skipped < _VIRTUAL_POLL_EVERY:
                # Callbacks are ready and time does not move: real I/O (a thread's or a signal's wake-up byte)
                # can wait for the next poll, at the latest before time moves. Two of three turns of a flight's
                # loop are like this; an epoll call each was a few per cent of its CPU time.
                skipped += 1
                return []
            skipped = 0
            events = select(0)
            if events or timeout is None:
                return events if events or timeout == 0 else select(None)
            if timeout > 0:
                self._now += timeout
            return events

        selector.select = virtual_select  # type: ignore[method-assign]  # every wait of the loop passes here

    def time(self) -> float:
        return self._now


def _wait_io(selector: selectors.BaseSelector, timeout_s: float) -> None:
    """Wait up to `timeout_s` (sub-millisecond) until one of `selector`'s file descriptors is ready, with
    select(2), whose timeout has microseconds (epoll's has milliseconds). Only waits: the caller's next
    `selector.select(0)` reports the events. Descriptors select(2) cannot take (>= FD_SETSIZE): a plain sleep."""
    readers, writers = [], []
    for key in selector.get_map().values():
        if key.events & selectors.EVENT_READ:
            readers.append(key.fd)
        if key.events & selectors.EVENT_WRITE:
            writers.append(key.fd)
    try:
        select.select(readers, writers, [], timeout_s)
    except (ValueError, OSError):  # a descriptor beyond FD_SETSIZE, or closed meanwhile
        time.sleep(timeout_s)


def _run_pollers(pollers: dict[int, tuple[Callable[[], None], float]]) -> None:
    for fn, _ in list(pollers.values()):
        fn()


def add_poller(
    fn: Callable[[], None], period_s: float, loop: asyncio.AbstractEventLoop | None = None
) -> Callable[[], None]:
    """`ScaledTimeLoop.add_poller` on the running loop (or `loop`); on another loop, a repeating timer every
    `period_s` of loop time does it. Returns the function that removes it."""
    loop = loop or asyncio.get_running_loop()
    if isinstance(loop, ScaledTimeLoop):
        return loop.add_poller(fn, period_s)
    handle: list[asyncio.TimerHandle] = []

    def tick() -> None:
        fn()
        handle[0] = loop.call_later(period_s, tick)

    handle.append(loop.call_later(period_s, tick))
    return lambda: handle[0].cancel()


def make_loop(speedup: float | str | None) -> asyncio.AbstractEventLoop:
    """Loop for a speedup: None/1 → real time, a number → scaled, `float('inf')` → virtual time, `AUTO` → scaled,
    starting at 1x, following the vehicle's clock."""
    if speedup == AUTO:
        return ScaledTimeLoop(1.0, follow=True)
    if speedup is None:
        speedup = 1.0
    if isinstance(speedup, str):
        raise ValueError(f"speedup must be a number or {AUTO!r}, got {speedup!r}")
    if speedup == float("inf"):
        return VirtualTimeLoop()
    return ScaledTimeLoop(speedup)


def follows_vehicle(loop: asyncio.AbstractEventLoop | None = None) -> bool:
    """True on a loop made for `--speedup auto` (its factor is the vehicle session's to set)."""
    loop = loop or asyncio.get_running_loop()
    return isinstance(loop, ScaledTimeLoop) and loop.follow


def run(coro: Coroutine[Any, Any, T], speedup: float | str | None = None) -> T:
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
