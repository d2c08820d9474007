"""The vehicle layer: one vehicle as seen through one MAVLink link (the `VehicleSession` facade composes it).

Owns: that vehicle's state (`telemetry`: HEARTBEAT and telemetry decoded into `gcs.core.types.VehicleState`, reboots,
stale samples; `watch`: which component is the vehicle and whether it is still heard), its telemetry streams
(`streams`), its commands (`commands`: COMMAND_LONG with ACKs and retries), its frames (`frames`: the flight
frame's origin), its readiness checks (`readiness`), the preflight audit (`preflight`: the rules, pure;
`preflight_probe`: gathering them and writing the fixes), and the vocabularies around them (`events`, `modes`,
`config`).
Must not: stream setpoints (`gcs.flight.streamer`), decide flight policy (`gcs.flight.flight`), import the
flight, sinks or app
layers, block the loop, or read any clock but the loop's.
"""
