"""The control task: the one task that steps the flight's controller.

Owns: `FlightController` (what the task steps: `step(t_s, dt_s, state, ref) -> ControlStep`, `reset(state)` on
(re-)engagement for a bumpless transfer), the `AutopilotBaseline` controller, and `ControlTask`, which steps it
on every fresh position sample (dt and reference time from the vehicle's `time_boot_ms`) and at once when
`wake()` says an operator command changed what the vehicle should do. A wake-up step reuses the last sample
and reference, integrates the loop time since the previous step, and goes out at once (`streamer.submit` +
`send_now`); the next regular step integrates only what is left of its vehicle dt (never below MIN_DT_S), so
the time integrated equals the time elapsed. Each regular step also yields the one `TrackingError` the
summary, the sinks and the experiment share; every step publishes a `ControlStep` and its authority.
The task ends when the track is done (or `duration_s` is reached) and holds the vehicle where it is.
Must not: read clocks other than the loop's, encode MAVLink, clamp setpoints, or be stepped from elsewhere.
"""

from __future__ import annotations

import asyncio
import logging
from collections.abc import Callable
from typing import Protocol

from controllers.trajectory import Reference, ReferenceGenerator
from gcs.core.types import Setpoint, VehicleState
from gcs.flight.metrics import TrackingMetrics, tracking_error
from gcs.flight.safety import SafetyEnvelope
from gcs.flight.streamer import SetpointStreamer
from gcs.flight.topics import ControlStep, FlightFeed

log = logging.getLogger(__name__)

MIN_DT_S = 1e-3  # floor of a step's dt (a wake-up step right before a regular one)
SAMPLE_WAIT_S = 0.2  # step anyway after this long without a sample (the first step; a stopped stream)
OVERTIME_S = 120.0  # with an end condition: how long the flight goes on after the reference has ended


class FlightController(Protocol):
    """What the control task steps. `t_s` session clock (stamp the setpoint with it), `dt_s` the time to
    integrate (0 on the first step), `ref` the reference now."""

    name: str

    def step(self, t_s: float, dt_s: float, state: VehicleState, ref: Reference) -> ControlStep: ...

    def reset(self, state: VehicleState) -> None: ...


class AutopilotBaseline:
    """The `autopilot` control mode: reference position + velocity feed-forward + path heading."""

    name = "autopilot"

    def step(self, t_s: float, dt_s: float, state: VehicleState, ref: Reference) -> ControlStep:
        return ControlStep(
            t_s, Setpoint(t_s=t_s, pos_ned_m=ref.pos_ned_m, vel_ned_m_s=ref.vel_ned_m_s, yaw_rad=ref.yaw_rad)
        )

    def reset(self, state: VehicleState) -> None:
        pass


class ControlTask:
    """Run `run()` once offboard/GUIDED is engaged; `wake()` from the BCI pump; `stop()` before cancelling."""

    def __init__(
        self,
        controller: FlightController,
        session,
        streamer: SetpointStreamer,
        reference: ReferenceGenerator,
        envelope: SafetyEnvelope,
        feed: FlightFeed,
        metrics: TrackingMetrics,
        duration_s: float | None = None,
        end_condition: Callable[[], bool] | None = None,
    ) -> None:
        self.controller = controller
        self.session = session
        self.streamer = streamer
        self.reference = reference
        self.envelope = envelope
        self.feed = feed
        self.metrics = metrics
        self.duration_s = duration_s
        # the track counts as finished only when this says so (e.g. the vehicle itself flew the whole lap); the
        # flight then goes on for at most OVERTIME_S after the reference has ended
        self.end_condition = end_condition
        self.steps = 0
        self.wake_steps = 0
        self._wake = asyncio.Event()
        self._waiter: asyncio.Future[None] | None = None  # what `_wait` awaits now (wake() resolves it)
        self._stopped = False
        self._last: tuple[float, VehicleState, Reference] | None = None  # (t_s, sample, reference) of the last step
        self._woken_dt_s = 0.0  # time integrated by wake-up steps since the last regular step
        self._ref_done_t: float | None = None

    def wake(self) -> None:
        """Step now, on the last sample (an operator command changed what the vehicle should do): the task
        runs in the loop's next pass (not the third), before anything the callbacks ready then schedule in turn."""
        self._wake.set()
        if self._waiter is not None and not self._waiter.done():
            self._waiter.set_result(None)

    def stop(self) -> None:
        """Never submit again, even if a cancellation were lost on its way in."""
        self._stopped = True

    def reset(self, state: VehicleState) -> None:
        self.controller.reset(state)

    async def run(self) -> None:
        """Step on every new position sample; reference time = vehicle time since the first one."""
        s = self.session
        loop = asyncio.get_running_loop()
        t0_boot_ms: int | None = None
        last_boot_ms: int | None = None
        s.position_fresh.clear()
        deadline = loop.time() + SAMPLE_WAIT_S
        while True:
            await self._wait(deadline)
            if self._stopped:
                return
            if self._wake.is_set():
                self._wake.clear()
                self._wake_step(loop.time())
                if not s.position_fresh.is_set() and loop.time() < deadline:
                    continue
            s.position_fresh.clear()
            deadline = loop.time() + SAMPLE_WAIT_S
            state = s.state
            if not s.link_ok or (last_boot_ms is not None and state.time_boot_ms <= last_boot_ms):
                continue  # nothing new (or a reboot: the supervisor ends the flight)
            if t0_boot_ms is None:
                t0_boot_ms = last_boot_ms = state.time_boot_ms
                self.controller.reset(state)
            dt_s = (state.time_boot_ms - last_boot_ms) / 1000.0 if last_boot_ms is not None else 0.0
            if self._woken_dt_s > 0:
                dt_s = max(MIN_DT_S, dt_s - self._woken_dt_s)
                self._woken_dt_s = 0.0
            last_boot_ms = state.time_boot_ms
            t_ref = (state.time_boot_ms - t0_boot_ms) / 1000.0
            ref = self.reference.at(t_ref)
            now = loop.time()
            self._step(now, dt_s, state, ref)
            self.feed.reference.publish(ref)
            err = tracking_error(self.feed.info.track, state, ref, now, t_ref)
            self.feed.tracking.publish(err)
            self.metrics.add(err)
            if self.duration_s is not None and t_ref >= self.duration_s:
                return
            if self.duration_s is None and ref.done:
                if self.end_condition is None or self.end_condition():
                    return self._hold_here(state)
                if self._ref_done_t is None:
                    self._ref_done_t = t_ref
                if t_ref - self._ref_done_t >= OVERTIME_S:
                    log.warning("track not finished %.0f s after the reference ended: ending the flight", OVERTIME_S)
                    return self._hold_here(state)

    async def _wait(self, deadline: float) -> None:
        """Until a fresh position sample, a wake-up or `deadline` (loop time), whichever comes first.

        One future, awaited directly: `wake()` resolves it itself, so the task runs in the loop's very next pass
        (through an Event and asyncio.wait a wake-up took three passes, each running whatever else was ready,
        e.g. the sinks reading the command's log entries). A sample and the deadline resolve it as asyncio.wait
        did (a task waiting on the Event, a `call_later` timer), so their timing is what it was. A plain future,
        not wait_for: Python 3.11's wait_for swallows a cancellation that arrives in the same loop pass as a new
        sample, and the loop then flew on to the end of the track after a landing was asked for (seen under
        load in the keyboard 'q' test)."""
        fresh = self.session.position_fresh
        if fresh.is_set() or self._wake.is_set():
            return
        loop = asyncio.get_running_loop()
        waiter: asyncio.Future[None] = loop.create_future()

        def release(*_: object) -> None:
            if not waiter.done():
                waiter.set_result(None)

        sample = asyncio.ensure_future(fresh.wait())
        sample.add_done_callback(release)
        timer = loop.call_later(max(0.0, deadline - loop.time()), release)
        self._waiter = waiter
        try:
            await waiter
        finally:
            self._waiter = None
            timer.cancel()
            sample.cancel()

    def _wake_step(self, now: float) -> None:
        """The immediate step for an operator command: the last sample and reference, dt = time since the
        last step; it leaves at once."""
        if self._last is None:
            return  # nothing to step from yet: the first sample will
        t_last, state, ref = self._last
        dt_s = max(MIN_DT_S, now - t_last)
        self._woken_dt_s += dt_s
        self.wake_steps += 1
        self._step(now, dt_s, state, ref, send_now=True)

    def _step(self, now: float, dt_s: float, state: VehicleState, ref: Reference, *, send_now: bool = False) -> None:
        """Step once and submit the setpoint; `send_now` (a wake-up): it leaves before anything is published."""
        step = self.controller.step(now, dt_s, state, ref)
        self._last = (now, state, ref)
        self.steps += 1
        self.streamer.submit(step.setpoint)
        if send_now:
            self.streamer.send_now()
        self.feed.control.publish(step)
        if step.authority is not None:
            self.feed.authority.publish(step.authority)

    def _hold_here(self, state: VehicleState) -> None:
        """The track is over: hold where we are until the landing starts (no stale-setpoint alarm)."""
        self.streamer.submit(self.envelope.hold_setpoint(asyncio.get_running_loop().time(), state))
