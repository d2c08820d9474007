"""Rerun live view and recording of a flight — the only package that imports rerun.

Modules: `mode` (`--rerun` destinations), `layout` (entities, colours, blueprint, scene geometry), `sink`
(`RerunSink`, the non-blocking caller side), `worker` (the thread that batches rows and calls rerun) and
`flight` (`flight_task`, the sink following a flight's `FlightFeed`). `python -m gcs.sinks.rerun [PATH]`
regenerates the shipped blueprint `docs/brainpilot.rbl`.

Owns: the Rerun recording and live view of a flight. Must not: delay a setpoint (rows are queued from the loop
and sent by the worker thread), import rerun outside `worker`/`layout`'s functions, or read the `Flight`.

Entities (see `layout.ENTITIES`): `world/track`, `world/geofence`, `world/flown_path/<k>` (decimated path in
segments of <= `path_segment_points` points), `world/vehicle` (pose) with the static quadrotor glyph
`world/vehicle/glyph`, `world/setpoint/{position,velocity}`; `plots/tracking/{cross_track_m,altitude_error_m}`,
`plots/velocity/<axis>/{measured,setpoint,controller}`, `plots/gains/{kp,ki,kd}` (one series per axis),
`plots/authority/{alpha,brain,score}`, `plots/bci/confidence`; text events `events/{authority,bci,vehicle,log}`.
"""

from gcs.sinks.rerun.flight import flight_task
from gcs.sinks.rerun.layout import (
    APPLICATION_ID,
    AXES,
    BLUEPRINT_PATH,
    ENTITIES,
    SESSION_TIMELINE,
    VEHICLE_TIMELINE,
    build_blueprint,
    geofence_strips,
    quad_glyph,
    quaternion_xyzw,
    save_blueprint,
)
from gcs.sinks.rerun.mode import (
    DEFAULT_CONNECT_URL,
    FILE_FLUSH_PERIOD_S,
    LIVE_FLUSH_PERIOD_S,
    RerunMode,
    default_flush_period_s,
    demo_mode,
    display_available,
    parse_rerun_mode,
)
from gcs.sinks.rerun.sink import RerunSink

__all__ = [
    "APPLICATION_ID",
    "AXES",
    "BLUEPRINT_PATH",
    "DEFAULT_CONNECT_URL",
    "ENTITIES",
    "FILE_FLUSH_PERIOD_S",
    "LIVE_FLUSH_PERIOD_S",
    "SESSION_TIMELINE",
    "VEHICLE_TIMELINE",
    "RerunMode",
    "RerunSink",
    "build_blueprint",
    "default_flush_period_s",
    "demo_mode",
    "display_available",
    "flight_task",
    "geofence_strips",
    "parse_rerun_mode",
    "quad_glyph",
    "quaternion_xyzw",
    "save_blueprint",
]
