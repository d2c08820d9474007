"""One flight: the composition root, mission phases, the control task, policies, the safety envelope, the streamer.

Owns: building a flight (`build`), the flight sequence (`flight`), the one task that steps the controller
(`control`), abort/signal/link policies and the tracking watch (`supervision`), metrics and the summary
(`metrics`), BCI → hygiene → control law wiring (`pipeline`), the pure safety envelope (`safety`), the
fixed-rate setpoint task (`streamer`), and the typed topics observers read (`topics`).
Must not: encode MAVLink (that is `gcs.link`), import `gcs.sinks` or `gcs.app`, or block the loop.
"""
