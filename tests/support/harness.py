"""Helpers for gcs flight tests: run a coroutine on a chosen clock in asyncio debug mode and fail on any
asyncio warning (slow callbacks, never-awaited coroutines, un-retrieved task exceptions).

Slow callbacks are judged per callback of the loop's own thread, on every clock (asyncio's own check measures
loop time, which on the virtual clock never advances inside a callback, so it would see nothing there; its
"Executing ... took" warnings are set aside). A callback only counts when it took at least 50 ms of wall
time, and then only for what our code did in it, never for what the machine did to it:

- it *computed* for 50 ms: 50 ms of the thread's CPU time (`time.thread_time()`), or
- it *waited* for 50 ms on a blocking call (a `time.sleep`, a blocking socket read, a lock held elsewhere):
  the thread was asleep, neither running nor runnable, that long, in few long waits (at least
  `LONG_WAIT_S` = 20 ms per voluntary context switch, on average; a blocking call makes at least one, so
  time unaccounted for without any voluntary switch — a VM's vCPU taken by its host, steal time that is
  neither CPU time nor run_delay — is the machine: seen as "waited 100 ms in 0 voluntary context switches"
  in a CI run with two xdist workers beside a CPU burner).

The cyclic garbage collector's passes are set aside too (their wall and CPU time, from `gc.callbacks`): the run
freezes what exists before it (`gc.freeze`), but a full pass over what the flight made since can take tens of
ms inside whichever callback happens to allocate; seen as "computed for 85 ms of CPU" in the mock's two-step
pacing callback, in a CI run beside a CPU burner. A callback's own computing still counts.

Time spent runnable but without a CPU (descheduled by a loaded machine: the kernel's run_delay for this
thread, /proc/thread-self/schedstat) is the machine, not our code; so are hand-offs of the GIL to another
thread that wants it (a rerun, LSL or zenoh worker): each such wait ends within the interpreter's switch
interval (5 ms, `sys.getswitchinterval()`), or as soon as the other thread gets a CPU, and counts as a
voluntary switch — many short sleeps, where a blocking call is one long one. Counting any voluntary switch
(as this check once did) failed flights beside CPU burners: a callback descheduled for 45 ms that then
waited 1 ms for the GIL looked like a blocking call. Such callbacks are counted (`preempted`), not failed.

To cost little on the thousands of callbacks a flight runs, the thread's counters (CPU time, run_delay,
voluntary switches: three system calls) are sampled at the start of a callback only when the last sample is
older than `SAMPLE_EVERY_S` (2 ms); a long callback is judged on the counters' change since that sample, so
up to 2 ms of the loop's own work before it counts too. Without /proc/thread-self/schedstat (not Linux, or a
kernel without CONFIG_SCHED_INFO) run_delay reads as 0: descheduled time then counts as waiting (stricter).
Debug mode's record of where each Handle was created is kept, made cheaper (`_light_source_tracebacks`).
tests/unit/test_harness.py shows both sides: a sleeping, a socket-blocked and a CPU-bound callback fail the
run; one slowed only by other threads holding the GIL does not.
"""

from __future__ import annotations

import asyncio
import contextlib
import gc
import logging
import math
import os
import re
import resource
import sys
import threading
import time
import warnings
from asyncio import base_events, format_helpers
from collections.abc import Iterator
from types import FrameType

from gcs.core import clock

SLOW_CALLBACK_WALL_S = 0.05
LONG_WAIT_S = 0.02  # a blocking call sleeps this long per voluntary switch, a GIL hand-off far less
SAMPLE_EVERY_S = 0.002
_ASYNCIO_SLOW = re.compile(r"^Executing .* took [0-9.]+ seconds$", re.S)


class _Collect(logging.Handler):
    def __init__(self) -> None:
        super().__init__(logging.WARNING)
        self.records: list[logging.LogRecord] = []

    def emit(self, record: logging.LogRecord) -> None:
        self.records.append(record)


class _ThreadCounters:
    """The calling thread's CPU time, run_delay (s runnable without a CPU) and voluntary context switches."""

    def __init__(self) -> None:
        try:
            self._fd: int | None = os.open("/proc/thread-self/schedstat", os.O_RDONLY)
        except OSError:
            self._fd = None

    def read(self) -> tuple[float, float, int]:
        cpu = time.thread_time()
        run_delay = int(os.pread(self._fd, 128, 0).split()[1]) * 1e-9 if self._fd is not None else 0.0
        return cpu, run_delay, resource.getrusage(resource.RUSAGE_THREAD).ru_nvcsw

    def close(self) -> None:
        if self._fd is not None:
            os.close(self._fd)
            self._fd = None


def judge(wall_s: float, cpu_s: float, run_delay_s: float, voluntary: int, limit_s: float) -> str | None:
    """Why a callback held the loop (None: it did not, or only the machine slowed it): see the module docstring.
    `wall_s` .. `voluntary` are the thread's counters' change over the callback."""
    if wall_s < limit_s:
        return None
    if cpu_s >= limit_s:
        return f"computed for {cpu_s * 1e3:.0f} ms of CPU"
    asleep = wall_s - cpu_s - run_delay_s
    # a blocking call puts the thread to sleep: at least one voluntary switch. Time neither run nor counted as
    # run_delay without one (a VM's vCPU taken by its host: steal time) is the machine.
    if voluntary >= 1 and asleep >= limit_s and asleep >= LONG_WAIT_S * voluntary:
        return f"waited {asleep * 1e3:.0f} ms in {voluntary} voluntary context switches"
    return None


class _CallbackTimer:
    """Wraps asyncio.events.Handle._run for the duration of one run; records the callbacks of this thread's
    loop that held it, and counts the ones only the machine slowed (`preempted`)."""

    def __init__(self, limit_s: float) -> None:
        self.limit_s = limit_s
        self.held: list[str] = []
        self.preempted = 0
        self._orig = asyncio.events.Handle._run
        self._counters = _ThreadCounters()
        self.gc_s = [0.0, 0.0]  # wall, CPU: the collector's passes in this thread so far (set aside, as the machine)
        self._gc_start = (0.0, 0.0)
        self._ident = threading.get_ident()

    def _on_gc(self, phase: str, info: dict) -> None:
        if threading.get_ident() != self._ident:
            return
        if phase == "start":
            self._gc_start = (time.perf_counter(), time.thread_time())
        else:
            self.gc_s[0] += time.perf_counter() - self._gc_start[0]
            self.gc_s[1] += time.thread_time() - self._gc_start[1]

    def __enter__(self) -> _CallbackTimer:
        orig, timer, counters, gc_s = self._orig, self, self._counters, self.gc_s
        ident, get_ident, now = self._ident, threading.get_ident, time.perf_counter
        sample = [-math.inf, 0.0, 0.0, 0]  # wall, cpu, run_delay, voluntary switches at the last sample
        gc_sample = [0.0, 0.0]  # gc_s at the last sample

        def _run(handle):
            if get_ident() != ident:  # another thread's loop: not the one under test
                return orig(handle)
            w0, g0 = now(), gc_s[0]
            if w0 - sample[0] >= SAMPLE_EVERY_S:
                sample[1:] = counters.read()
                gc_sample[:] = gc_s
                sample[0] = w0 = now()
            try:
                return orig(handle)
            finally:
                w1 = now()
                if w1 - w0 - (gc_s[0] - g0) >= timer.limit_s:
                    cpu, run_delay, vol = counters.read()
                    gc_wall, gc_cpu = gc_s[0] - gc_sample[0], gc_s[1] - gc_sample[1]
                    why = judge(
                        w1 - sample[0] - gc_wall,
                        cpu - sample[1] - gc_cpu,
                        run_delay - sample[2],
                        vol - sample[3],
                        timer.limit_s,
                    )
                    if why is None:
                        timer.preempted += 1
                    else:
                        timer.held.append(
                            f"{base_events._format_handle(handle)} held the loop {(w1 - w0) * 1e3:.0f} ms wall: {why}"
                        )
                    sample[0] = -math.inf

        asyncio.events.Handle._run = _run  # type: ignore[method-assign]  # timing every callback: patched on purpose
        gc.callbacks.append(self._on_gc)
        return self

    def __exit__(self, *exc: object) -> None:
        asyncio.events.Handle._run = self._orig  # type: ignore[method-assign]  # restored on exit
        gc.callbacks.remove(self._on_gc)
        self._counters.close()


@contextlib.contextmanager
def _light_source_tracebacks() -> Iterator[None]:
    """Debug mode records where every Handle was created (`_source_traceback`, shown in warnings and reprs) with
    `traceback.StackSummary.extract`, which stats each file on the stack: a third of a virtual-time flight's
    CPU. The same frames (file, line, function; the source line looked up only when printed), without the
    stat calls, for the duration of one run."""
    depth = asyncio.constants.DEBUG_STACK_DEPTH

    def extract_stack(f: FrameType | None = None, limit: int | None = None) -> list[tuple[str, int, str, None]]:
        f = sys._getframe(1) if f is None else f
        frames = []
        while f is not None and len(frames) < depth:
            frames.append((f.f_code.co_filename, f.f_lineno, f.f_code.co_name, None))
            f = f.f_back
        frames.reverse()
        return frames

    orig = format_helpers.extract_stack
    format_helpers.extract_stack = extract_stack  # type: ignore[assignment]  # patched on purpose, restored below
    try:
        yield
    finally:
        format_helpers.extract_stack = orig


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
        with (
            warnings.catch_warnings(record=True) as caught,
            _light_source_tracebacks(),
            _CallbackTimer(SLOW_CALLBACK_WALL_S) as timer,
        ):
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
