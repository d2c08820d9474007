"""Shared-control wiring for a flight: BCI adapter -> hygiene -> control law, and the BCI pump task.

Owns: `SharedControl`, the `gcs.flight.control.FlightController` that runs `controllers.shared.ControlLaw`
(brain, auto, fixed, shared, blend, autopilot) with the operator's current, hygiene-filtered command and
reports each step as a typed `ControlStep` (authority on the session clock, the assistant's gains, the command
it acted on); `BciPump`, the task that reads the adapter (through the optional `--record` writer) into the
hygiene filter and wakes the control task when a command changes what the vehicle should do (a BCI command
never waits for the next sample or stream tick — but only the control task steps the law); an adapter that
offers `deliver_to` (LSL) hands each command over in the loop callback that decoded it, no queue and no task
pass in between (unless a `--record` writer taps the stream); with CPython's GIL
switch interval at BCI_SWITCH_INTERVAL_S while it runs on a real-time loop; the BCI's `land`
(a GCS action, not a setpoint); and the shared-control figures of the flight summary
(`bci_commands_received`, `bci_authority_fraction`, `switches`, `arbiter`).
Must not: encode MAVLink, clamp (gcs.flight.safety does), step the law outside the control task, read
clocks other than the loop's.
"""

from __future__ import annotations

import asyncio
import contextlib
import logging
import math
import sys
from collections.abc import AsyncIterator, Callable, Iterator, Mapping
from typing import Any, cast

from bci_adapters.hygiene import ACCEPTED, GATED, RECEIVED, CommandFilter
from controllers.arbiter import SwitchAdapt, SwitchJudge
from controllers.shared import ControlConfig, ControlLaw, ControlLawState
from controllers.trajectory import Reference
from gcs.core.clock import speedup_of
from gcs.core.errors import FlightError, UserError
from gcs.core.topic import Topic
from gcs.core.types import Authority, BciCommand, ControlMode, Intent, Setpoint, Vec3, VehicleState
from gcs.flight.topics import ControlStep, FlightPhase, PidGains

log = logging.getLogger(__name__)

NOMINAL_DT_S = 1.0 / 30.0  # used for the very first step, before two vehicle stamps exist
LAND_CONFIRMATIONS = 2  # a decoder (not the keyboard) must say LAND this many times ...
LAND_CONFIRM_S = 2.0  # ... within this many seconds before the flight lands
_NO_BCI_MODES = (ControlMode.AUTO, ControlMode.FIXED, ControlMode.AUTOPILOT)
# CPython's GIL switch interval while a BCI source feeds a real-time flight (default 5 ms): a thread woken with
# a sample (the LSL inlet's), or the loop woken by it, waits at most about this long for the GIL while another
# thread runs Python (Rerun's writer flushing, the inlet thread), instead of up to 5 ms (docs/performance.md §1)
BCI_SWITCH_INTERVAL_S = 0.0005


@contextlib.contextmanager
def bci_switch_interval(loop: asyncio.AbstractEventLoop) -> Iterator[None]:
    """At most BCI_SWITCH_INTERVAL_S as the GIL switch interval for the block, on a real-time or scaled loop
    (virtual time has no thread to wait for); the interval before is restored after, unless someone else
    changed it meanwhile."""
    before = sys.getswitchinterval()
    if not math.isfinite(speedup_of(loop)) or before <= BCI_SWITCH_INTERVAL_S:
        yield
        return
    sys.setswitchinterval(BCI_SWITCH_INTERVAL_S)
    try:
        yield
    finally:
        if sys.getswitchinterval() == BCI_SWITCH_INTERVAL_S:
            sys.setswitchinterval(before)


def _gains(diagnostics: Mapping[str, Any]) -> PidGains | None:
    """The assistant's (kp, ki, kd) per axis from `controllers.fuzzy_pid` diagnostics, when it ran."""
    assistant = diagnostics.get("assistant")
    if not isinstance(assistant, Mapping):
        return None
    # the assistant reports one gain per NED axis: three floats each
    return PidGains(
        kp=cast(Vec3, tuple(map(float, assistant["kp"]))),
        ki=cast(Vec3, tuple(map(float, assistant["ki"]))),
        kd=cast(Vec3, tuple(map(float, assistant["kd"]))),
    )


class SharedControl:
    """A `gcs.flight.control.FlightController` around the pure `controllers.shared.ControlLaw`.

    `fence_margin`: metres inside the geofence at a position (the envelope's `fence_margin_m`), for the
    arbiters' fence score; None = the law's own `fence_radius_m` cylinder.
    """

    def __init__(
        self,
        mode: ControlMode | str,
        config: ControlConfig | None = None,
        track: Any = None,
        command_filter: CommandFilter | None = None,
        fence_margin: Callable[[Vec3], float] | None = None,
    ) -> None:
        self.law = ControlLaw(mode, config or ControlConfig(), track)
        self.mode = self.law.mode
        self.name = str(self.mode)
        self.filter = command_filter or CommandFilter()
        self.fence_margin = fence_margin
        self.state: ControlLawState | None = None
        self.ticks = 0
        self.brain_alpha_sum = 0.0
        self.switches = 0
        self.switches_on_prediction = 0
        self.adaptation_sum = 0.0  # switching.adapt = reliability: the adaptation level, summed over ticks

    # ---- the FlightController protocol --------------------------------------------------------------------
    def step(self, t_s: float, dt_s: float, state: VehicleState, ref: Reference) -> ControlStep:
        if not dt_s > 0:
            dt_s = NOMINAL_DT_S
        if self.state is None:
            self.state = self.law.initial_state(state.yaw_rad)
        bci = self.filter.current(t_s)
        margin = self.fence_margin(state.pos_ned_m) if self.fence_margin is not None else None
        self.state, out = self.law.step(
            self.state, ref, state.pos_ned_m, state.vel_ned_m_s, state.yaw_rad, bci, dt_s, fence_margin_m=margin
        )
        auth = out.authority
        self.ticks += 1
        self.brain_alpha_sum += float(auth.alpha)
        self.adaptation_sum += float(auth.extra.get("adaptation", 0.0))
        if auth.extra.get("switched"):
            self.switches += 1
            self.switches_on_prediction += int(bool(auth.extra.get("on_prediction")))
            log.info("authority -> %s (score %.2f: %s)", auth.holder, auth.score, auth.reason)
        sp = Setpoint(
            t_s=t_s,
            pos_ned_m=out.pos_ned_m,
            vel_ned_m_s=out.vel_ned_m_s,
            acc_ned_m_s2=out.acc_ned_m_s2,
            yaw_rad=out.yaw_rad,
            yaw_rate_rad_s=out.yaw_rate_rad_s,
        )
        return ControlStep(
            t_s,
            sp,
            Authority(t_s, auth.alpha, auth.holder, auth.score, auth.reason, auth.extra),
            _gains(out.diagnostics),
            bci,
        )

    def reset(self, state: VehicleState) -> None:
        """Re-engagement after a link loss: the law goes on from its own state (its arbiter and integrators
        judge the vehicle where it is)."""

    # ---- BCI input ----------------------------------------------------------------------------------------
    def push(self, cmd: BciCommand, now_s: float) -> bool:
        """Filter one operator command. True when it became current and changes what the vehicle should do,
        so the control task should step at once (a repeat of the current intent only refreshes it, except for
        the brain alone, where every decision counts)."""
        before = self.filter.current(now_s)
        if not self.filter.push(cmd, now_s) or self.mode in _NO_BCI_MODES:
            return False
        return not (before is not None and before.intent == cmd.intent and self.mode is not ControlMode.BRAIN)

    # ---- summary ------------------------------------------------------------------------------------------
    @property
    def bci_authority_fraction(self) -> float:
        return self.brain_alpha_sum / self.ticks if self.ticks else 0.0

    @property
    def bci_commands_received(self) -> int:
        return self.filter.log.count("received")

    def summary_fields(self) -> dict[str, Any]:
        return {
            "bci_commands_received": self.bci_commands_received,
            "bci_authority_fraction": self.bci_authority_fraction,
            "switches": self.switches,
            "bci_hygiene": self.filter.log.summary(),
            "arbiter": self.arbiter_fields(),
        }

    def arbiter_fields(self) -> dict[str, Any] | None:
        """shared: how the switching arbiter judged (its options) and the switches the prediction decided."""
        if self.mode is not ControlMode.SHARED:
            return None
        sw = self.law.config.switching
        adapting = sw.adapt is SwitchAdapt.RELIABILITY
        rel = self.state.reliability if adapting and self.state is not None else None
        return {
            "judge": str(sw.judge),
            "horizon_s": sw.horizon_s if sw.judge is SwitchJudge.PREDICTED else None,
            "handover_ramp_s": sw.handover_ramp_s,
            "switches_on_prediction": self.switches_on_prediction,
            "adapt": str(sw.adapt),
            # adapt = reliability: the operator's estimated reliability at the end, the commands judged and how
            # many led out, and the mean adaptation level over the flight (0 = as configured, 1 = fully adapted)
            "reliability": rel.estimate if rel is not None else None,
            "commands_judged": rel.commands if rel is not None else None,
            "commands_leading_out": rel.bad if rel is not None else None,
            "adaptation_mean": self.adaptation_sum / self.ticks if adapting and self.ticks else None,
        }


class BciPump:
    """The flight's BCI task: pump `adapter`'s commands (through `recorder`) into `control`'s filter.

    The adapter is opened when the task starts (a stream that cannot be found fails before takeoff) unless
    `entered` (the caller opened it already — `brainpilot fly` does, so a missing stream fails before the
    vehicle link opens — and closes it). With `start_phase` (e.g. TRACK) its commands are read only once the
    flight reaches that phase, so a replay file's t = 0 and a recording's t0 are the start of that phase;
    what a live source sent before is read then and, being old, counts as stale. Outside the track a command
    is only filtered (counted and logged); on the track one that changes what the vehicle should do calls
    `wake` (the control task steps at once). `land` requests `abort` (confirmed first when from a decoder).
    Direct delivery: once it reads (from `start_phase` on), an adapter with `deliver_to(receiver)` and no
    `recorder` gets `deliver`, which handles each command in the adapter's own loop callback (what it queued
    before is handled first); `commands()` then only tells when the source ends. An error there ends this task
    with it, as one from `commands()` would.
    """

    def __init__(
        self,
        adapter: Any,
        control: SharedControl,
        wake: Callable[[], None],
        phase: Topic[FlightPhase],
        request_abort: Callable[[str], None],
        recorder: Any = None,
        start_phase: FlightPhase | None = None,
        entered: bool = False,
    ) -> None:
        self.adapter = adapter
        self.control = control
        self.wake = wake
        self.phase = phase
        self.request_abort = request_abort
        self.recorder = recorder
        self.start_phase = start_phase
        self.entered = entered
        self._land_seen: list[float] = []
        # while the adapter delivers directly (`deliver_to`, e.g. LSL): what it hands each command to
        self.deliver: Callable[[BciCommand], None] | None = None

    @property
    def source(self) -> str:
        return getattr(self.adapter, "name", "?")

    async def run(self) -> None:
        loop = asyncio.get_running_loop()
        with bci_switch_interval(loop):  # the source's thread and the loop get the GIL promptly
            await self._pump(loop)

    async def _pump(self, loop: asyncio.AbstractEventLoop) -> None:
        adapter = self.adapter
        direct: Callable[[Callable[[BciCommand], None] | None], None] | None = None
        try:
            async with contextlib.nullcontext(adapter) if self.entered else adapter:
                if self.start_phase is not None:
                    while self.phase.latest() != self.start_phase:
                        await asyncio.sleep(0.05)
                    log.info("BCI commands from %s drive the vehicle from now on", self.source)
                stream = adapter.commands()
                if self.recorder is not None:
                    stream = self.recorder.tap(stream)
                else:  # the adapter hands its commands over in the callback that made them (one pass fewer)
                    direct = getattr(adapter, "deliver_to", None)
                if direct is not None:
                    failed: asyncio.Future[None] = loop.create_future()
                    self.deliver = self._direct_receiver(loop, failed)
                    direct(self.deliver)
                    ended = asyncio.ensure_future(self._handle_all(stream, loop))
                    try:
                        await asyncio.wait((ended, failed), return_when=asyncio.FIRST_COMPLETED)
                    finally:
                        direct(None)
                        self.deliver = None
                        ended.cancel()
                    if failed.done():
                        if ended.done() and not ended.cancelled():
                            ended.exception()  # the source's own end or error counts less than the command's
                        failed.result()  # the command's error, raised in this task
                    await ended
                else:
                    await self._handle_all(stream, loop)
            log.info("BCI source %s ended; the assistant/hold takes over when the last command goes stale", self.source)
            await asyncio.Event().wait()  # the flight, not the source, decides when we stop
        except UserError as exc:  # e.g. keyboard: input is not a terminal (found only on open)
            raise FlightError(f"BCI source {self.source}: {exc}") from None
        finally:
            if self.recorder is not None:
                self.recorder.close()

    def _direct_receiver(
        self, loop: asyncio.AbstractEventLoop, failed: asyncio.Future[None]
    ) -> Callable[[BciCommand], None]:
        """The adapter's direct delivery: handle each command in the callback that made it; an error there
        ends the pump (raised in its task, as from `commands()`), and no command is handled after it."""

        def receive(cmd: BciCommand) -> None:
            if failed.done():
                return
            try:
                self._handle(cmd, loop.time())
            except Exception as exc:  # noqa: BLE001 - re-raised in the pump's task
                failed.set_exception(exc)

        return receive

    async def _handle_all(self, stream: AsyncIterator[BciCommand], loop: asyncio.AbstractEventLoop) -> None:
        async for cmd in stream:
            self._handle(cmd, loop.time())

    def _handle(self, cmd: BciCommand, now: float) -> None:
        """One command: land, only filtered (off the track), or filtered and, if it changes what the vehicle
        should do, `wake` (the control task steps at once)."""
        control = self.control
        if cmd.intent is Intent.LAND:
            self._on_land(cmd, now)
        elif self.phase.latest() is not FlightPhase.TRACK:
            control.filter.push(cmd, now)  # counted and logged, but the track is over: no setpoint
        elif control.push(cmd, now):
            self.wake()

    def _on_land(self, cmd: BciCommand, now: float) -> None:
        """'land' is a GCS action, not a setpoint (keyboard q, a decoder's land class): end the flight."""
        flt = self.control.filter
        flog = flt.log
        flog.record_command(now, RECEIVED, "sample", cmd)
        if not (cmd.confidence >= flt.min_confidence and now - cmd.t_s <= flt.max_age_s):
            flog.record_command(now, GATED, "land", cmd, "stale or below min_confidence")
            return
        # A key press is deliberate; a decoder's single LAND decision may be one stray trigger or class
        # index (integer codes carry confidence 1.0): those must be confirmed by a second one within
        # LAND_CONFIRM_S before the flight ends.
        if cmd.source != "keyboard":
            seen = self._land_seen
            seen[:] = [t for t in seen if now - t <= LAND_CONFIRM_S] + [now]
            if len(seen) < LAND_CONFIRMATIONS:
                flog.record_command(
                    now, GATED, "land", cmd, f"{len(seen)}/{LAND_CONFIRMATIONS} within {LAND_CONFIRM_S:g} s"
                )
                log.info(
                    "BCI land decision %d/%d from %s: waiting for confirmation",
                    len(seen),
                    LAND_CONFIRMATIONS,
                    cmd.source or "bci",
                )
                return
        flog.record_command(now, ACCEPTED, "land", cmd)
        log.warning("BCI operator asked to land (%s)", cmd.source or "bci")
        self.request_abort(f"land requested by the BCI operator ({cmd.source or 'bci'})")
