"""The recording's layout: entity paths, colours, timelines, the shipped blueprint, and scene geometry.

Owns: `ENTITIES` (see the package docstring), the two timelines, the NED → viewer convention (the world entity
carries `ViewCoordinates.FRD`: x north/forward, y east/right, z down, so "up" looks up), the quadrotor glyph,
geofence outlines, and the blueprint saved as `docs/brainpilot.rbl` (`python -m gcs.sinks.rerun` rewrites it).
Must not: log anything (the sink does) or import rerun at module level.
"""

from __future__ import annotations

import math
from pathlib import Path
from typing import Any

from gcs.core.angles import euler_to_quat_wxyz

APPLICATION_ID = "brainpilot"
VEHICLE_TIMELINE = "vehicle_time"
SESSION_TIMELINE = "session_time"
BLUEPRINT_PATH = Path(__file__).resolve().parents[3] / "docs" / "brainpilot.rbl"
AXES = ("north", "east", "down")

ENTITIES = {
    "track": "world/track",
    "geofence": "world/geofence",
    "flown_path": "world/flown_path",
    "vehicle": "world/vehicle",
    "glyph": "world/vehicle/glyph",
    "setpoint_position": "world/setpoint/position",
    "setpoint_velocity": "world/setpoint/velocity",
    "cross_track": "plots/tracking/cross_track_m",
    "altitude_error": "plots/tracking/altitude_error_m",
    "velocity": "plots/velocity",
    "gains": "plots/gains",
    "alpha": "plots/authority/alpha",
    "brain": "plots/authority/brain",
    "score": "plots/authority/score",
    "confidence": "plots/bci/confidence",
    "radio_rssi": "plots/radio/rssi",
    "radio_remrssi": "plots/radio/remrssi",
    "radio_txbuf": "plots/radio/txbuf_pct",
    "radio_errors": "plots/radio/rxerrors",
    "radio_fixed": "plots/radio/fixed",
    "authority_events": "events/authority",
    "bci_events": "events/bci",
    "vehicle_events": "events/vehicle",
    "log_events": "events/log",
}

COLORS = {
    "track": (120, 120, 120),
    "path": (30, 144, 255),
    "setpoint": (255, 165, 0),
    "fence": (220, 50, 50),
    "arms": (40, 40, 40),
    "rotors": (90, 90, 220),
    "heading": (230, 30, 30),
    "measured": (30, 144, 255),
    "setpoint_series": (255, 165, 0),
    "controller": (60, 179, 113),
}


def quaternion_xyzw(roll_rad: float, pitch_rad: float, yaw_rad: float) -> tuple[float, float, float, float]:
    """Body (FRD) → NED rotation for ZYX Euler angles, as Rerun's (x, y, z, w)."""
    w, x, y, z = euler_to_quat_wxyz(roll_rad, pitch_rad, yaw_rad)
    return (x, y, z, w)


def quad_glyph(arm_m: float = 0.5, rotor_radius_m: float = 0.2, segments: int = 16) -> dict[str, list]:
    """Line strips (body FRD frame) of an X quadrotor: two arms, four rotor circles, a heading arrow."""
    d = arm_m / math.sqrt(2.0)
    motors = [(d, d), (-d, -d), (d, -d), (-d, d)]
    arms = [
        [(motors[0][0], motors[0][1], 0.0), (motors[1][0], motors[1][1], 0.0)],
        [(motors[2][0], motors[2][1], 0.0), (motors[3][0], motors[3][1], 0.0)],
    ]
    rotors = []
    for mx, my in motors:
        rotors.append(
            [
                (
                    mx + rotor_radius_m * math.cos(2 * math.pi * k / segments),
                    my + rotor_radius_m * math.sin(2 * math.pi * k / segments),
                    0.0,
                )
                for k in range(segments + 1)
            ]
        )
    return {"arms": arms, "rotors": rotors, "heading": [(0.0, 0.0, 0.0), (1.6 * arm_m, 0.0, 0.0)]}


def geofence_strips(cfg: Any, segments: int = 72) -> list[list[tuple[float, float, float]]]:
    """Line strips outlining a `gcs.flight.safety.SafetyConfig` fence at floor and ceiling, with vertical edges."""
    floor_d, ceil_d = -float(cfg.min_alt_m), -float(cfg.max_alt_m)
    strips: list[list[tuple[float, float, float]]] = []
    if cfg.fence == "cylinder":
        r = float(cfg.fence_radius_m)
        ring = [
            (r * math.cos(2 * math.pi * k / segments), r * math.sin(2 * math.pi * k / segments))
            for k in range(segments + 1)
        ]
        corners = ring[: -1 : segments // 4]
    elif cfg.fence == "box":
        (n0, n1), (e0, e1) = cfg.fence_north_m, cfg.fence_east_m
        ring = [(n0, e0), (n1, e0), (n1, e1), (n0, e1), (n0, e0)]
        corners = ring[:-1]
    else:
        return strips
    for d in (floor_d, ceil_d):
        strips.append([(n, e, d) for n, e in ring])
    for n, e in corners:
        strips.append([(n, e, floor_d), (n, e, ceil_d)])
    return strips


def build_blueprint() -> Any:
    """The shipped layout: 3D view + events on the left, time series on the right, on `vehicle_time`."""
    import rerun.blueprint as rrb

    def series(name: str, origin: str) -> Any:
        return rrb.TimeSeriesView(name=name, origin=origin)

    return rrb.Blueprint(
        rrb.Horizontal(
            rrb.Vertical(
                rrb.Spatial3DView(name="World (NED)", origin="/world"),
                rrb.TextLogView(name="Events", origin="/events"),
                row_shares=[3, 1],
            ),
            rrb.Vertical(
                series("Tracking error (m)", "/plots/tracking"),
                rrb.Tabs(
                    *(series(f"Velocity {a} (m/s)", f"/plots/velocity/{a}") for a in AXES),
                    name="Velocity: setpoint / controller / measured",
                ),
                rrb.Tabs(
                    *(series(f"{g.capitalize()}", f"/plots/gains/{g}") for g in ("kp", "ki", "kd")),
                    name="Fuzzy-PID gains",
                ),
                series("Authority (α, brain, score)", "/plots/authority"),
                series("BCI confidence", "/plots/bci"),
            ),
            column_shares=[3, 2],
        ),
        rrb.TimePanel(timeline=VEHICLE_TIMELINE),
        collapse_panels=False,
    )


def save_blueprint(path: str | Path = BLUEPRINT_PATH, application_id: str = APPLICATION_ID) -> Path:
    """Write the blueprint as a `.rbl` file (open it in the viewer next to a recording)."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    build_blueprint().save(application_id, str(path))
    return path
