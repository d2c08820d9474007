"""The composition root of a flight: every part constructed once, in dependency order, and injected.

Owns: `build_flight(config, control, bci=..., tasks=..., end_condition=...) -> Flight`, which `brainpilot fly`,
the experiment, the demo, the benchmarks and the tests all use, and the two specs it takes: `SharedControlSpec`
(the shared-control controller: mode, `controllers.shared.ControlConfig`, hygiene-filter settings) and
`BciSpec` (how to build the BCI adapter from the flight's `AdapterContext`, plus `--record` and when it
starts). Order: track and reference → safety envelope → link → session → (`--out`: the link share) →
streamer → BCI log topic and hygiene filter → controller (fencing from the envelope) → `FlightFeed` → control
task → adapter (its context follows the session) → BCI pump → `Flight` (which tells the link share when
brainpilot flies). Nothing else is patched after construction.
Must not: open anything, connect, or start tasks (`Flight.run` does).
"""

from __future__ import annotations

from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass, field
from typing import Any

from bci_adapters.base import AdapterContext
from bci_adapters.hygiene import CommandFilter, CommandLog, LogEntry
from controllers.shared import ControlConfig
from controllers.trajectory import ReferenceGenerator, make_track
from gcs.core.topic import Topic
from gcs.core.types import ControlMode
from gcs.flight.control import AutopilotBaseline, ControlTask, FlightController
from gcs.flight.flight import FeedTask, Flight, FlightConfig, setpoint_budget
from gcs.flight.metrics import TrackingMetrics
from gcs.flight.pipeline import BciPump, SharedControl
from gcs.flight.safety import SafetyEnvelope
from gcs.flight.streamer import DOWNLINK_GRACE_S, SetpointStreamer
from gcs.flight.supervision import Abort
from gcs.flight.topics import FlightFeed, FlightInfo, FlightPhase
from gcs.link.mavlink_link import MavlinkLink
from gcs.link.share import OUT_BUDGET_B_S, LinkShare
from gcs.vehicle.session import VehicleSession


@dataclass(frozen=True, slots=True)
class SharedControlSpec:
    """`gcs.flight.pipeline.SharedControl` for one control mode; `command_filter`: CommandFilter keyword
    arguments (max_age_s, min_confidence, dwell, refractory_s)."""

    mode: ControlMode | str  # SharedControl takes a mode's text too
    config: ControlConfig = ControlConfig()
    command_filter: Mapping[str, Any] = field(default_factory=dict)


@dataclass(frozen=True, slots=True)
class BciSpec:
    """The flight's BCI source. `adapter(context)` returns the unopened adapter; `recorder` taps its commands
    (`--record`); `start_phase`: read commands only from that phase on; `entered`: the caller opens and closes
    the adapter itself (`flight.bci.adapter`); `zenoh_endpoint` is offered to adapters (the `--zenoh` one)."""

    adapter: Callable[[AdapterContext], Any]
    recorder: Any = None
    start_phase: FlightPhase | None = None
    entered: bool = False
    zenoh_endpoint: str | None = None


def build_flight(
    config: FlightConfig,
    control: SharedControlSpec | FlightController | None = None,
    *,
    bci: BciSpec | None = None,
    tasks: Sequence[FeedTask] = (),
    end_condition: Callable[[], bool] | None = None,
) -> Flight:
    """A ready-to-run `Flight`. `control`: a shared-control spec, any `FlightController`, or None for the
    autopilot baseline (`config.control` "autopilot"). `tasks` observe the flight's `FlightFeed` (sinks,
    progress) and run in its TaskGroup. `end_condition`: the track counts as finished only when it says so."""
    if control is None and config.control != ControlMode.AUTOPILOT:
        raise ValueError(f"control {config.control!r} needs a control law (only 'autopilot' is built in)")
    if bci is not None and not isinstance(control, SharedControlSpec):
        raise ValueError("a BCI source needs a shared-control controller (SharedControlSpec)")
    track = make_track(config.track, altitude_m=config.altitude_m, **config.track_dims)
    reference = ReferenceGenerator(track, speed_m_s=config.speed_m_s, laps=config.laps)
    envelope = SafetyEnvelope(config.safety)
    link = MavlinkLink(
        config.connect, sysid=config.sysid, compid=config.compid, tlog=config.tlog, signing=config.signing
    )
    session = VehicleSession(link, config.session)
    share = None
    if config.outs:  # fly --out: each client held to its share of the budget, the rest is the streamer's
        client_budget = None if config.budget_bytes_s is None else OUT_BUDGET_B_S
        share = LinkShare(link, config.outs, config.out_policy, client_budget)
    # downlink grace: a 1.5-2.8 s telemetry hiccup (radio stream slowdown) must not end PX4's OFFBOARD
    streamer = SetpointStreamer(
        session, envelope, config.stream_hz, config.stale_s, setpoint_budget(config), downlink_grace_s=DOWNLINK_GRACE_S
    )
    bci_log: Topic[LogEntry] = Topic("bci_log")
    command_log = CommandLog(topic=bci_log)
    controller: FlightController
    if isinstance(control, SharedControlSpec):
        controller = SharedControl(
            control.mode,
            control.config,
            track,
            CommandFilter(log=command_log, **control.command_filter),
            fence_margin=envelope.fence_margin_m,
        )
    else:
        controller = control if control is not None else AutopilotBaseline()
    feed = FlightFeed(
        info=FlightInfo(controller.name, track, config.laps, config.safety, envelope.fence_margin_m),
        vehicle=session.states,
        events=session.events,
        phase=Topic("phase"),
        reference=Topic("reference"),
        tracking=Topic("tracking"),
        control=Topic("control"),
        authority=Topic("authority"),
        setpoint=streamer.sent,
        bci=bci_log,
        radio=session.radio.status,
    )
    metrics = TrackingMetrics()
    abort = Abort()
    control_task = ControlTask(
        controller,
        session,
        streamer,
        reference,
        envelope,
        feed,
        metrics,
        duration_s=config.duration_s,
        end_condition=end_condition,
    )
    pump = None
    if bci is not None:
        assert isinstance(controller, SharedControl)
        extra: dict[str, Any] = {"command_log": command_log, "stop_button": abort.press}
        if bci.zenoh_endpoint:
            extra["zenoh_endpoint"] = bci.zenoh_endpoint
        context = AdapterContext(
            state=lambda: session.state,
            track=track,
            cruise_speed_m_s=config.speed_m_s,
            altitude_m=config.altitude_m,
            extra=extra,
        )
        pump = BciPump(
            bci.adapter(context),
            controller,
            control_task.wake,
            feed.phase,
            abort.request,
            recorder=bci.recorder,
            start_phase=bci.start_phase,
            entered=bci.entered,
        )
    return Flight(
        config,
        link=link,
        session=session,
        envelope=envelope,
        streamer=streamer,
        control=control_task,
        feed=feed,
        abort=abort,
        metrics=metrics,
        bci=pump,
        tasks=tasks,
        share=share,
    )
