"""A bundled mock autopilot: quadrotor dynamics, a PX4-like control cascade and real MAVLink 2.

Owns: the simulated vehicle (`dynamics`, `control`, `estimator`, `sim`), the PX4 / ArduCopter flight logic
(`autopilot`: a shared mode machine with one personality strategy per firmware), the parameter tables
(`params`), the vehicle's MAVLink face (`endpoint`), its transports (`transports`, `loopback`) and running
it (`runner`, `cli`: `brainpilot sim`).

Must not: share code with `gcs.link` — the ground station is tested against an independent peer, so bugs
in one MAVLink implementation do not cancel out in the other. From `gcs` it imports only the core
(`gcs.core.errors`, `gcs.core.clock`).
"""
