"""What a flight publishes for its observers: the typed records and the `FlightFeed` that carries their topics.

Owns: `FlightPhase`, the records the flight computes once for everyone (`TrackingError`, `ControlStep` with
`PidGains`), `FlightInfo` (what does not change during a flight: track, laps, fence) and `FlightFeed`, the
frozen set of topics the composition root (`gcs.flight.build`) wires and hands to every observer task
(`gcs.sinks.*`, the experiment's progress). Observers only subscribe or read `latest()`; a slow one loses
the oldest values, never delays a publisher.
Must not: compute anything, hold the `Flight`, or import sinks.
"""

from __future__ import annotations

import enum
from collections.abc import Callable
from dataclasses import dataclass
from typing import Any

from bci_adapters.hygiene import LogEntry
from controllers.trajectory import Reference
from gcs.core.topic import Topic
from gcs.core.types import Authority, BciCommand, Setpoint, Vec3, VehicleState
from gcs.flight.safety import SafetyConfig
from gcs.vehicle.radio import RadioStatus
from gcs.vehicle.session import SessionEvent


class FlightPhase(enum.StrEnum):
    """Where the flight is in its sequence (`gcs.flight.flight.Flight`)."""

    INIT = "init"
    CONNECT = "connect"
    READY = "ready"
    ARM = "arm"
    TAKEOFF = "takeoff"
    OFFBOARD = "offboard"
    TRACK = "track"
    LINK_LOST = "link_lost"
    PILOT = "pilot"  # the pilot (or the vehicle's failsafe) took over: brainpilot commands nothing
    LANDING = "landing"
    LANDED = "landed"


@dataclass(frozen=True, slots=True)
class TrackingError:
    """The vehicle against the track at one regular control step: what the summary's metrics sum up.

    `cross_track_m`: the summary's cross-track metric — signed offset across the path (+ = right of the
    direction of travel), or on the hover track the horizontal distance to the point. `along_track_m`: the
    vehicle's arc length minus the reference's (+ = ahead). `altitude_error_m`: + = too high.
    """

    t_s: float  # session clock of the step
    track_time_s: float  # vehicle seconds since tracking started (the reference's time)
    lap: int  # laps the reference has completed
    s_m: float  # the vehicle's arc length along the track (unwrapped to the reference's lap)
    cross_track_m: float
    along_track_m: float
    altitude_error_m: float


@dataclass(frozen=True, slots=True)
class PidGains:
    """The assistant's PID gains per NED axis (north, east, down) at one step."""

    kp: Vec3
    ki: Vec3
    kd: Vec3


@dataclass(frozen=True, slots=True)
class ControlStep:
    """One step of the flight's controller: what it asked for (before the safety envelope) and why."""

    t_s: float  # session clock
    setpoint: Setpoint  # the controller's output (its velocity is the controller velocity)
    authority: Authority | None = None  # who commanded (alpha 1 = brain), on the session clock
    gains: PidGains | None = None  # the assistant's gains, when it ran
    bci: BciCommand | None = None  # the operator's current, hygiene-filtered command


@dataclass(frozen=True, slots=True)
class FlightInfo:
    """What observers need once: the flight's controller name, track geometry, laps and geofence."""

    control: str
    track: Any  # controllers.trajectory track (project, sample, name)
    laps: int
    safety: SafetyConfig
    fence_margin_m: Callable[[Vec3], float]  # metres inside the geofence at a flight-frame position


@dataclass(frozen=True, slots=True)
class FlightFeed:
    """Every topic of one flight. Publishers: the session (`vehicle`, `events`), the flight (`phase`), the
        control task (`reference`, `tracking` per regular step; `control`, `authority` per step), the streamer
        (`setpoint`: what actually left, after safety), the BCI hygiene log (`bci`: every entry) and the session's radio
    watch (`radio`: every RADIO_STATUS of the telemetry radio, `gcs.vehicle.radio`)."""

    info: FlightInfo
    vehicle: Topic[VehicleState]
    events: Topic[SessionEvent]
    phase: Topic[FlightPhase]
    reference: Topic[Reference]
    tracking: Topic[TrackingError]
    control: Topic[ControlStep]
    authority: Topic[Authority]
    setpoint: Topic[Setpoint]
    bci: Topic[LogEntry]
    radio: Topic[RadioStatus] | None = None  # the telemetry radio's reports (the session's; None: not wired)

    def flight_topics(self) -> tuple[Topic, ...]:
        """The topics the flight itself owns (closed when it ends); the session closes its own."""
        return (self.phase, self.reference, self.tracking, self.control, self.authority, self.setpoint, self.bci)
