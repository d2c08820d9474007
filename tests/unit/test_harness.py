"""The flight tests' loop-blocking check itself: it must catch a sleeping or CPU-bound callback on both clocks."""

from __future__ import annotations

import asyncio
import math
import time

import pytest

from tests.support.harness import run_debug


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


@pytest.mark.parametrize("speedup", [math.inf, 1.0, 10.0])
@pytest.mark.parametrize("make", [_blocks_with_sleep, _burns_cpu])
def test_a_callback_holding_the_loop_fails_the_run(make, speedup):
    with pytest.raises(AssertionError, match="held the loop"):
        run_debug(make(), speedup=speedup)


@pytest.mark.parametrize("speedup", [math.inf, 10.0])
def test_short_callbacks_pass(speedup):
    async def main() -> int:
        for _ in range(20):
            await asyncio.sleep(0.01)
        return 7

    assert run_debug(main, speedup=speedup) == 7
