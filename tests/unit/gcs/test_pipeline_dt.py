"""gcs.flight.pipeline.SharedControl: an extra step on a command arrival does not double-count time."""
from __future__ import annotations

import pytest

from bci_adapters.hygiene import CommandFilter
from controllers.trajectory import make_track
from gcs.flight.pipeline import MIN_DT_S, SharedControl
from gcs.core.types import BciCommand, Intent, VehicleState


class _Streamer:
    def __init__(self) -> None:
        self.submitted = []

    def submit(self, sp) -> None:  # type: ignore[no-untyped-def]
        self.submitted.append(sp)


def _law(mode: str = "brain") -> tuple[SharedControl, list[float]]:
    track = make_track("line", altitude_m=5.0)
    law = SharedControl(mode, track=track, command_filter=CommandFilter())
    dts: list[float] = []
    inner = law.law.step

    def spy(state, ref, pos, vel, yaw, bci, dt_s, **kw):  # type: ignore[no-untyped-def]
        dts.append(dt_s)
        return inner(state, ref, pos, vel, yaw, bci, dt_s, **kw)

    law.law.step = spy  # type: ignore[method-assign]
    law.streamer = _Streamer()
    return law, dts


def _state() -> VehicleState:
    return VehicleState(t_s=0.0, pos_ned_m=(0.0, 0.0, -5.0), vel_ned_m_s=(0.0, 0.0, 0.0), yaw_rad=0.0)


def _cmd(t: float, intent: Intent) -> BciCommand:
    return BciCommand(t_s=t, intent=intent, confidence=0.9, source="test", label=intent.value)


def test_extra_step_time_is_taken_off_the_next_regular_step():
    law, dts = _law()
    from controllers.trajectory import ReferenceGenerator
    ref = ReferenceGenerator(law.law.track, speed_m_s=3.0).at(0.0)
    law.step(10.00, 0.05, _state(), ref)
    law.on_command(_cmd(10.03, Intent.FORWARD), 10.03)          # extra step: 30 ms since the last step
    law.step(10.05, 0.05, _state(), ref)                         # vehicle says 50 ms: only 20 ms are new
    law.step(10.10, 0.05, _state(), ref)                         # back to normal
    assert dts == pytest.approx([0.05, 0.03, 0.02, 0.05])
    assert sum(dts) == pytest.approx(0.15)                       # time integrated == time elapsed
    assert len(law.streamer.submitted) == 1 and law.extra_steps == 1


def test_two_extra_steps_and_the_floor():
    law, dts = _law()
    from controllers.trajectory import ReferenceGenerator
    ref = ReferenceGenerator(law.law.track, speed_m_s=3.0).at(0.0)
    law.step(1.00, 0.05, _state(), ref)
    law.on_command(_cmd(1.02, Intent.FORWARD), 1.02)
    law.on_command(_cmd(1.04, Intent.LEFT), 1.04)
    law.step(1.05, 0.05, _state(), ref)
    assert dts == pytest.approx([0.05, 0.02, 0.02, 0.01])
    # a command right before the sample, stamped in loop time that ran ahead of the vehicle's clock
    law.on_command(_cmd(1.101, Intent.RIGHT), 1.101)
    law.step(1.10, 0.05, _state(), ref)
    assert dts[-2] == pytest.approx(0.051) and dts[-1] == pytest.approx(MIN_DT_S)
