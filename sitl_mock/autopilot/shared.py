"""Values every part of the mock's mode logic shares.

Owns: the MAV_RESULT / MAV_SEVERITY shortcuts, the type_mask bits, the SYS_STATUS sensor and estimator
flag sets, the logic rate, the value types the autopilot reports (`Heartbeat`, `PositionTargetEcho`) and
records (`ExternalSetpoint`), and the enums for setpoint kinds and failsafe causes. Must not: hold
per-vehicle state or import the other autopilot modules.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from enum import StrEnum
from typing import NamedTuple

from pymavlink.dialects.v20 import ardupilotmega as M

NAN = float("nan")
Vec3 = tuple[float, float, float]
LOGIC_HZ = 50.0  # mode logic / setpoint generation rate (PX4 navigator + mc_pos_control)

ACCEPTED = M.MAV_RESULT_ACCEPTED  # 0
TEMPORARILY_REJECTED = M.MAV_RESULT_TEMPORARILY_REJECTED  # 1
DENIED = M.MAV_RESULT_DENIED  # 2
UNSUPPORTED = M.MAV_RESULT_UNSUPPORTED  # 3
FAILED = M.MAV_RESULT_FAILED  # 4

SEV_CRITICAL = M.MAV_SEVERITY_CRITICAL  # 2 (PX4 mavlink_log_critical)
SEV_WARNING = M.MAV_SEVERITY_WARNING  # 4
SEV_INFO = M.MAV_SEVERITY_INFO  # 6

FORCE_ARM_MAGIC = 21196

# type_mask bits (set = ignore)
X, Y, Z, VX, VY, VZ, AX, AY, AZ = 1, 2, 4, 8, 16, 32, 64, 128, 256
FORCE, YAW, YAW_RATE = 512, 1024, 2048
POS_IGNORE, VEL_IGNORE, ACC_IGNORE = 7, 56, 448
AXIS_BITS = ((X, Y, Z), (VX, VY, VZ), (AX, AY, AZ))  # per axis of position, velocity, acceleration

# ------------------------------------------------------------------------------------- SYS_STATUS bits
ALWAYS_HEALTHY = (  # the sensors and controllers the mock never reports unhealthy
    M.MAV_SYS_STATUS_SENSOR_3D_GYRO
    | M.MAV_SYS_STATUS_SENSOR_3D_ACCEL
    | M.MAV_SYS_STATUS_SENSOR_3D_MAG
    | M.MAV_SYS_STATUS_SENSOR_ABSOLUTE_PRESSURE
    | M.MAV_SYS_STATUS_SENSOR_ANGULAR_RATE_CONTROL
    | M.MAV_SYS_STATUS_SENSOR_ATTITUDE_STABILIZATION
    | M.MAV_SYS_STATUS_SENSOR_YAW_POSITION
    | M.MAV_SYS_STATUS_SENSOR_Z_ALTITUDE_CONTROL
    | M.MAV_SYS_STATUS_SENSOR_XY_POSITION_CONTROL
    | M.MAV_SYS_STATUS_SENSOR_MOTOR_OUTPUTS
)
SENSORS_PRESENT = (  # those, plus the ones whose health the mock's state decides
    ALWAYS_HEALTHY
    | M.MAV_SYS_STATUS_SENSOR_GPS
    | M.MAV_SYS_STATUS_AHRS
    | M.MAV_SYS_STATUS_SENSOR_BATTERY
    | M.MAV_SYS_STATUS_PREARM_CHECK
)
ESTIMATOR_ALL_OK = (
    M.ESTIMATOR_ATTITUDE
    | M.ESTIMATOR_VELOCITY_HORIZ
    | M.ESTIMATOR_VELOCITY_VERT
    | M.ESTIMATOR_POS_HORIZ_REL
    | M.ESTIMATOR_POS_HORIZ_ABS
    | M.ESTIMATOR_POS_VERT_ABS
    | M.ESTIMATOR_PRED_POS_HORIZ_REL
    | M.ESTIMATOR_PRED_POS_HORIZ_ABS
)
ESTIMATOR_INIT = (
    M.ESTIMATOR_ATTITUDE | M.ESTIMATOR_VELOCITY_VERT | M.ESTIMATOR_POS_VERT_ABS | M.ESTIMATOR_CONST_POS_MODE
)


class Heartbeat(NamedTuple):
    type: int
    autopilot: int
    base_mode: int
    custom_mode: int
    system_status: int


@dataclass(frozen=True, slots=True)
class PositionTargetEcho:
    """The setpoint the position controller flies, as POSITION_TARGET_LOCAL_NED reports it (frame 1, NED)."""

    t_s: float  # vehicle time this target was last changed
    type_mask: int
    frame: int
    pos_ned_m: tuple[float, float, float]
    vel_ned_m_s: tuple[float, float, float]
    acc_ned_m_s2: tuple[float, float, float]
    yaw_rad: float
    yaw_rate_rad_s: float


class SetpointKind(StrEnum):
    """What an external (offboard / guided) setpoint sets."""

    PX4 = "px4"  # PX4 offboard: any combination of axes, NaN = not set
    POS = "pos"  # ArduCopter GUIDED sub-modes ...
    POSVEL = "posvel"
    VEL = "vel"
    ACC = "acc"


@dataclass(slots=True)
class ExternalSetpoint:
    """The last accepted offboard / guided setpoint (`yaw` may be changed later by CONDITION_YAW)."""

    kind: SetpointKind
    pos: tuple[float, float, float] | None
    vel: tuple[float, float, float]
    acc: tuple[float, float, float]
    yaw: float
    yaw_rate: float
    t: float  # vehicle time it arrived
    expired: bool = False  # ArduCopter: a GUID_TIMEOUT stop, not a target from the GCS
    auto_yaw: float = NAN  # ArduCopter: the heading auto-yaw chose for a position target


class FailsafeReason(StrEnum):
    OFFBOARD = "offboard"
    GCS = "gcs"
    BATTERY = "battery"
    GEOFENCE = "geofence"  # PX4's name
    FENCE = "fence"  # ArduCopter's name


def fin(v: float) -> bool:
    return v == v and v not in (math.inf, -math.inf)


def nan3() -> tuple[float, float, float]:
    return (NAN, NAN, NAN)
