"""Flight metrics and the summary: the tracking error (computed here, once per control step) and `FlightResult`.

Owns: `tracking_error(...)` — the one definition of cross-track / along-track / altitude error (hover: the
horizontal distance to the point) that the summary, the sinks and the experiment all read; `TrackingMetrics`,
which sums it up (RMS and max cross-track, RMS altitude error, laps, time on the track); `FlightResult`
and its `summary()` dict (docs/architecture.md, "The flight summary", lists the fields), with `radio_block`
(the telemetry radio's `radio` block).
Must not: do I/O, read a clock, or publish (the control task publishes what `tracking_error` returns).
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import Any

from controllers.trajectory import Reference
from gcs.core.types import VehicleState
from gcs.flight.topics import TrackingError


def tracking_error(
    track,
    state: VehicleState,
    ref: Reference,
    t_s: float,
    track_time_s: float,
) -> TrackingError:
    """The vehicle against `track` at reference `ref` (the projection is searched near the reference)."""
    proj = track.project(state.pos_ned_m, hint_s_m=ref.s_m)
    cross = proj.horizontal_error_m if track.name == "hover" else proj.cross_track_m
    return TrackingError(
        t_s=t_s,
        track_time_s=track_time_s,
        lap=ref.lap,
        s_m=proj.s_m,
        cross_track_m=cross,
        along_track_m=proj.s_m - ref.s_m,
        altitude_error_m=proj.altitude_error_m,
    )


def radio_block(
    report: Any, adaptive: bool, rate_min_hz: float | None, rate_mean_hz: float | None, **extra: Any
) -> dict:
    """The summary's `radio` block from a `gcs.vehicle.radio.RadioReport` and the streamer's adapted rates.
    `overflows`: reports that found the buffer full (`gcs.vehicle.radio.FULL_PCT`: the radio was dropping bytes)."""
    return {
        "adaptive": adaptive,
        "reports": report.reports,
        "rssi_min": report.rssi_min,
        "remrssi_min": report.remrssi_min,
        "txbuf_min_pct": report.txbuf_min_pct,
        "overflows": report.full_reports,
        "rxerrors": report.rxerrors,
        "fixed": report.fixed,
        "slowdown_max_s": report.slowdown_max_s,
        "setpoint_rate_min_hz": rate_min_hz,
        "setpoint_rate_mean_hz": rate_mean_hz,
        **extra,
    }


class TrackingMetrics:
    """Running sums of the tracking errors of one flight (one `add` per regular control step)."""

    def __init__(self) -> None:
        self.samples = 0
        self.sum_ct2 = 0.0
        self.max_ct = 0.0
        self.sum_alt2 = 0.0
        self.laps = 0
        self.duration_s = 0.0  # vehicle seconds on the track so far

    def add(self, err: TrackingError) -> None:
        self.samples += 1
        self.sum_ct2 += err.cross_track_m * err.cross_track_m
        self.max_ct = max(self.max_ct, abs(err.cross_track_m))
        self.sum_alt2 += err.altitude_error_m * err.altitude_error_m
        self.laps = err.lap
        self.duration_s = err.track_time_s

    def fill(self, result: FlightResult) -> None:
        result.laps = self.laps
        result.duration_s = self.duration_s
        result.samples = self.samples
        if self.samples:
            result.rms_cross_track_m = math.sqrt(self.sum_ct2 / self.samples)
            result.max_cross_track_m = self.max_ct
            result.rms_altitude_error_m = math.sqrt(self.sum_alt2 / self.samples)


@dataclass(slots=True)
class FlightResult:
    completed: bool = False
    exit_reason: str = ""
    control: str = ""
    track: str = ""
    laps: int = 0
    duration_s: float = 0.0
    rms_cross_track_m: float = math.nan
    max_cross_track_m: float = math.nan
    rms_altitude_error_m: float = math.nan
    setpoints_sent: int = 0
    commands_retried: int = 0
    fence_clamps: int = 0
    link_losses: int = 0
    bci_commands_received: int = 0
    bci_authority_fraction: float = 0.0
    switches: int = 0
    autopilot: str = ""
    gcs_failsafe: str = ""  # ArduPilot: FS_GCS_ENABLE as read at connect ("off", "unknown", ...)
    preflight: str = ""  # the audit before arming, e.g. "warn: 14 pass, 1 warn, 3 fail" ("" when off)
    autopilot_fence: str = ""  # the fence installed on the autopilot before arming: circle | polygon ("" none)
    clamps: dict = field(default_factory=dict)
    stale_holds: int = 0
    link_loss_fraction: float = 0.0
    samples: int = 0
    landing: str = "none"  # what put the vehicle down: land_command | land_mode | gcs_descent | none
    estop: bool = False  # the operator's e-stop: braked to a hover, then landed
    killed: bool = False  # the operator's kill: force disarmed in the air
    signing: dict | None = None  # MAVLink 2 signing on the link: frames signed, vehicle frames good/bad/rejected
    out: dict | None = None  # link sharing (fly --out): per URL, frames each way, forwarded, refused, over budget
    radio: dict | None = None  # the telemetry radio's reports and the flow control (None: no radio reported)

    def summary(self) -> dict:
        out = {k: getattr(self, k) for k in self.__slots__}
        for k, v in out.items():
            if isinstance(v, float) and not math.isfinite(v):
                out[k] = None
        return out
