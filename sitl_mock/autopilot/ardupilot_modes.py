"""ArduCopter's flight modes as the mock knows them: names, numbers, and which ones it flies.

Owns: `ArduMode`, the custom_mode numbers (Copter's `Mode::Number`), and the mode sets the ArduCopter rules
test against. Must not: hold state or decide anything (`personality_ardupilot` does).
"""

from __future__ import annotations

from enum import StrEnum


class ArduMode(StrEnum):
    STABILIZE = "STABILIZE"
    ACRO = "ACRO"
    ALT_HOLD = "ALT_HOLD"
    AUTO = "AUTO"
    GUIDED = "GUIDED"
    LOITER = "LOITER"
    RTL = "RTL"
    CIRCLE = "CIRCLE"
    LAND = "LAND"
    DRIFT = "DRIFT"
    SPORT = "SPORT"
    FLIP = "FLIP"
    AUTOTUNE = "AUTOTUNE"
    POSHOLD = "POSHOLD"
    BRAKE = "BRAKE"
    THROW = "THROW"
    AVOID_ADSB = "AVOID_ADSB"
    GUIDED_NOGPS = "GUIDED_NOGPS"
    SMART_RTL = "SMART_RTL"
    FLOWHOLD = "FLOWHOLD"
    FOLLOW = "FOLLOW"
    ZIGZAG = "ZIGZAG"
    SYSTEMID = "SYSTEMID"
    AUTOROTATE = "AUTOROTATE"
    AUTO_RTL = "AUTO_RTL"
    TURTLE = "TURTLE"


_A = ArduMode

AP_MODES: dict[str, int] = {
    _A.STABILIZE: 0,
    _A.ACRO: 1,
    _A.ALT_HOLD: 2,
    _A.AUTO: 3,
    _A.GUIDED: 4,
    _A.LOITER: 5,
    _A.RTL: 6,
    _A.CIRCLE: 7,
    _A.LAND: 9,
    _A.DRIFT: 11,
    _A.SPORT: 13,
    _A.FLIP: 14,
    _A.AUTOTUNE: 15,
    _A.POSHOLD: 16,
    _A.BRAKE: 17,
    _A.THROW: 18,
    _A.AVOID_ADSB: 19,
    _A.GUIDED_NOGPS: 20,
    _A.SMART_RTL: 21,
    _A.FLOWHOLD: 22,
    _A.FOLLOW: 23,
    _A.ZIGZAG: 24,
    _A.SYSTEMID: 25,
    _A.AUTOROTATE: 26,
    _A.AUTO_RTL: 27,
    _A.TURTLE: 28,
}
BY_NUMBER = {v: k for k, v in AP_MODES.items()}
FLOWN = {_A.STABILIZE, _A.ALT_HOLD, _A.GUIDED, _A.LOITER, _A.RTL, _A.LAND, _A.POSHOLD, _A.BRAKE}
GUIDED_FLAG_MODES = {
    _A.AUTO,
    _A.AUTO_RTL,
    _A.RTL,
    _A.LOITER,
    _A.AVOID_ADSB,
    _A.FOLLOW,
    _A.GUIDED,
    _A.CIRCLE,
    _A.POSHOLD,
    _A.BRAKE,
    _A.SMART_RTL,
}
REQUIRES_POSITION = {
    _A.AUTO,
    _A.GUIDED,
    _A.LOITER,
    _A.RTL,
    _A.CIRCLE,
    _A.POSHOLD,
    _A.BRAKE,
    _A.SMART_RTL,
    _A.FOLLOW,
    _A.ZIGZAG,
    _A.AUTO_RTL,
    _A.AVOID_ADSB,
}
ARMABLE = {
    _A.STABILIZE,
    _A.ACRO,
    _A.ALT_HOLD,
    _A.GUIDED,
    _A.LOITER,
    _A.POSHOLD,
    _A.SPORT,
    _A.DRIFT,
    _A.FLOWHOLD,
    _A.THROW,
    _A.ZIGZAG,
}
USER_TAKEOFF = {_A.GUIDED, _A.LOITER, _A.POSHOLD}  # modes whose do_user_takeoff accepts a GCS takeoff
