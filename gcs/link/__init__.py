"""The MAVLink link: bytes in and out of a vehicle.

Owns: transports (UDP, TCP, serial/pty, loopback, URL parsing), the pure codec (type_mask/frame, mode
tables), `MavlinkLink` (pymavlink's generated MAVLink 2 dialect on a transport, GCS heartbeat, loss from
sequence numbers, tlog) and the parameter protocol (`params`).
Must not: interpret telemetry into vehicle state, decide flight policy, or import `gcs.vehicle` and above.
"""
