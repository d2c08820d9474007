"""One flight: mission phases, the control pipeline, the safety envelope, the setpoint streamer.

Owns: the flight sequence and its policies (`flight`), BCI → hygiene → control law wiring (`pipeline`), the
pure safety envelope (`safety`), the fixed-rate setpoint task (`streamer`), and the topics sinks read.
Must not: encode MAVLink (that is `gcs.link`), import `gcs.sinks` or `gcs.app`, or block the loop.
"""
