"""gcs.flight.control.ControlTask: the one task that steps the controller.

A BCI command only wakes it (`wake()`); the wake-up step reuses the last sample and reference, integrates the
loop time since the previous step and goes out at once; the next regular step integrates only what is left
of its vehicle dt (floored at MIN_DT_S), so the time integrated equals the time elapsed.
"""

from __future__ import annotations

import asyncio
import threading

import pytest

from controllers.trajectory import ReferenceGenerator, make_track
from gcs.core import clock
from gcs.core.topic import Topic
from gcs.core.types import BciCommand, ControlMode, Intent, Setpoint, VehicleState
from gcs.flight.control import MIN_DT_S, ControlTask
from gcs.flight.metrics import TrackingMetrics
from gcs.flight.pipeline import SharedControl
from gcs.flight.safety import SafetyConfig, SafetyEnvelope
from gcs.flight.topics import ControlStep, FlightFeed, FlightInfo


class _Session:
    """What the control task reads of a `VehicleSession`: the newest state and the fresh-sample event."""

    def __init__(self) -> None:
        self.state = VehicleState(t_s=0.0, pos_ned_m=(0.0, 0.0, -5.0))
        self.link_ok = True
        self.position_fresh = asyncio.Event()

    def sample(self, time_boot_ms: int) -> None:
        self.state = VehicleState(
            t_s=asyncio.get_running_loop().time(), time_boot_ms=time_boot_ms, pos_ned_m=(0.0, 0.0, -5.0)
        )
        self.position_fresh.set()


class _Streamer:
    def __init__(self) -> None:
        self.submitted: list[Setpoint] = []
        self.sent_now: list[float] = []

    def submit(self, sp: Setpoint) -> None:
        self.submitted.append(sp)

    def send_now(self) -> bool:
        self.sent_now.append(asyncio.get_running_loop().time())
        return True


class _Recording:
    """A controller that records who stepped it, when, and with which dt."""

    name = "recording"

    def __init__(self) -> None:
        self.calls: list[tuple[str, float, float]] = []  # (task name, t_s, dt_s)

    def step(self, t_s: float, dt_s: float, state: VehicleState, ref) -> ControlStep:
        self.calls.append((asyncio.current_task().get_name(), t_s, dt_s))
        return ControlStep(t_s, Setpoint(t_s=t_s, vel_ned_m_s=(1.0, 0.0, 0.0)))

    def reset(self, state: VehicleState) -> None:
        pass


def _feed(track) -> FlightFeed:
    env = SafetyEnvelope()
    return FlightFeed(
        FlightInfo("test", track, 1, SafetyConfig(), env.fence_margin_m),
        Topic(),
        Topic(),
        Topic(),
        Topic(),
        Topic(),
        Topic(),
        Topic(),
        Topic(),
        Topic(),
    )


def _task(controller) -> tuple[ControlTask, _Session, _Streamer, FlightFeed]:
    track = make_track("line", altitude_m=5.0)
    session, streamer, feed = _Session(), _Streamer(), _feed(track)
    task = ControlTask(
        controller,
        session,
        streamer,
        ReferenceGenerator(track, speed_m_s=3.0),
        SafetyEnvelope(),
        feed,
        TrackingMetrics(),
    )
    return task, session, streamer, feed


def test_a_wake_steps_at_once_from_the_control_task_and_time_adds_up():
    law = _Recording()
    control, session, streamer, feed = _task(law)

    async def main() -> None:
        loop = asyncio.get_running_loop()
        run = asyncio.create_task(control.run(), name="control")
        await asyncio.sleep(0.01)
        session.sample(1000)  # first sample: dt 0
        await asyncio.sleep(0.05)
        session.sample(1050)  # 50 ms later on the vehicle clock
        await asyncio.sleep(0.03)
        t_wake = loop.time()
        control.wake()  # a BCI command, 30 ms after the last step
        await asyncio.sleep(0.02)
        session.sample(1100)  # only 20 ms of this sample's 50 are new
        await asyncio.sleep(0.05)
        session.sample(1150)
        await asyncio.sleep(0.01)
        control.stop()
        run.cancel()
        with pytest.raises(asyncio.CancelledError):
            await run
        assert streamer.sent_now == [t_wake]  # the wake-up step left at once, at the command's time

    clock.run(main(), float("inf"))
    assert {name for name, _, _ in law.calls} == {"control"}  # stepped by the control task only
    assert [dt for _, _, dt in law.calls] == pytest.approx([0.0, 0.05, 0.03, 0.02, 0.05])
    assert control.steps == 5 and control.wake_steps == 1
    assert len(streamer.submitted) == 5
    assert feed.tracking.published == 4 and feed.control.published == 5  # wake-ups are not samples


def test_wake_ups_before_a_sample_and_the_floor():
    law = _Recording()
    control, session, _streamer, _ = _task(law)

    async def main() -> None:
        run = asyncio.create_task(control.run(), name="control")
        control.wake()  # before any step: nothing to step from
        await asyncio.sleep(0.01)
        assert law.calls == []
        session.sample(1000)
        await asyncio.sleep(0.02)
        control.wake()
        await asyncio.sleep(0.02)
        control.wake()
        await asyncio.sleep(0.0095)
        control.wake()  # 9.5 ms: together 49.5 of the next sample's 50 ms
        await asyncio.sleep(0.0005)
        session.sample(1050)
        await asyncio.sleep(0.01)
        control.stop()
        run.cancel()

    clock.run(main(), float("inf"))
    assert [dt for _, _, dt in law.calls] == pytest.approx([0.0, 0.02, 0.02, 0.0095, MIN_DT_S])


class _Ordered(_Recording):
    """Records its steps into a shared `order` list as well."""

    def __init__(self, order: list[str]) -> None:
        super().__init__()
        self.order = order

    def step(self, t_s: float, dt_s: float, state: VehicleState, ref) -> ControlStep:
        self.order.append("step")
        return super().step(t_s, dt_s, state, ref)


def test_a_wake_up_reaches_the_control_task_in_the_next_loop_pass():
    """wake() resolves the future the task awaits: the step runs in the loop's next pass, before anything a
    callback ready at the command's time schedules in turn (the sinks woken by the command's log entries)."""
    order: list[str] = []
    law = _Ordered(order)
    control, session, streamer, _ = _task(law)

    async def main() -> None:
        loop = asyncio.get_running_loop()
        run = asyncio.create_task(control.run(), name="control")
        await asyncio.sleep(0.01)
        session.sample(1000)
        await asyncio.sleep(0.03)
        order.clear()

        def ready_before() -> None:
            order.append("ready")
            loop.call_soon(order.append, "scheduled by it")

        loop.call_soon(ready_before)
        control.wake()
        await asyncio.sleep(0.01)
        assert order == ["ready", "step", "scheduled by it"]
        session.sample(1050)  # a sample still wakes it, once
        await asyncio.sleep(0.01)
        assert order.count("step") == 2
        control.stop()
        run.cancel()
        with pytest.raises(asyncio.CancelledError):
            await run
        control.wake()  # after the task: harmless, steps nothing
        await asyncio.sleep(0.01)
        assert order.count("step") == 2
        assert streamer.sent_now == [pytest.approx(0.04)]

    clock.run(main(), float("inf"))
    assert {name for name, _, _ in law.calls} == {"control"}


def test_a_wake_up_step_sends_before_it_publishes():
    law = _Recording()
    control, session, streamer, feed = _task(law)
    published_at_send: list[int] = []
    send0 = streamer.send_now

    def send_now() -> bool:
        published_at_send.append(feed.control.published)
        return send0()

    streamer.send_now = send_now  # type: ignore[method-assign]

    async def main() -> None:
        run = asyncio.create_task(control.run(), name="control")
        await asyncio.sleep(0.01)
        session.sample(1000)  # a regular step: published, nothing sent at once
        await asyncio.sleep(0.02)
        control.wake()
        await asyncio.sleep(0.01)
        control.stop()
        run.cancel()

    clock.run(main(), float("inf"))
    assert published_at_send == [1]  # the wake-up's setpoint left before its ControlStep was published
    assert feed.control.published == 2


def test_shared_control_push_says_when_a_command_changes_the_setpoint():
    track = make_track("line", altitude_m=5.0)
    ref = ReferenceGenerator(track, speed_m_s=3.0).at(0.0)
    state = VehicleState(t_s=10.0, pos_ned_m=(0.0, 0.0, -5.0))

    def cmd(t: float, intent: Intent) -> BciCommand:
        return BciCommand(t_s=t, intent=intent, confidence=0.9, source="test", label=intent.value)

    shared = SharedControl(ControlMode.SHARED, track=track)
    assert shared.push(cmd(10.0, Intent.FORWARD), 10.0) is True  # a new intent
    assert shared.push(cmd(10.5, Intent.FORWARD), 10.5) is False  # a repeat only refreshes it
    assert shared.push(cmd(10.6, Intent.LEFT), 10.6) is True
    brain = SharedControl(ControlMode.BRAIN, track=track)
    assert brain.push(cmd(10.0, Intent.UP), 10.0) and brain.push(cmd(10.5, Intent.UP), 10.5)  # every decision
    auto = SharedControl(ControlMode.AUTO, track=track)
    assert auto.push(cmd(10.0, Intent.UP), 10.0) is False  # the assistant ignores the operator
    assert auto.filter.log.count("accepted") == 1  # ... but the command is counted
    step = shared.step(10.7, 0.05, state, ref)
    assert step.bci is not None and step.bci.intent is Intent.LEFT
    assert step.authority is not None and step.authority.t_s == 10.7  # on the session clock, not the law's
    assert step.gains is not None and len(step.gains.kp) == 3
    assert shared.ticks == 1


def test_the_bci_pump_never_steps_the_law():
    """A shared-control flight on the mock: every controller step runs in the control task."""
    from bci_adapters.sim import SimOperatorAdapter
    from bci_adapters.sim_operator import OperatorConfig
    from gcs.flight.build import BciSpec, SharedControlSpec
    from tests.support.mock import fly_on_mock

    stepped_by: set[str] = set()
    lock = threading.Lock()
    operator = OperatorConfig(accuracy=0.9, period_s=0.5, latency_s=0.2, seed=3)
    config = {
        "track": "line",
        "track_dims": {"length_m": 40.0},
        "speed_m_s": 3.0,
        "control": "shared",
        "heartbeat_timeout_s": 10.0,
        "ready_timeout_s": 60.0,
    }

    async def count_steppers(flight, vehicle):  # runs before the track phase creates the control task
        controller = flight.control.controller
        step0 = controller.step

        def step(*args):
            with lock:
                stepped_by.add(asyncio.current_task().get_name())
            return step0(*args)

        controller.step = step

    result, flight, _ = clock.run(
        fly_on_mock(
            config,
            "px4",
            1,
            control=SharedControlSpec(ControlMode.SHARED),
            bci=BciSpec(adapter=lambda ctx: SimOperatorAdapter(operator, ctx)),
            during=count_steppers,
            boot_to_armable_s=0.5,
        ),
        float("inf"),
    )
    assert result.completed, result.exit_reason
    assert stepped_by == {"control"}
    assert flight.control.wake_steps >= 1 and flight.streamer.immediate_sends >= 1
    assert flight.control.controller.ticks == flight.control.steps == result.samples + flight.control.wake_steps
