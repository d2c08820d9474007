"""gcs.flight.pipeline.BciPump: commands that change the setpoint wake the control task; while it runs on a
real-time loop the GIL switch interval is BCI_SWITCH_INTERVAL_S (restored after), on virtual time untouched."""

from __future__ import annotations

import asyncio
import sys

import pytest

from gcs.core import clock
from gcs.core.topic import Topic
from gcs.core.types import BciCommand, ControlMode, Intent
from gcs.flight.pipeline import BCI_SWITCH_INTERVAL_S, BciPump, SharedControl
from gcs.flight.topics import FlightPhase


class _Adapter:
    """Two commands, noting the switch interval the pump runs them under."""

    name = "fake"

    def __init__(self) -> None:
        self.intervals: list[float] = []
        self.open = False

    async def __aenter__(self) -> _Adapter:
        self.open = True
        return self

    async def __aexit__(self, *exc: object) -> None:
        self.open = False

    async def commands(self):
        now = asyncio.get_running_loop().time()
        for intent in (Intent.UP, Intent.DOWN):
            self.intervals.append(sys.getswitchinterval())
            yield BciCommand(t_s=now, intent=intent, confidence=0.9, source="fake", label=intent.value)


def _pump_once(speedup: float) -> tuple[_Adapter, list[None], float]:
    adapter = _Adapter()
    woken: list[None] = []
    phase: Topic[FlightPhase] = Topic()
    phase.publish(FlightPhase.TRACK)

    async def main() -> float:
        pump = BciPump(adapter, SharedControl(ControlMode.BRAIN), lambda: woken.append(None), phase, lambda _: None)
        task = asyncio.create_task(pump.run())
        while len(adapter.intervals) < 2 or len(woken) < 2:
            await asyncio.sleep(0.001)
        during = sys.getswitchinterval()
        task.cancel()
        with pytest.raises(asyncio.CancelledError):
            await task
        return during

    during = clock.run(main(), speedup)
    return adapter, woken, during


def test_the_pump_runs_a_real_time_source_at_a_short_switch_interval_and_restores_it():
    before = sys.getswitchinterval()
    assert before > BCI_SWITCH_INTERVAL_S  # CPython's default, 5 ms
    adapter, woken, during = _pump_once(1.0)
    assert adapter.intervals == [BCI_SWITCH_INTERVAL_S] * 2 and during == BCI_SWITCH_INTERVAL_S
    assert len(woken) == 2  # brain mode: every decision wakes the control task
    assert not adapter.open and sys.getswitchinterval() == before


def test_on_virtual_time_the_switch_interval_is_left_alone():
    before = sys.getswitchinterval()
    adapter, woken, during = _pump_once(float("inf"))
    assert adapter.intervals == [before] * 2 and during == before and len(woken) == 2
    assert sys.getswitchinterval() == before


def test_a_switch_interval_set_by_someone_else_meanwhile_is_kept():
    before = sys.getswitchinterval()
    phase: Topic[FlightPhase] = Topic()
    phase.publish(FlightPhase.TRACK)
    adapter = _Adapter()

    async def main() -> None:
        pump = BciPump(adapter, SharedControl(ControlMode.BRAIN), lambda: None, phase, lambda _: None)
        task = asyncio.create_task(pump.run())
        while len(adapter.intervals) < 2:
            await asyncio.sleep(0.001)
        sys.setswitchinterval(0.002)  # the application's own choice, while the pump runs
        task.cancel()
        with pytest.raises(asyncio.CancelledError):
            await task

    try:
        clock.run(main(), 1.0)
        assert sys.getswitchinterval() == 0.002
    finally:
        sys.setswitchinterval(before)


class _DirectAdapter:
    """An adapter that can hand its commands to a receiver (`deliver_to`, as the LSL adapter does); what it
    made before a receiver was set waits in its queue for `commands()`."""

    name = "direct"

    def __init__(self) -> None:
        self.queue: asyncio.Queue[BciCommand | None] = asyncio.Queue()
        self.receiver = None
        self.receivers: list[object] = []

    async def __aenter__(self) -> _DirectAdapter:
        return self

    async def __aexit__(self, *exc: object) -> None:
        pass

    def deliver_to(self, receiver) -> None:
        self.receivers.append(receiver)
        self.receiver = receiver

    def make(self, intent: Intent) -> None:
        """What the adapter's loop callback does with a decoded sample."""
        cmd = BciCommand(
            t_s=asyncio.get_running_loop().time(), intent=intent, confidence=0.9, source="direct", label=intent.value
        )
        if self.receiver is not None:
            self.receiver(cmd)
        else:
            self.queue.put_nowait(cmd)

    async def commands(self):
        while (cmd := await self.queue.get()) is not None:
            yield cmd


def test_a_direct_adapters_command_wakes_the_control_task_in_the_callback_that_made_it():
    adapter = _DirectAdapter()
    woken: list[Intent] = []
    phase: Topic[FlightPhase] = Topic()
    control = SharedControl(ControlMode.BRAIN)

    async def main() -> None:
        pump = BciPump(adapter, control, lambda: woken.append(control.filter.current(0.0).intent), phase, print)
        task = asyncio.create_task(pump.run())
        adapter.make(Intent.UP)  # before the pump runs: queued, handled by its task
        await asyncio.sleep(0.01)
        assert adapter.receiver is not None and pump.deliver is adapter.receiver
        assert woken == []  # not on the track yet: only filtered
        phase.publish(FlightPhase.TRACK)
        adapter.make(Intent.DOWN)
        assert woken == [Intent.DOWN]  # handled and woken inside make(): no loop pass, no task in between
        adapter.make(Intent.UP)
        assert woken == [Intent.DOWN, Intent.UP]
        adapter.deliver_to(None)  # the adapter's queue again (PathSwitch's "previous"): the pump's task reads it
        adapter.make(Intent.DOWN)
        assert len(woken) == 2
        await asyncio.sleep(0.01)
        assert woken[-1] is Intent.DOWN and len(woken) == 3
        task.cancel()
        with pytest.raises(asyncio.CancelledError):
            await task
        assert adapter.receiver is None and pump.deliver is None  # nothing is handed to a pump that ended

    clock.run(main(), float("inf"))
    assert control.bci_commands_received == 4


def test_an_error_in_a_direct_command_ends_the_pump_with_it_and_nothing_after_is_handled():
    adapter = _DirectAdapter()
    phase: Topic[FlightPhase] = Topic()
    phase.publish(FlightPhase.TRACK)
    control = SharedControl(ControlMode.BRAIN)
    calls: list[Intent] = []

    def push(cmd: BciCommand, now_s: float) -> bool:
        calls.append(cmd.intent)
        raise RuntimeError("filter broke")

    control.push = push  # type: ignore[method-assign]  # a broken filter

    async def main() -> None:
        pump = BciPump(adapter, control, lambda: None, phase, print)
        task = asyncio.create_task(pump.run())
        await asyncio.sleep(0.01)
        adapter.make(Intent.UP)  # raises nothing here: the error belongs to the pump's task
        adapter.make(Intent.DOWN)
        with pytest.raises(RuntimeError, match="filter broke"):
            await task
        assert adapter.receiver is None

    clock.run(main(), float("inf"))
    assert calls == [Intent.UP]


def test_with_a_recorder_the_commands_go_through_its_tap_not_direct():
    adapter = _DirectAdapter()
    phase: Topic[FlightPhase] = Topic()
    phase.publish(FlightPhase.TRACK)
    woken: list[None] = []

    class _Recorder:
        def __init__(self) -> None:
            self.written: list[Intent] = []
            self.closed = False

        async def tap(self, commands):
            async for cmd in commands:
                self.written.append(cmd.intent)
                yield cmd

        def close(self) -> None:
            self.closed = True

    recorder = _Recorder()

    async def main() -> None:
        pump = BciPump(adapter, SharedControl(ControlMode.BRAIN), lambda: woken.append(None), phase, print, recorder)
        task = asyncio.create_task(pump.run())
        await asyncio.sleep(0.01)
        adapter.make(Intent.UP)
        await asyncio.sleep(0.01)
        task.cancel()
        with pytest.raises(asyncio.CancelledError):
            await task

    clock.run(main(), float("inf"))
    assert adapter.receivers == [] and recorder.written == [Intent.UP] and len(woken) == 1 and recorder.closed
