"""Helpers for gcs flight tests: run a coroutine on a chosen clock in asyncio debug mode and fail on any
asyncio warning (slow callbacks, never-awaited coroutines, un-retrieved task exceptions).

Slow callbacks are judged on wall time per callback, 50 ms, on every clock (asyncio's own check measures loop
time, which on the virtual clock never advances inside a callback, so it would see nothing there). A callback
over 50 ms wall counts as holding the loop when it either used 50 ms of CPU or made a voluntary context switch
(it slept or waited on a blocking call: exactly what must never happen on the loop). A callback that was only
descheduled by the OS — involuntary switches, little CPU — is the shared machine, not our code; one such
75 ms preemption failed a CI run. Those are counted, and asyncio's matching warnings set aside.
"""

from __future__ import annotations

import asyncio
import gc
import logging
import math
import re
import resource
import time
import warnings
from asyncio import base_events

from gcs.core import clock

SLOW_CALLBACK_WALL_S = 0.05
_ASYNCIO_SLOW = re.compile(r"^Executing .* took [0-9.]+ seconds$", re.S)


class _Collect(logging.Handler):
    def __init__(self) -> None:
        super().__init__(logging.WARNING)
        self.records: list[logging.LogRecord] = []

    def emit(self, record: logging.LogRecord) -> None:
        self.records.append(record)


class _CallbackTimer:
    """Wraps asyncio.events.Handle._run for the duration of one run; records callbacks that held the loop."""

    def __init__(self, limit_s: float) -> None:
        self.limit_s = limit_s
        self.held: list[str] = []
        self.preempted = 0
        self._orig = asyncio.events.Handle._run

    def __enter__(self) -> _CallbackTimer:
        orig, timer = self._orig, self

        def _run(handle):
            w0, c0 = time.perf_counter(), time.thread_time()
            v0 = resource.getrusage(resource.RUSAGE_THREAD).ru_nvcsw
            try:
                return orig(handle)
            finally:
                wall = time.perf_counter() - w0
                if wall >= timer.limit_s:
                    cpu = time.thread_time() - c0
                    vol = resource.getrusage(resource.RUSAGE_THREAD).ru_nvcsw - v0
                    if cpu >= timer.limit_s or vol > 0:
                        timer.held.append(
                            f"{base_events._format_handle(handle)} held the loop {wall * 1e3:.0f} ms wall "
                            f"({cpu * 1e3:.0f} ms CPU, {vol} voluntary context switches)"
                        )
                    else:
                        timer.preempted += 1

        asyncio.events.Handle._run = _run  # type: ignore[method-assign]  # timing every callback: patched on purpose
        return self

    def __exit__(self, *exc: object) -> None:
        asyncio.events.Handle._run = self._orig  # type: ignore[method-assign]  # restored on exit


def run_debug(coro_fn, speedup: float | str = math.inf):
    """`coro_fn()` on `clock.make_loop(speedup)` with debug on and slow_callback_duration = 50 ms of wall time
    (in loop seconds that is 0.05 x speedup on a scaled loop; a `clock.AUTO` loop rescales it as it retunes).
    Asserts that asyncio warned about nothing and
    that no callback held the loop (see the module docstring for how OS preemption is told apart)."""
    # the test process holds many long-lived objects (pytest, hypothesis): freeze them so a full GC pass
    # inside a callback does not masquerade as our code blocking the loop
    gc.collect()
    gc.freeze()
    handler = _Collect()
    alog = logging.getLogger("asyncio")
    alog.addHandler(handler)
    try:
        with warnings.catch_warnings(record=True) as caught, _CallbackTimer(SLOW_CALLBACK_WALL_S) as timer:
            warnings.simplefilter("always")
            with asyncio.Runner(loop_factory=lambda: clock.make_loop(speedup), debug=True) as runner:
                loop = runner.get_loop()
                factor = clock.speedup_of(loop)
                loop.slow_callback_duration = SLOW_CALLBACK_WALL_S * (factor if math.isfinite(factor) else 1.0)
                result = runner.run(coro_fn())
    finally:
        alog.removeHandler(handler)
        gc.unfreeze()
    problems = list(timer.held)
    problems += [r.getMessage() for r in handler.records if not _ASYNCIO_SLOW.match(r.getMessage())]
    problems += [str(w.message) for w in caught if issubclass(w.category, (RuntimeWarning, ResourceWarning))]
    assert not problems, "asyncio debug warnings:\n" + "\n".join(problems[:10])
    return result
