"""LslAdapter.deliver_to: decoded commands go straight to a receiver in the loop callback that decoded them
(what BciPump uses); what was queued before is handed over first, in order; None goes back to the queue. The
samples are fed to the adapter's loop side as its inlet thread or loop pull would (a real stream:
tests/peers/test_bci_lsl.py)."""

from __future__ import annotations

import asyncio

import pytest

from bci_adapters.lsl import LslAdapter
from bci_adapters.lsl_decode import CF_STRING, SampleDecoder
from gcs.core.types import BciCommand, Intent

pytestmark = pytest.mark.needs("lsl")


def _open(adapter: LslAdapter) -> None:
    """What __aenter__ sets up on the loop, without the thread that would resolve a stream."""
    adapter._loop = asyncio.get_running_loop()
    adapter._queue = asyncio.Queue()
    adapter._decoder = SampleDecoder(CF_STRING, 1, [], None, None)


def _sample(adapter: LslAdapter, label: str) -> None:
    import pylsl

    adapter._on_sample([label], pylsl.local_clock(), 0.0)


async def test_queued_commands_are_handed_over_first_then_each_one_in_its_own_callback():
    adapter = LslAdapter(stream_name="x")
    _open(adapter)
    got: list[Intent] = []
    _sample(adapter, "up")
    _sample(adapter, "down")
    assert adapter._queue is not None and adapter._queue.qsize() == 2
    adapter.deliver_to(lambda cmd: got.append(cmd.intent))
    assert got == [Intent.UP, Intent.DOWN] and adapter._queue.empty()  # in order, before anything new
    _sample(adapter, "left")
    assert got[-1] is Intent.LEFT and adapter._queue.empty()  # no queue, no loop pass
    _sample(adapter, "no such class")  # dropped and counted as before, not delivered
    assert len(got) == 3 and adapter.unknown == 1
    adapter.deliver_to(None)
    _sample(adapter, "right")
    assert len(got) == 3 and adapter._queue.qsize() == 1


async def test_the_end_of_the_source_stays_in_the_queue_for_commands():
    adapter = LslAdapter(stream_name="x")
    _open(adapter)
    _sample(adapter, "up")
    await adapter._shutdown()  # the source ended: None after the command
    got: list[BciCommand] = []
    adapter.deliver_to(got.append)
    assert [c.intent for c in got] == [Intent.UP]
    assert [c async for c in adapter.commands()] == []  # ends at once: the end was kept
    adapter.deliver_to(got.append)
    _sample(adapter, "down")  # a late sample (posted by the thread before it stopped) goes to a receiver set now
    assert len(got) == 2


async def test_shutting_down_lets_go_of_the_receiver():
    adapter = LslAdapter(stream_name="x")
    _open(adapter)
    got: list[BciCommand] = []
    adapter.deliver_to(got.append)
    await adapter._shutdown()
    _sample(adapter, "up")  # a sample the thread posted before it stopped
    assert got == [] and adapter._queue is not None and adapter._queue.qsize() == 2  # the end, then it
