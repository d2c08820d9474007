"""pull=loop: `LoopPull` reads an inlet on the event loop (a fake inlet; a real one: tests/peers/test_bci_lsl.py)."""

from __future__ import annotations

import asyncio
import threading

import pytest

pytestmark = pytest.mark.needs("lsl")


class FakeInlet:
    def __init__(self) -> None:
        self.buffer: list[tuple[list, float]] = []
        self.lost = False
        self.pulls = 0

    def samples_available(self) -> int:
        return len(self.buffer)

    def pull_chunk(self, timeout: float, max_samples: int):
        from pylsl.util import LostError

        assert timeout == 0.0  # never blocks the loop
        self.pulls += 1
        if self.lost:
            raise LostError("the stream has been lost.")
        out, self.buffer = self.buffer[:max_samples], self.buffer[max_samples:]
        return [s for s, _ in out], [t for _, t in out]


class FakeReader:
    correction = 0.25


def _puller(inlet, got, events, lost, silence_s=5.0):
    from bci_adapters.lsl_inlet import LoopPull

    return LoopPull(
        inlet,
        threading.Event(),
        asyncio.get_running_loop(),
        FakeReader(),  # type: ignore[arg-type]  # only .correction is read
        on_sample=lambda s, t, c: got.append((s, t, c)),
        on_event=lambda k, d: events.append(k),
        on_lost=lost.append,
        silence_s=silence_s,
    )


async def test_a_sample_in_liblsl_is_taken_in_within_one_loop_pass():
    inlet, got, events, lost = FakeInlet(), [], [], []
    p = _puller(inlet, got, events, lost)
    p.poll()
    await asyncio.sleep(0)
    assert got == [] and inlet.pulls == 0  # nothing buffered, polled just now: no pull at all
    inlet.buffer = [(["up"], 10.0), (["down"], 10.1)]
    p.poll()  # what the loop does after its wait
    p.poll()  # a second wake-up before the drain ran schedules nothing more
    await asyncio.sleep(0)  # one pass: the drain runs
    assert got == [(["up"], 10.0, 0.25), (["down"], 10.1, 0.25)] and inlet.pulls == 1
    assert events == [] and lost == []


async def test_a_full_chunk_is_followed_by_another_pull_in_the_next_pass():
    inlet, got, events, lost = FakeInlet(), [], [], []
    p = _puller(inlet, got, events, lost)
    n = p.MAX_CHUNK + 3
    inlet.buffer = [([str(i)], float(i)) for i in range(n)]
    p.poll()
    await asyncio.sleep(0)
    await asyncio.sleep(0)
    assert [s[0][0] for s in got] == [str(i) for i in range(n)] and inlet.pulls == 2


async def test_a_lost_inlet_is_noticed_without_samples_reported_once_and_released():
    from bci_adapters.lsl_inlet import PULL_TIMEOUT_S

    inlet, got, events, lost = FakeInlet(), [], [], []
    p = _puller(inlet, got, events, lost)
    removed = []
    p.remove_poller = lambda: removed.append(1)
    inlet.lost = True
    p._last_pull -= PULL_TIMEOUT_S  # a lost inlet reports nothing available: pulled every PULL_TIMEOUT_S anyway
    p.poll()
    await asyncio.sleep(0)
    assert lost == ["inlet lost (outlet gone)"] and p.released.is_set() and removed == [1]
    p.poll()
    p.drain()
    p.stop()
    assert len(lost) == 1 and inlet.pulls == 1  # nothing more once released


async def test_silence_and_resumption_are_reported():
    inlet, got, events, lost = FakeInlet(), [], [], []
    p = _puller(inlet, got, events, lost, silence_s=0.5)
    p._last_sample -= 1.0
    p.drain()
    inlet.buffer = [(["up"], 1.0)]
    p.drain()
    assert events == ["silent", "resumed"] and len(got) == 1
