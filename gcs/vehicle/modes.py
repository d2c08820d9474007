"""Flight-mode roles: what a mode is for, and which mode each autopilot uses for it (`gcs.link.codec.ROLE_MODES`).

Owns: `ModeRole` (a StrEnum: "offboard", "land", ... as plain strings keep working) and `mode_for`.
Must not: change modes (the session's verbs do) or hold state.
"""

from __future__ import annotations

import enum

from gcs.link import codec
from gcs.link.codec import Autopilot


class ModeRole(enum.StrEnum):
    OFFBOARD = "offboard"  # the GCS's setpoints fly the vehicle (PX4 OFFBOARD, ArduPilot GUIDED)
    HOLD = "hold"  # hold position (AUTO.LOITER / LOITER)
    LAND = "land"
    RTL = "rtl"
    TAKEOFF = "takeoff"  # the autopilot's own climb (AUTO.TAKEOFF / GUIDED)


def mode_for(autopilot: Autopilot | None, role: ModeRole | str) -> str:
    """The mode `autopilot` uses for `role` (PX4's table when the autopilot is unknown or generic)."""
    table = codec.ROLE_MODES.get(autopilot or Autopilot.PX4, codec.ROLE_MODES[Autopilot.PX4])
    return table[ModeRole(role)]
