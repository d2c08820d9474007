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
