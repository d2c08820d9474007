"""One vehicle behind a MAVLink link.

Owns: autopilot detection, telemetry decoded into typed `VehicleState` on topics, stream requests and the
rate watch, commands with ACK/retry and the mode/arm/takeoff/land verbs, the flight frame's origin,
readiness and the link-loss watch (`session.VehicleSession` is the facade).
Must not: stream setpoints, decide flight policy, or import `gcs.flight`, `gcs.sinks` or `gcs.app`.
"""
