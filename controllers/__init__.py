"""Pure control code: fuzzy inference, PID, fuzzy PID, trajectories, shared-control arbiter.

Owns: the paper's fuzzy gain tuner (`fuzzy`), `pid`, the fuzzy-PID position controller (`fuzzy_pid`), tracks
and the reference generator (`trajectory`), the brain pilot (`intents`), the arbiters (`arbiter`) and the one
law for every control mode (`shared`).
Must not: do I/O, read a clock or touch asyncio (every step takes its `dt_s`), or import anything from
brainpilot but `gcs.core`.
"""
