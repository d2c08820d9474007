"""A bundled mock autopilot: quadrotor dynamics, a PX4-like control cascade and real MAVLink 2.

Shares no MAVLink code with `gcs/` so the ground station is tested against an independent peer.
"""
