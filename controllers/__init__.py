"""Pure control code: fuzzy inference, PID, fuzzy PID, trajectories, shared-control arbiter.

Nothing here does I/O, reads a clock or touches asyncio: every step takes its `dt_s` explicitly.
"""
