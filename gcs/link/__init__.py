"""The MAVLink link: bytes in and out of a vehicle.

Owns: transports (`transport`: UDP, TCP, loopback and `make_transport`; `serial_transport`: serial/pty; their
contract `transport_base`; URL parsing `urls`), the pure codec (type_mask/frame, mode tables), `MavlinkLink`
(pymavlink's generated MAVLink 2 dialect on a transport, GCS heartbeat, loss from sequence numbers, tlog) and
the parameter protocol (`params`).
Must not: interpret telemetry into vehicle state, decide flight policy, or import `gcs.vehicle` and above.
"""
