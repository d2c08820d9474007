"""The flight frame: local NED like the autopilot's, but with its origin where the flight chose (the take-off point).

VehicleState.pos_ned_m is the vehicle's LOCAL_POSITION_NED minus this origin, and outgoing position setpoints
get it added back (gcs.flight.streamer). The autopilot's local origin is the EKF origin, not home: ArduPilot fixes it at
the first GPS fix and never moves it, PX4's z drifts with the baro; a vehicle carried after power-on sits metres
away from it. The Flight sets the origin on the ground just before arming, where both autopilots set home, which
makes tracks, fence and altitudes relative to the take-off point.
Owns: the origin (autopilot local NED, metres; (0, 0, 0) until set) and the conversions both ways.
Must not: decide where the origin goes (the Flight does), hold telemetry, or do I/O.
"""

from __future__ import annotations

import dataclasses
import math

from gcs.core.types import Setpoint, SetpointFrame, Vec3


class FlightFrame:
    """The flight frame's origin in the autopilot's local frame, and conversions between the two."""

    def __init__(self) -> None:
        self.origin_ned_m: Vec3 = (0.0, 0.0, 0.0)

    def set_origin(self, local_ned_m: Vec3) -> None:
        """Make `local_ned_m` (the autopilot's local frame) the flight frame's origin."""
        o = tuple(float(v) for v in local_ned_m)
        if len(o) != 3 or not all(math.isfinite(v) for v in o):
            raise ValueError(f"origin must be a finite NED 3-vector, got {local_ned_m!r}")
        self.origin_ned_m = o

    def to_flight_frame(self, local_ned_m: Vec3) -> Vec3:
        """A position in the autopilot's local frame, in the flight frame."""
        p, o = local_ned_m, self.origin_ned_m
        return (p[0] - o[0], p[1] - o[1], p[2] - o[2])

    def to_vehicle_frame(self, sp: Setpoint) -> Setpoint:
        """A flight-frame setpoint in the autopilot's local frame (positions shifted; velocities are not)."""
        o = self.origin_ned_m
        if sp.pos_ned_m is None or o == (0.0, 0.0, 0.0) or sp.frame == SetpointFrame.BODY_NED:
            return sp
        p = sp.pos_ned_m
        return dataclasses.replace(sp, pos_ned_m=(p[0] + o[0], p[1] + o[1], p[2] + o[2]))
