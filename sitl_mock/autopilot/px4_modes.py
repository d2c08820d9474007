"""PX4's flight modes as the mock knows them: names, the packed custom_mode, and which ones it flies.

Owns: `Px4Mode`, `px4_custom_mode`, the (main, sub) mode table, the names PX4's STATUSTEXTs use, and the
mode sets the PX4 rules test against. Must not: hold state or decide anything (`personality_px4` does).
"""

from __future__ import annotations

from enum import StrEnum


class Px4Mode(StrEnum):
    MANUAL = "MANUAL"
    ALTCTL = "ALTCTL"
    POSCTL = "POSCTL"
    AUTO_READY = "AUTO.READY"
    AUTO_TAKEOFF = "AUTO.TAKEOFF"
    AUTO_LOITER = "AUTO.LOITER"
    AUTO_MISSION = "AUTO.MISSION"
    AUTO_RTL = "AUTO.RTL"
    AUTO_LAND = "AUTO.LAND"
    AUTO_FOLLOW_TARGET = "AUTO.FOLLOW_TARGET"
    AUTO_PRECLAND = "AUTO.PRECLAND"
    ACRO = "ACRO"
    OFFBOARD = "OFFBOARD"
    STABILIZED = "STABILIZED"


_P = Px4Mode


def px4_custom_mode(main: int, sub: int = 0) -> int:
    """PX4's packed custom_mode: main mode in byte 2, sub mode in byte 3."""
    return (int(main) & 0xFF) << 16 | (int(sub) & 0xFF) << 24


PX4_MODES: dict[str, tuple[int, int]] = {
    _P.MANUAL: (1, 0),
    _P.ALTCTL: (2, 0),
    _P.POSCTL: (3, 0),
    _P.AUTO_READY: (4, 1),
    _P.AUTO_TAKEOFF: (4, 2),
    _P.AUTO_LOITER: (4, 3),
    _P.AUTO_MISSION: (4, 4),
    _P.AUTO_RTL: (4, 5),
    _P.AUTO_LAND: (4, 6),
    _P.AUTO_FOLLOW_TARGET: (4, 8),
    _P.AUTO_PRECLAND: (4, 9),
    _P.ACRO: (5, 0),
    _P.OFFBOARD: (6, 0),
    _P.STABILIZED: (7, 0),
}
BY_PAIR = {v: k for k, v in PX4_MODES.items()}
HUMAN: dict[str, str] = {
    _P.MANUAL: "Manual",
    _P.ALTCTL: "Altitude",
    _P.POSCTL: "Position",
    _P.AUTO_READY: "Auto",
    _P.AUTO_TAKEOFF: "Takeoff",
    _P.AUTO_LOITER: "Hold",
    _P.AUTO_MISSION: "Mission",
    _P.AUTO_RTL: "Return",
    _P.AUTO_LAND: "Land",
    _P.AUTO_FOLLOW_TARGET: "Follow Target",
    _P.AUTO_PRECLAND: "Precision Land",
    _P.ACRO: "Acro",
    _P.OFFBOARD: "Offboard",
    _P.STABILIZED: "Stabilized",
}
MANUAL_MODES = {_P.MANUAL, _P.ALTCTL, _P.STABILIZED, _P.ACRO}
FLOWN = {_P.POSCTL, _P.OFFBOARD, _P.AUTO_TAKEOFF, _P.AUTO_LOITER, _P.AUTO_LAND, _P.AUTO_RTL}
NEED_POSITION = (_P.AUTO_RTL, _P.AUTO_LOITER, _P.AUTO_TAKEOFF, _P.AUTO_LAND, _P.POSCTL)
# After a disarm PX4 returns to the last mode the user chose that is not one of these (UserModeIntention).
NOT_KEPT_AFTER_DISARM = {_P.AUTO_TAKEOFF, _P.AUTO_LAND, _P.AUTO_RTL, _P.AUTO_PRECLAND}
