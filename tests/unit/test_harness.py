"""The flight tests' loop-blocking check itself (tests.support.harness): it must catch a sleeping, a
socket-blocked or a CPU-bound callback on every clock, and must not blame our code for what the machine did
(a callback descheduled, or waiting for the GIL while other threads run)."""

from __future__ import annotations

import asyncio
import gc
import math
import socket
import threading
import time

import pytest

from tests.support.harness import LONG_WAIT_S, SLOW_CALLBACK_WALL_S, _CallbackTimer, judge, run_debug


def _blocks_with_sleep():
    async def main() -> None:
        await asyncio.sleep(0.01)
        time.sleep(0.08)  # a blocking call inside a task step
        await asyncio.sleep(0.01)

    return main


def _burns_cpu():
    async def main() -> None:
        await asyncio.sleep(0.01)
        end = time.thread_time() + 0.08
        while time.thread_time() < end:  # a CPU-bound tick
            pass

    return main


def _blocks_on_a_socket():
    async def main() -> None:
        a, b = socket.socketpair()
        with a, b:
            a.settimeout(0.15)
            await asyncio.sleep(0.01)
            with pytest.raises(TimeoutError):
                a.recv(1)  # a blocking read nobody answers
            await asyncio.sleep(0.01)

    return main


@pytest.mark.parametrize("speedup", [math.inf, 1.0, 10.0])
@pytest.mark.parametrize("make", [_blocks_with_sleep, _burns_cpu, _blocks_on_a_socket])
def test_a_callback_holding_the_loop_fails_the_run(make, speedup):
    with pytest.raises(AssertionError, match="held the loop"):
        run_debug(make(), speedup=speedup)


def test_a_long_sleep_fails_the_run_and_names_the_wait():
    async def main() -> None:
        await asyncio.sleep(0.01)
        time.sleep(0.2)

    with pytest.raises(AssertionError, match=r"held the loop \d+ ms wall: waited \d+ ms"):
        run_debug(main)


@pytest.mark.parametrize("speedup", [math.inf, 10.0])
def test_short_callbacks_pass(speedup):
    async def main() -> int:
        for _ in range(20):
            await asyncio.sleep(0.01)
        return 7

    assert run_debug(main, speedup=speedup) == 7


def test_a_callback_slowed_only_by_threads_holding_the_gil_passes():
    """Two Python threads spin while one callback computes for 30 ms of CPU: it waits for the GIL in many
    short hand-offs (each within the 5 ms switch interval), so its wall time is far over 50 ms with many
    voluntary context switches; the check that counted any voluntary switch failed this run. On a loaded machine
    the spinners may get no CPU during the callback (then it is not slowed at all): run again, up to 5 times,
    until the case is real; every run must pass."""
    stop = threading.Event()
    walls: list[float] = []

    def spin() -> None:
        while not stop.is_set():
            sum(range(100))

    async def main() -> None:
        await asyncio.sleep(0.01)
        w0, end = time.perf_counter(), time.thread_time() + 0.03
        while time.thread_time() < end:
            sum(range(100))
        walls.append(time.perf_counter() - w0)

    spinners = [threading.Thread(target=spin, daemon=True) for _ in range(2)]
    for t in spinners:
        t.start()
    try:
        for _ in range(5):
            run_debug(main)
            if walls[-1] >= SLOW_CALLBACK_WALL_S:
                break
    finally:
        stop.set()
        for t in spinners:
            t.join(5.0)
    assert walls[-1] >= SLOW_CALLBACK_WALL_S, walls  # the case is real: the callback was that slow on the wall


@pytest.mark.parametrize(
    "counters,held",
    [
        ((0.06, 0.01, 0.0, 1), False),  # under 50 ms wall: never judged
        ((0.2, 0.06, 0.0, 0), True),  # computed 60 ms
        ((0.2, 0.01, 0.0, 1), True),  # slept 190 ms in one wait (time.sleep, a blocking read)
        ((0.2, 0.01, 0.185, 1), False),  # descheduled 185 ms, then a short wait for the GIL
        ((0.2, 0.01, 0.05, 30), False),  # 140 ms of GIL hand-offs: 30 waits of under 5 ms each
        ((0.2, 0.01, 0.05, 3), True),  # 140 ms asleep in three waits: a blocking call
        ((0.107, 0.005, 0.0, 0), False),  # 100 ms unaccounted, never asleep (no voluntary switch): steal time
    ],
)
def test_judge_tells_our_code_from_the_machine(counters, held):
    wall, cpu, run_delay, voluntary = counters
    assert (judge(wall, cpu, run_delay, voluntary, SLOW_CALLBACK_WALL_S) is not None) is held
    assert LONG_WAIT_S < SLOW_CALLBACK_WALL_S / 2  # one long wait of a blocking call is always judged


def test_a_garbage_collection_inside_a_callback_is_set_aside_but_computing_still_counts():
    limit_s = 0.005
    heap: list[list[int]] = []
    took: list[float] = []

    async def collects() -> None:
        while len(heap) < 2_000_000:
            for _ in range(10):  # containers made over many short callbacks
                heap.extend([i] for i in range(10_000))
                await asyncio.sleep(0)
            t0 = time.perf_counter()
            gc.collect()  # a full pass over all of them, inside one callback
            took.append(time.perf_counter() - t0)
            if took[-1] >= 3 * limit_s:
                return

    async def computes() -> None:
        await asyncio.sleep(0)
        end = time.thread_time() + 4 * limit_s
        while time.thread_time() < end:
            pass

    with _CallbackTimer(limit_s) as timer:
        asyncio.run(collects())
    assert took[-1] >= 3 * limit_s and timer.gc_s[0] >= took[-1] * 0.9
    assert timer.held == [], timer.held
    heap.clear()
    with _CallbackTimer(limit_s) as timer:
        asyncio.run(computes())
    assert timer.held and "computed for" in timer.held[0]
