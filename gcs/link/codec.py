"""Pure MAVLink encodings: setpoint → SET_POSITION_TARGET_LOCAL_NED fields, flight-mode tables, decode helpers.

Owns the per-autopilot rules that real users trip over (mavlink-notes §2, §4): which frame and type_mask each
autopilot accepts, PX4's packed custom_mode vs ArduCopter's mode numbers, how DO_SET_MODE is parameterised.
Must not: do I/O, hold state, or read a clock (callers pass `time_boot_ms`).
"""

from __future__ import annotations

import enum
import math
from typing import Any

from gcs.core.types import Setpoint, SetpointFrame

# POSITION_TARGET_TYPEMASK bits: a set bit means "ignore this field".
IGNORE_X, IGNORE_Y, IGNORE_Z = 1, 2, 4
IGNORE_VX, IGNORE_VY, IGNORE_VZ = 8, 16, 32
IGNORE_AX, IGNORE_AY, IGNORE_AZ = 64, 128, 256
FORCE_SET = 512
IGNORE_YAW, IGNORE_YAW_RATE = 1024, 2048
IGNORE_POS = IGNORE_X | IGNORE_Y | IGNORE_Z
IGNORE_VEL = IGNORE_VX | IGNORE_VY | IGNORE_VZ
IGNORE_ACC = IGNORE_AX | IGNORE_AY | IGNORE_AZ

MAV_AUTOPILOT_ARDUPILOTMEGA = 3
MAV_AUTOPILOT_INVALID = 8
MAV_AUTOPILOT_PX4 = 12
MAV_MODE_FLAG_SAFETY_ARMED = 128
MAV_MODE_FLAG_CUSTOM_MODE_ENABLED = 1


class Autopilot(str, enum.Enum):
    """Autopilot flavour, detected from HEARTBEAT.autopilot."""

    PX4 = "px4"
    ARDUPILOT = "ardupilot"
    GENERIC = "generic"

    @classmethod
    def from_heartbeat(cls, autopilot_field: int) -> Autopilot:
        if autopilot_field == MAV_AUTOPILOT_PX4:
            return cls.PX4
        if autopilot_field == MAV_AUTOPILOT_ARDUPILOTMEGA:
            return cls.ARDUPILOT
        return cls.GENERIC


class SetpointError(ValueError):
    """A setpoint this autopilot would drop or misread (e.g. a position in BODY_NED)."""


def type_mask_for(sp: Setpoint, autopilot: Autopilot) -> tuple[int, int]:
    """(type_mask, MAV_FRAME) for a setpoint, or SetpointError if the autopilot would reject/misread it.

    Rules: at least one of position/velocity/acceleration (ArduCopter ignores yaw-only targets); an explicit yaw
    or yaw rate is mandatory (with both yaw bits ignored ArduCopter auto-yaws, ArduPilot #22840); BODY_NED carries
    no position (PX4 discards it, ArduCopter reads it as an offset from the vehicle); ArduCopter reads yaw as
    relative in BODY_NED, so only a yaw rate is accepted there; FORCE_SET is never used (PX4 rejects it).
    """
    if sp.pos_ned_m is None and sp.vel_ned_m_s is None and sp.acc_ned_m_s2 is None:
        raise SetpointError("setpoint has no position, velocity or acceleration")
    if sp.yaw_rad is None and sp.yaw_rate_rad_s is None:
        raise SetpointError("setpoint has neither yaw nor yaw rate (autopilots then pick their own heading)")
    frame = SetpointFrame(sp.frame)
    if frame == SetpointFrame.BODY_NED:
        if sp.pos_ned_m is not None:
            raise SetpointError("position in BODY_NED: PX4 discards it and ArduCopter reads it as an offset")
        if autopilot == Autopilot.ARDUPILOT and sp.yaw_rad is not None:
            raise SetpointError("yaw angle in BODY_NED: ArduCopter reads it as relative; send a yaw rate")
    for name, vec in (("pos_ned_m", sp.pos_ned_m), ("vel_ned_m_s", sp.vel_ned_m_s), ("acc_ned_m_s2", sp.acc_ned_m_s2)):
        if vec is not None and not all(math.isfinite(v) for v in vec):
            raise SetpointError(f"{name} is not finite: {vec}")
    for name, val in (("yaw_rad", sp.yaw_rad), ("yaw_rate_rad_s", sp.yaw_rate_rad_s)):
        if val is not None and not math.isfinite(val):
            raise SetpointError(f"{name} is not finite: {val}")
    mask = 0
    if sp.pos_ned_m is None:
        mask |= IGNORE_POS
    if sp.vel_ned_m_s is None:
        mask |= IGNORE_VEL
    if sp.acc_ned_m_s2 is None:
        mask |= IGNORE_ACC
    if sp.yaw_rad is None:
        mask |= IGNORE_YAW
    if sp.yaw_rate_rad_s is None:
        mask |= IGNORE_YAW_RATE
    return mask, int(frame)


def setpoint_fields(
    sp: Setpoint, autopilot: Autopilot, time_boot_ms: int, target_system: int, target_component: int
) -> dict[str, float | int]:
    """Keyword arguments for `mav.set_position_target_local_ned_encode` (ignored fields are sent as 0)."""
    mask, frame = type_mask_for(sp, autopilot)
    pos = sp.pos_ned_m or (0.0, 0.0, 0.0)
    vel = sp.vel_ned_m_s or (0.0, 0.0, 0.0)
    acc = sp.acc_ned_m_s2 or (0.0, 0.0, 0.0)
    return dict(
        time_boot_ms=int(time_boot_ms) & 0xFFFFFFFF,
        target_system=target_system,
        target_component=target_component,
        coordinate_frame=frame,
        type_mask=mask,
        x=float(pos[0]),
        y=float(pos[1]),
        z=float(pos[2]),
        vx=float(vel[0]),
        vy=float(vel[1]),
        vz=float(vel[2]),
        afx=float(acc[0]),
        afy=float(acc[1]),
        afz=float(acc[2]),
        yaw=float(sp.yaw_rad or 0.0),
        yaw_rate=float(sp.yaw_rate_rad_s or 0.0),
    )


# ---- flight modes -------------------------------------------------------------------------------------------

PX4_MODES: dict[str, tuple[int, int]] = {  # name -> (main_mode, sub_mode); custom_mode = main<<16 | sub<<24
    "MANUAL": (1, 0),
    "ALTCTL": (2, 0),
    "POSCTL": (3, 0),
    "AUTO.READY": (4, 1),
    "AUTO.TAKEOFF": (4, 2),
    "AUTO.LOITER": (4, 3),
    "AUTO.MISSION": (4, 4),
    "AUTO.RTL": (4, 5),
    "AUTO.LAND": (4, 6),
    "AUTO.FOLLOW_TARGET": (4, 8),
    "AUTO.PRECLAND": (4, 9),
    "ACRO": (5, 0),
    "OFFBOARD": (6, 0),
    "STABILIZED": (7, 0),
    "RATTITUDE": (8, 0),
}

ARDUCOPTER_MODES: dict[str, int] = {
    "STABILIZE": 0,
    "ACRO": 1,
    "ALT_HOLD": 2,
    "AUTO": 3,
    "GUIDED": 4,
    "LOITER": 5,
    "RTL": 6,
    "CIRCLE": 7,
    "LAND": 9,
    "DRIFT": 11,
    "SPORT": 13,
    "FLIP": 14,
    "AUTOTUNE": 15,
    "POSHOLD": 16,
    "BRAKE": 17,
    "THROW": 18,
    "AVOID_ADSB": 19,
    "GUIDED_NOGPS": 20,
    "SMART_RTL": 21,
    "FLOWHOLD": 22,
    "FOLLOW": 23,
    "ZIGZAG": 24,
    "SYSTEMID": 25,
    "AUTOROTATE": 26,
    "AUTO_RTL": 27,
    "TURTLE": 28,
}
_ARDUCOPTER_NAMES = {v: k for k, v in ARDUCOPTER_MODES.items()}

# Role -> mode name per autopilot (MAVSDK's mapping for Copter).
ROLE_MODES: dict[Autopilot, dict[str, str]] = {
    Autopilot.PX4: {
        "offboard": "OFFBOARD",
        "hold": "AUTO.LOITER",
        "land": "AUTO.LAND",
        "rtl": "AUTO.RTL",
        "takeoff": "AUTO.TAKEOFF",
    },
    Autopilot.ARDUPILOT: {"offboard": "GUIDED", "hold": "LOITER", "land": "LAND", "rtl": "RTL", "takeoff": "GUIDED"},
}


def px4_custom_mode(name: str) -> int:
    main, sub = PX4_MODES[name]
    return (main << 16) | (sub << 24)


def decode_mode(autopilot: Autopilot, custom_mode: int) -> str:
    """Mode name for a HEARTBEAT custom_mode ("UNKNOWN(n)" when not in the table)."""
    if autopilot == Autopilot.PX4:
        main, sub = (custom_mode >> 16) & 0xFF, (custom_mode >> 24) & 0xFF
        for name, (m, s) in PX4_MODES.items():
            if m == main and (s == sub or main != 4):
                return name
        return f"UNKNOWN({custom_mode})"
    if autopilot == Autopilot.ARDUPILOT:
        return _ARDUCOPTER_NAMES.get(custom_mode, f"UNKNOWN({custom_mode})")
    return f"UNKNOWN({custom_mode})"


def encode_mode(autopilot: Autopilot, name: str) -> int:
    """custom_mode for a mode name; KeyError (with the known names) if this autopilot has no such mode."""
    key = name.upper()
    if autopilot == Autopilot.PX4 and key in PX4_MODES:
        return px4_custom_mode(key)
    if autopilot == Autopilot.ARDUPILOT and key in ARDUCOPTER_MODES:
        return ARDUCOPTER_MODES[key]
    known = sorted(PX4_MODES if autopilot == Autopilot.PX4 else ARDUCOPTER_MODES)
    raise KeyError(f"{autopilot.value} has no mode {name!r} (known: {', '.join(known)})")


def set_mode_params(autopilot: Autopilot, name: str, armed: bool = False) -> tuple[float, float, float]:
    """(param1, param2, param3) of MAV_CMD_DO_SET_MODE for a mode name.

    PX4 takes main/sub mode as small floats (not the packed value); ArduPilot takes the mode number in p2.
    p1 always carries CUSTOM_MODE_ENABLED (ArduPilot answers UNSUPPORTED without it).
    """
    key = name.upper()
    base = float(MAV_MODE_FLAG_CUSTOM_MODE_ENABLED | (MAV_MODE_FLAG_SAFETY_ARMED if armed else 0))
    if autopilot == Autopilot.PX4:
        if key not in PX4_MODES:
            encode_mode(autopilot, name)
        main, sub = PX4_MODES[key]
        return base, float(main), float(sub)
    return base, float(encode_mode(autopilot, name)), 0.0


# ---- telemetry decode helpers ---------------------------------------------------------------------------------


def is_armed(base_mode: int) -> bool:
    return bool(base_mode & MAV_MODE_FLAG_SAFETY_ARMED)


def statustext_text(msg: Any) -> str:
    """STATUSTEXT.text as str (pymavlink gives str or bytes depending on version), NULs stripped."""
    text = msg.text
    if isinstance(text, bytes):
        text = text.decode("utf-8", "replace")
    return text.rstrip("\x00").strip()
