"""Helpers for gcs flight tests: run a coroutine on a chosen clock in asyncio debug mode and fail on any
asyncio warning (slow callbacks, never-awaited coroutines, un-retrieved task exceptions)."""
from __future__ import annotations

import asyncio
import gc
import logging
import math
import warnings

from gcs import clock

# A callback that blocks on I/O or sleeps holds the loop for its whole timeout (0.25 s and up); on a shared
# 2-core CI machine the OS alone can deschedule this process for ~0.1 s, so a tighter wall-clock bound reports
# the machine, not our code (a CI run failed on a 75 ms preemption at 10x speedup). CPU-heavy ticks are measured
# in benchmarks/, not here.
SLOW_CALLBACK_WALL_S = 0.25


class _Collect(logging.Handler):
    def __init__(self) -> None:
        super().__init__(logging.WARNING)
        self.records: list[logging.LogRecord] = []

    def emit(self, record: logging.LogRecord) -> None:
        self.records.append(record)


def run_debug(coro_fn, speedup: float = math.inf):  # type: ignore[no-untyped-def]
    """`coro_fn()` on `clock.make_loop(speedup)` with debug on; slow_callback_duration = 0.25 s of wall time
    (in loop seconds that is 0.25 x speedup on a scaled loop). Asserts that asyncio warned about nothing."""
    # the test process holds many long-lived objects (pytest, hypothesis): freeze them so a full GC pass
    # inside a callback does not masquerade as our code blocking the loop
    gc.collect()
    gc.freeze()
    handler = _Collect()
    alog = logging.getLogger("asyncio")
    alog.addHandler(handler)
    try:
        with warnings.catch_warnings(record=True) as caught:
            warnings.simplefilter("always")
            with asyncio.Runner(loop_factory=lambda: clock.make_loop(speedup), debug=True) as runner:
                loop = runner.get_loop()
                loop.slow_callback_duration = SLOW_CALLBACK_WALL_S * (speedup if math.isfinite(speedup) else 1.0)
                result = runner.run(coro_fn())
    finally:
        alog.removeHandler(handler)
        gc.unfreeze()
    problems = [r.getMessage() for r in handler.records]
    problems += [str(w.message) for w in caught if issubclass(w.category, (RuntimeWarning, ResourceWarning))]
    assert not problems, "asyncio debug warnings:\n" + "\n".join(problems[:10])
    return result
