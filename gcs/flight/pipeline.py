"""Shared-control wiring for a flight: BCI adapter -> hygiene -> control law -> streamer.

Owns: the `gcs.flight.flight.ControlLaw` that runs `controllers.shared.ControlLaw` (brain, auto, fixed, shared,
blend, autopilot) on every vehicle sample with the operator's current, hygiene-filtered command; the BCI
pump task (adapter -> optional `--record` writer -> `CommandFilter`), which also pushes a fresh setpoint
out at once when a command changes what the vehicle should do (a BCI command never waits for the next
stream tick); and the shared-control figures of the flight summary (`bci_commands_received`,
`bci_authority_fraction`, `switches`). Must not: encode MAVLink, clamp (gcs.flight.safety does), read clocks other
than the loop's.
"""
from __future__ import annotations

import asyncio
import contextlib
import logging
from typing import Any

from bci_adapters.base import AdapterContext
from bci_adapters.hygiene import CommandFilter, CommandLog
from controllers.shared import ControlConfig, ControlLaw, ControlOutput
from controllers.trajectory import Reference
from gcs.core.errors import FlightError, UserError
from gcs.core.topic import Topic
from gcs.core.types import Authority, BciCommand, Intent, Setpoint, VehicleState

log = logging.getLogger(__name__)

NOMINAL_DT_S = 1.0 / 30.0      # used for the very first step, before two vehicle stamps exist
MIN_DT_S = 1e-3                # floor of a step's dt (an extra step right before a regular one)
LAND_CONFIRMATIONS = 2          # a decoder (not the keyboard) must say LAND this many times ...
LAND_CONFIRM_S = 2.0            # ... within this many seconds before the flight lands


class SharedControl:
    """A `gcs.flight.flight.ControlLaw` around the pure `controllers.shared.ControlLaw`."""

    def __init__(self, mode: str, config: ControlConfig | None = None, track: Any = None,
                 command_filter: CommandFilter | None = None, fence_margin=None) -> None:  # type: ignore[no-untyped-def]
        self.name = mode
        self.law = ControlLaw(mode, config or ControlConfig(), track)
        self.filter = command_filter or CommandFilter()
        self.fence_margin = fence_margin             # callable(pos_ned_m) -> metres, e.g. envelope.fence_margin_m
        self.state = None
        self.output: ControlOutput | None = None
        self.authority: Topic[Authority] = Topic("authority")
        self.diagnostics_topic: Topic[dict] = Topic("control_diagnostics")
        self.ticks = 0
        self.brain_alpha_sum = 0.0
        self.switches = 0
        self._last: tuple[float, VehicleState, Reference] | None = None
        self.streamer = None                          # set by `bci_task` for immediate sends
        self.extra_steps = 0
        self._extra_dt_s = 0.0       # time already integrated by extra steps since the last regular step

    # ---- the flight's ControlLaw protocol ---------------------------------------------------------------
    def step(self, t_s: float, dt_s: float, state: VehicleState, ref: Reference) -> Setpoint:
        """The regular step (once per vehicle sample; `dt_s` from vehicle stamps). Time that extra steps
        (`on_command`) already integrated since the previous regular step is taken off `dt_s`."""
        if not dt_s > 0:
            dt_s = NOMINAL_DT_S
        if self._extra_dt_s > 0:
            dt_s = max(MIN_DT_S, dt_s - self._extra_dt_s)
            self._extra_dt_s = 0.0
        return self._step(t_s, dt_s, state, ref)

    def _step(self, t_s: float, dt_s: float, state: VehicleState, ref: Reference) -> Setpoint:
        if self.state is None:
            self.state = self.law.initial_state(state.yaw_rad)
        bci = self.filter.current(t_s)
        margin = self.fence_margin(state.pos_ned_m) if self.fence_margin is not None else None
        self.state, out = self.law.step(self.state, ref, state.pos_ned_m, state.vel_ned_m_s, state.yaw_rad,
                                        bci, dt_s, fence_margin_m=margin)
        self._last = (t_s, state, ref)
        self.output = out
        auth = out.authority
        self.ticks += 1
        self.brain_alpha_sum += float(auth.alpha)
        if auth.extra.get("switched"):
            self.switches += 1
            log.info("authority -> %s (score %.2f: %s)", auth.holder, auth.score, auth.reason)
        self.authority.publish(Authority(t_s, auth.alpha, auth.holder, auth.score, auth.reason, auth.extra))
        self.diagnostics_topic.publish({"t_s": t_s, **out.diagnostics})
        return Setpoint(t_s=t_s, pos_ned_m=out.pos_ned_m, vel_ned_m_s=out.vel_ned_m_s,
                        acc_ned_m_s2=out.acc_ned_m_s2, yaw_rad=out.yaw_rad, yaw_rate_rad_s=out.yaw_rate_rad_s)

    def diagnostics(self) -> dict:
        return dict(self.output.diagnostics) if self.output is not None else {}

    # ---- BCI input ----------------------------------------------------------------------------------------
    def on_command(self, cmd: BciCommand, now_s: float) -> bool:
        """A command arrived: filter it and, if it became current, recompute and send right away.
        Returns whether the hygiene filter accepted it."""
        before = self.filter.current(now_s)
        accepted = self.filter.push(cmd, now_s)
        if not accepted or self._last is None or self.streamer is None or self.name in ("auto", "fixed", "autopilot"):
            return accepted
        if before is not None and before.intent == cmd.intent and self.name != "brain":
            return accepted     # a repeat refreshes the command; it does not change the setpoint much
        t_last, state, ref = self._last
        dt_s = max(MIN_DT_S, now_s - t_last)
        self._extra_dt_s += dt_s
        self.extra_steps += 1
        sp = self._step(now_s, dt_s, state, ref)
        send_now = getattr(self.streamer, "send_now", None)
        self.streamer.submit(sp)
        if send_now is not None:
            send_now()
        return accepted

    # ---- summary ------------------------------------------------------------------------------------------
    @property
    def bci_authority_fraction(self) -> float:
        return self.brain_alpha_sum / self.ticks if self.ticks else 0.0

    @property
    def bci_commands_received(self) -> int:
        return self.filter.log.count("received")

    def summary_fields(self) -> dict[str, Any]:
        return {"bci_commands_received": self.bci_commands_received,
                "bci_authority_fraction": self.bci_authority_fraction,
                "switches": self.switches,
                "bci_hygiene": self.filter.log.summary()}


def bci_task(adapter: Any, control: SharedControl, recorder: Any = None,
             start_phase: str | None = None, entered: bool = False):  # type: ignore[no-untyped-def]
    """A flight extra task: pump `adapter`'s commands (through `recorder`) into `control`.

    The adapter is opened at once (a stream that cannot be found fails before takeoff). With
    `start_phase` (e.g. "track") its commands are read only once `flight.phase` reaches it, so a replay
    file's t = 0 and a recording's t0 are the start of that phase; what a live source sent before is
    read then and, being old, counts as stale. With `entered` the caller has opened the adapter already
    (`brainpilot fly` does, so a missing stream fails before the vehicle link opens) and closes it.
    """

    land_seen: list[float] = []

    def on_land(flight: Any, cmd: BciCommand, now: float) -> None:
        """'land' is a GCS action, not a setpoint (keyboard q, a decoder's land class): end the flight."""
        flog = control.filter.log
        flog.record(now, "received", "sample", source=cmd.source, label=cmd.label, intent=cmd.intent,
                    confidence=cmd.confidence)
        if not (cmd.confidence >= control.filter.min_confidence and now - cmd.t_s <= control.filter.max_age_s):
            flog.record(now, "gated", "land", source=cmd.source, label=cmd.label, intent=cmd.intent,
                        confidence=cmd.confidence, detail="stale or below min_confidence")
            return
        # A key press is deliberate; a decoder's single LAND decision may be one stray trigger or class
        # index (integer codes carry confidence 1.0): those must be confirmed by a second one within
        # LAND_CONFIRM_S before the flight ends.
        if cmd.source != "keyboard":
            recent = [t for t in land_seen if now - t <= LAND_CONFIRM_S]
            land_seen[:] = recent + [now]
            if len(land_seen) < LAND_CONFIRMATIONS:
                flog.record(now, "gated", "land", source=cmd.source, label=cmd.label, intent=cmd.intent,
                            confidence=cmd.confidence,
                            detail=f"{len(land_seen)}/{LAND_CONFIRMATIONS} within {LAND_CONFIRM_S:g} s")
                log.info("BCI land decision %d/%d from %s: waiting for confirmation", len(land_seen),
                         LAND_CONFIRMATIONS, cmd.source or "bci")
                return
        flog.record(now, "accepted", "land", source=cmd.source, label=cmd.label, intent=cmd.intent,
                    confidence=cmd.confidence)
        log.warning("BCI operator asked to land (%s)", cmd.source or "bci")
        if hasattr(flight, "request_abort"):
            flight.request_abort(f"land requested by the BCI operator ({cmd.source or 'bci'})")

    async def bci(flight: Any) -> None:
        loop = asyncio.get_running_loop()
        control.streamer = flight.streamer
        try:
            async with (contextlib.nullcontext(adapter) if entered else adapter):
                if start_phase is not None:
                    while getattr(flight, "phase", start_phase) != start_phase:
                        await asyncio.sleep(0.05)
                    log.info("BCI commands from %s drive the vehicle from now on", getattr(adapter, "name", "?"))
                stream = adapter.commands()
                if recorder is not None:
                    stream = recorder.tap(stream)
                async for cmd in stream:
                    now = loop.time()
                    if cmd.intent is Intent.LAND:
                        on_land(flight, cmd, now)
                        continue
                    if getattr(flight, "phase", "track") != "track":
                        control.filter.push(cmd, now)     # counted and logged, but the track is over: no setpoint
                        continue
                    control.on_command(cmd, now)
            log.info("BCI source %s ended; the assistant/hold takes over when the last command goes stale",
                     getattr(adapter, "name", "?"))
            await asyncio.Event().wait()      # the flight, not the source, decides when we stop
        except UserError as exc:              # e.g. keyboard: input is not a terminal (found only on open)
            raise FlightError(f"BCI source {getattr(adapter, 'name', '?')}: {exc}") from None
        finally:
            if recorder is not None:
                recorder.close()

    bci.__name__ = "bci"
    return bci


def adapter_context(track: Any, speed_m_s: float, altitude_m: float, command_log: CommandLog,
                    zenoh_endpoint: str | None = None) -> tuple[AdapterContext, dict]:
    """An AdapterContext whose `state()` follows the flight once `holder['flight']` is set."""
    holder: dict[str, Any] = {"flight": None}

    def state() -> VehicleState | None:
        flight = holder["flight"]
        return None if flight is None else flight.session.state

    extra: dict[str, Any] = {"command_log": command_log}
    if zenoh_endpoint:
        extra["zenoh_endpoint"] = zenoh_endpoint
    ctx = AdapterContext(state=state, track=track, cruise_speed_m_s=speed_m_s, altitude_m=altitude_m, extra=extra)
    return ctx, holder

