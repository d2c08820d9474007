"""The mock autopilot's parameter tables: a real, ordered subset of PX4's and ArduCopter's parameters.

Owns the parameter names, defaults, MAVLink types, ranges and the validation of writes. It must not know
about MAVLink framing (the endpoint encodes PARAM_VALUE) nor about the simulator (the autopilot maps the
values that drive the mock into `sim.limits` / `sim.gains` through `ParamTable.subscribe`).

Order, count and indices are fixed per personality, as QGroundControl and MAVSDK require for a download.
Defaults are the real firmware defaults (PX4 main after v1.16 / ArduCopter 4.6-4.7) unless a comment says
otherwise. Units follow the firmware: PX4 in SI units and degrees; ArduPilot in cm, cm/s, cdeg, ms where
the real parameter is.

Writes are validated like this: unknown names raise `KeyError`; non-finite values are refused (the stored
value is returned unchanged, as ArduPilot does for NaN); integer parameters are rounded; values are clamped
to the documented range (a simplification: PX4 and ArduPilot store out-of-range values and only clamp at
use — clamping here keeps the simulation inside its envelope).
"""

from __future__ import annotations

import enum
import math
from collections.abc import Callable, Iterator, Mapping
from dataclasses import dataclass

from pymavlink.dialects.v20 import ardupilotmega as mavlink

INT8 = mavlink.MAV_PARAM_TYPE_INT8  # 2
INT16 = mavlink.MAV_PARAM_TYPE_INT16  # 4
INT32 = mavlink.MAV_PARAM_TYPE_INT32  # 6
REAL32 = mavlink.MAV_PARAM_TYPE_REAL32  # 9
_INT_TYPES = (
    mavlink.MAV_PARAM_TYPE_UINT8,
    INT8,
    mavlink.MAV_PARAM_TYPE_UINT16,
    INT16,
    mavlink.MAV_PARAM_TYPE_UINT32,
    INT32,
)


class Personality(enum.Enum):
    """Which real autopilot the mock imitates."""

    PX4 = "px4"
    ARDUPILOT = "ardupilot"

    @classmethod
    def parse(cls, value: str | Personality) -> Personality:
        if isinstance(value, Personality):
            return value
        try:
            return cls(str(value).strip().lower())
        except ValueError:
            raise ValueError(f"unknown autopilot personality {value!r} (px4 or ardupilot)") from None


@dataclass(frozen=True, slots=True)
class ParamSpec:
    """One parameter: firmware name (<= 16 chars), default, MAV_PARAM_TYPE, inclusive range, unit, meaning."""

    name: str
    default: float
    type: int
    min: float
    max: float
    unit: str = ""
    doc: str = ""


def _p(name: str, default: float, ptype: int, lo: float, hi: float, unit: str = "", doc: str = "") -> ParamSpec:
    assert len(name) <= 16, name
    return ParamSpec(name, float(default), ptype, float(lo), float(hi), unit, doc)


PX4_PARAMS: tuple[ParamSpec, ...] = (
    # system
    _p("SYS_AUTOSTART", 10040, INT32, 0, 9999999, "", "airframe (10040 = sihsim_quadx)"),
    _p("SYS_AUTOCONFIG", 0, INT32, 0, 2),
    _p("MAV_SYS_ID", 1, INT32, 1, 250),
    _p("MAV_COMP_ID", 1, INT32, 1, 250),
    _p("MAV_TYPE", 2, INT32, 0, 28, "", "MAV_TYPE (2 quadrotor)"),
    _p("MAV_FWDEXTSP", 1, INT32, 0, 1, "", "forward external setpoint messages"),
    # multicopter position control: limits
    _p("MPC_XY_VEL_MAX", 12.0, REAL32, 0.0, 20.0, "m/s", "maximum horizontal velocity"),
    _p("MPC_XY_CRUISE", 5.0, REAL32, 3.0, 20.0, "m/s", "horizontal cruise speed in auto modes"),
    _p("MPC_Z_VEL_MAX_UP", 3.0, REAL32, 0.5, 8.0, "m/s", "maximum ascent velocity"),
    _p("MPC_Z_VEL_MAX_DN", 1.5, REAL32, 0.5, 4.0, "m/s", "maximum descent velocity"),
    _p("MPC_TILTMAX_AIR", 45.0, REAL32, 20.0, 89.0, "deg", "maximum tilt in air"),
    _p("MPC_ACC_HOR", 3.0, REAL32, 2.0, 15.0, "m/s^2", "horizontal acceleration in auto modes"),
    _p("MPC_ACC_HOR_MAX", 5.0, REAL32, 2.0, 15.0, "m/s^2", "maximum horizontal acceleration"),
    _p("MPC_ACC_UP_MAX", 4.0, REAL32, 2.0, 15.0, "m/s^2"),
    _p("MPC_ACC_DOWN_MAX", 3.0, REAL32, 2.0, 15.0, "m/s^2"),
    _p("MPC_JERK_AUTO", 4.0, REAL32, 1.0, 80.0, "m/s^3"),
    _p("MPC_YAWRAUTO_MAX", 45.0, REAL32, 5.0, 360.0, "deg/s", "yaw rate in auto modes"),
    _p("MC_YAWRATE_MAX", 200.0, REAL32, 0.0, 1800.0, "deg/s", "maximum yaw rate (offboard yaw tracking)"),
    _p("MPC_Z_V_AUTO_UP", 3.0, REAL32, 0.5, 8.0, "m/s", "ascent speed in auto modes"),
    _p("MPC_Z_V_AUTO_DN", 1.5, REAL32, 0.5, 4.0, "m/s", "descent speed in auto modes"),
    _p("MPC_TKO_SPEED", 1.5, REAL32, 1.0, 5.0, "m/s", "takeoff climb rate"),
    _p("MPC_TKO_RAMP_T", 3.0, REAL32, 0.0, 5.0, "s"),
    _p("MPC_LAND_SPEED", 0.7, REAL32, 0.6, 4.0, "m/s", "landing descent rate below MPC_LAND_ALT2"),
    _p("MPC_LAND_ALT1", 10.0, REAL32, 0.0, 122.0, "m", "start slowing down the descent"),
    _p("MPC_LAND_ALT2", 5.0, REAL32, 0.0, 122.0, "m", "descend at MPC_LAND_SPEED below"),
    _p("MPC_THR_HOVER", 0.5, REAL32, 0.1, 0.8, "", "hover thrust"),
    # multicopter position control: gains (shown as what the mock's cascade flies)
    _p("MPC_XY_P", 0.95, REAL32, 0.0, 2.0, "1/s"),
    _p("MPC_Z_P", 1.0, REAL32, 0.1, 1.5, "1/s"),
    _p("MPC_XY_VEL_P_ACC", 1.8, REAL32, 1.2, 5.0, "1/s"),
    _p("MPC_XY_VEL_I_ACC", 0.4, REAL32, 0.0, 60.0, "1/s^2"),
    _p("MPC_XY_VEL_D_ACC", 0.2, REAL32, 0.1, 2.0, ""),
    _p("MPC_Z_VEL_P_ACC", 4.0, REAL32, 2.0, 15.0, "1/s"),
    _p("MPC_Z_VEL_I_ACC", 2.0, REAL32, 0.2, 3.0, "1/s^2"),
    _p("MPC_Z_VEL_D_ACC", 0.0, REAL32, 0.0, 2.0, ""),
    _p("MC_ROLL_P", 6.5, REAL32, 0.0, 12.0, "1/s"),
    _p("MC_PITCH_P", 6.5, REAL32, 0.0, 12.0, "1/s"),
    _p("MC_YAW_P", 2.8, REAL32, 0.0, 5.0, "1/s"),
    # navigator / mission
    _p("MIS_TAKEOFF_ALT", 2.5, REAL32, 0.0, 1000.0, "m", "takeoff altitude above home"),
    _p("NAV_ACC_RAD", 10.0, REAL32, 0.05, 200.0, "m"),
    _p("NAV_MC_ALT_RAD", 0.8, REAL32, 0.05, 200.0, "m", "altitude acceptance radius"),
    _p("RTL_RETURN_ALT", 60.0, REAL32, 0.0, 150.0, "m", "return altitude above home"),
    _p("RTL_DESCEND_ALT", 30.0, REAL32, 2.0, 100.0, "m", "descend to this altitude above home, then land"),
    _p("RTL_CONE_ANG", 45, INT32, 0, 90, "deg", "return cone half angle (0: always RTL_RETURN_ALT)"),
    _p("RTL_LAND_DELAY", 0.0, REAL32, -1.0, 300.0, "s", "hover time at RTL_DESCEND_ALT (-1: stay)"),
    # commander: arming, failsafes
    _p("COM_OF_LOSS_T", 1.0, REAL32, 0.0, 60.0, "s", "offboard signal lost after this time"),
    _p(
        "COM_OBL_RC_ACT",
        0,
        INT32,
        0,
        7,
        "",
        "offboard loss action: 0 Position, 1 Altitude, 2 Manual, 3 Return, 4 Land, 5 Hold, 6 Terminate, 7 Disarm",
    ),
    _p("COM_DL_LOSS_T", 10, INT32, 5, 300, "s", "data link lost after this time without GCS heartbeat"),
    _p(
        "NAV_DLL_ACT",
        0,
        INT32,
        0,
        6,
        "",
        "data link loss action: 0 Disabled, 1 Hold, 2 Return, 3 Land, 5 Terminate, 6 Disarm",
    ),
    _p("COM_DISARM_LAND", 2.0, REAL32, -1.0, 20.0, "s", "auto-disarm after landing (<0 off)"),
    _p("COM_DISARM_PRFLT", 10.0, REAL32, -1.0, 20.0, "s", "auto-disarm without takeoff (<0 off)"),
    _p("COM_TAKEOFF_ACT", 0, INT32, 0, 1, "", "after takeoff: 0 Hold, 1 Mission"),
    _p("COM_RC_IN_MODE", 3, INT32, 0, 4),
    _p("COM_RCL_EXCEPT", 0, INT32, 0, 31),
    _p("COM_ARM_WO_GPS", 1, INT32, 0, 2),
    _p("COM_LOW_BAT_ACT", 0, INT32, 0, 3, "", "0 warning, 2 land, 3 return-or-land"),
    _p("COM_FAIL_ACT_T", 5.0, REAL32, 0.0, 25.0, "s"),
    # geofence
    _p("GF_ACTION", 2, INT32, 0, 5, "", "0 none, 1 warning, 2 hold, 3 return, 4 terminate, 5 land"),
    _p("GF_MAX_HOR_DIST", 0.0, REAL32, 0.0, 10000.0, "m", "horizontal fence radius around home (0 off)"),
    _p("GF_MAX_VER_DIST", 0.0, REAL32, 0.0, 10000.0, "m", "fence height above home (0 off)"),
    _p("GF_ALTMODE", 0, INT32, 0, 1),
    # battery
    _p("BAT1_N_CELLS", 4, INT32, 1, 16, "", "series cells (older PX4: BAT_N_CELLS)"),
    _p("BAT1_CAPACITY", 5000.0, REAL32, -1.0, 100000.0, "mAh", "mock default; PX4 default -1 (unknown)"),
    _p("BAT1_V_CHARGED", 4.05, REAL32, 0.0, 5.0, "V"),
    _p("BAT1_V_EMPTY", 3.6, REAL32, 0.0, 5.0, "V"),
    _p("BAT1_R_INTERNAL", 0.005, REAL32, -1.0, 0.2, "Ohm", "per cell"),
    _p("BAT_LOW_THR", 0.15, REAL32, 0.12, 0.5),
    _p("BAT_CRIT_THR", 0.07, REAL32, 0.05, 0.25),
    _p("BAT_EMERGEN_THR", 0.05, REAL32, 0.03, 0.1),
    # RC: the simulated transmitter (sitl_mock.autopilot.rc)
    _p("RC_MAP_FLTMODE", 5, INT32, 0, 18, "", "mode switch channel (mock default; PX4 default 0 = none)"),
    _p("COM_FLTMODE1", 2, INT32, -1, 13, "", "switch position 1: 2 Position (mock default; PX4 -1)"),
    _p("COM_FLTMODE2", 4, INT32, -1, 13, "", "position 2: 4 Hold (mock default)"),
    _p("COM_FLTMODE3", 5, INT32, -1, 13, "", "position 3: 5 Return (mock default)"),
    _p("COM_FLTMODE4", 11, INT32, -1, 13, "", "position 4: 11 Land (mock default)"),
    _p("COM_FLTMODE5", -1, INT32, -1, 13, "", "-1 unassigned, 0 Manual, 1 Altitude, 7 Offboard, ..."),
    _p("COM_FLTMODE6", -1, INT32, -1, 13),
    _p("COM_RC_OVERRIDE", 1, INT32, 0, 3, "", "sticks take over: bit0 in auto modes, bit1 in Offboard"),
    _p("MAV_SIGN_CFG", 0, INT32, 0, 2, "", "MAVLink signing: 0 optional, 1 required except USB, 2 always"),
    _p("COM_RC_STICK_OV", 30.0, REAL32, 5.0, 80.0, "%", "stick deflection that takes over"),
)

ARDUPILOT_PARAMS: tuple[ParamSpec, ...] = (
    _p("FORMAT_VERSION", 120, INT16, 0, 32767),
    _p("SYSID_THISMAV", 1, INT16, 1, 255),
    _p("SYSID_MYGCS", 255, INT16, 1, 255, "", "only this GCS sysid refreshes the GCS failsafe"),
    _p("FRAME_CLASS", 1, INT8, 0, 16, "", "1 quad"),
    _p("FRAME_TYPE", 1, INT8, 0, 19, "", "1 X"),
    _p("INITIAL_MODE", 0, INT8, 0, 29, "", "mode after boot (0 STABILIZE)"),
    _p("ARMING_CHECK", 1, INT32, 0, 0x7FFFFFFF),
    _p("DISARM_DELAY", 10, INT8, 0, 127, "s", "auto-disarm on the ground (0 off)"),
    # waypoint navigation (GUIDED/AUTO/RTL kinematics)
    _p("WPNAV_SPEED", 1000.0, REAL32, 20.0, 2000.0, "cm/s"),
    _p("WPNAV_SPEED_UP", 250.0, REAL32, 10.0, 1000.0, "cm/s"),
    _p("WPNAV_SPEED_DN", 150.0, REAL32, 10.0, 500.0, "cm/s"),
    _p("WPNAV_ACCEL", 250.0, REAL32, 50.0, 500.0, "cm/s/s"),
    _p("WPNAV_ACCEL_Z", 100.0, REAL32, 50.0, 500.0, "cm/s/s"),
    _p("WPNAV_RADIUS", 200.0, REAL32, 5.0, 1000.0, "cm"),
    _p("LOIT_SPEED", 1250.0, REAL32, 20.0, 3500.0, "cm/s"),
    _p("ANGLE_MAX", 3000, INT16, 1000, 8000, "cdeg", "maximum lean angle"),
    _p("ATC_SLEW_YAW", 6000.0, REAL32, 500.0, 18000.0, "cdeg/s", "yaw slew rate"),
    _p("PILOT_SPEED_UP", 250, INT16, 50, 500, "cm/s"),
    _p("PILOT_TKOFF_ALT", 0.0, REAL32, 0.0, 1000.0, "cm"),
    # GUIDED
    _p("GUID_TIMEOUT", 3.0, REAL32, 0.1, 5.0, "s", "velocity/acceleration targets expire"),
    _p("GUID_OPTIONS", 0, INT32, 0, 255),
    # failsafes
    _p(
        "FS_GCS_ENABLE",
        0,
        INT8,
        0,
        7,
        "",
        "0 off, 1 RTL, 3 SmartRTL->RTL, 4 SmartRTL->Land, 5 Land, 6 DO_LAND_START/RTL, 7 Brake->Land",
    ),
    _p("FS_GCS_TIMEOUT", 5.0, REAL32, 2.0, 120.0, "s"),
    _p("FS_OPTIONS", 0, INT32, 0, 0xFFFF),
    _p("FS_THR_ENABLE", 1, INT8, 0, 7),
    # landing and RTL
    _p("LAND_SPEED", 50, INT16, 30, 200, "cm/s", "final descent rate"),
    _p("LAND_SPEED_HIGH", 0, INT16, 0, 500, "cm/s", "descent above LAND_ALT_LOW (0: WPNAV_SPEED_DN)"),
    _p("LAND_ALT_LOW", 1000, INT16, 100, 10000, "cm"),
    _p("RTL_ALT", 1500, INT32, 30, 300000, "cm", "return altitude above home (0: current)"),
    _p("RTL_ALT_FINAL", 0, INT32, 0, 1000, "cm", "final altitude (0: land)"),
    _p("RTL_CLIMB_MIN", 0, INT16, 0, 3000, "cm"),
    _p("RTL_SPEED", 0, INT16, 0, 2000, "cm/s", "return speed (0: WPNAV_SPEED)"),
    _p("RTL_CONE_SLOPE", 3.0, REAL32, 0.5, 10.0, "", "return cone slope (< 0.5 off)"),
    _p("RTL_LOIT_TIME", 5000, INT32, 0, 60000, "ms", "hover above home before descending"),
    # position controller (shown as what the mock's cascade flies)
    _p("PSC_POSXY_P", 1.0, REAL32, 0.5, 2.0),
    _p("PSC_VELXY_P", 2.0, REAL32, 0.1, 6.0),
    _p("PSC_VELXY_I", 1.0, REAL32, 0.02, 1.0),
    _p("PSC_VELXY_D", 0.5, REAL32, 0.0, 1.0),
    _p("PSC_POSZ_P", 1.0, REAL32, 1.0, 3.0),
    _p("PSC_VELZ_P", 5.0, REAL32, 1.0, 8.0),
    _p("PSC_VELZ_I", 0.0, REAL32, 0.0, 10.0),
    _p("ATC_ANG_RLL_P", 4.5, REAL32, 3.0, 12.0),
    _p("ATC_ANG_PIT_P", 4.5, REAL32, 3.0, 12.0),
    _p("ATC_ANG_YAW_P", 4.5, REAL32, 3.0, 12.0),
    # fence
    _p("FENCE_ENABLE", 0, INT8, 0, 1),
    _p("FENCE_TYPE", 7, INT8, 0, 15, "", "bit0 altitude, bit1 circle, bit2 polygon"),
    _p("FENCE_ACTION", 1, INT8, 0, 7, "", "0 report, 1 RTL or land, 2 land, 3 SmartRTL, 4 brake, 5 SmartRTL->land"),
    _p("FENCE_ALT_MAX", 100.0, REAL32, 10.0, 1000.0, "m"),
    _p("FENCE_RADIUS", 300.0, REAL32, 30.0, 10000.0, "m"),
    _p("FENCE_MARGIN", 2.0, REAL32, 1.0, 10.0, "m"),
    # battery
    _p("BATT_MONITOR", 4, INT8, 0, 30, "", "4 analog voltage and current"),
    _p("BATT_CAPACITY", 5000, INT32, 0, 200000, "mAh", "mock default (ArduCopter SITL 3300)"),
    _p("BATT_LOW_VOLT", 10.5, REAL32, 0.0, 100.0, "V"),
    _p("BATT_CRT_VOLT", 0.0, REAL32, 0.0, 100.0, "V"),
    _p("BATT_FS_LOW_ACT", 0, INT8, 0, 5),
    _p("MOT_THST_HOVER", 0.35, REAL32, 0.125, 0.6875),
    # RC: the simulated transmitter (sitl_mock.autopilot.rc); the mode slots are mock defaults (Copter: 0)
    _p("FLTMODE_CH", 5, INT8, 0, 16, "", "mode switch channel"),
    _p("FLTMODE1", 5, INT8, 0, 29, "", "switch position 1: LOITER"),
    _p("FLTMODE2", 2, INT8, 0, 29, "", "position 2: ALT_HOLD"),
    _p("FLTMODE3", 16, INT8, 0, 29, "", "position 3: POSHOLD"),
    _p("FLTMODE4", 6, INT8, 0, 29, "", "position 4: RTL"),
    _p("FLTMODE5", 9, INT8, 0, 29, "", "position 5: LAND"),
    _p("FLTMODE6", 0, INT8, 0, 29, "", "position 6: STABILIZE"),
)

TABLES: dict[Personality, tuple[ParamSpec, ...]] = {
    Personality.PX4: PX4_PARAMS,
    Personality.ARDUPILOT: ARDUPILOT_PARAMS,
}


class ParamTable:
    """An ordered parameter table for one personality; writes are validated and announced to subscribers."""

    def __init__(self, personality: Personality | str, overrides: Mapping[str, float] | None = None) -> None:
        self.personality = Personality.parse(personality)
        self._specs: tuple[ParamSpec, ...] = TABLES[self.personality]
        self._index = {s.name: i for i, s in enumerate(self._specs)}
        self._values = [s.default for s in self._specs]
        self._subscribers: list[Callable[[str, float], None]] = []
        for name, value in (overrides or {}).items():
            self.set(name, value)

    # -------------------------------------------------------------------------------------------- reading
    def names(self) -> list[str]:
        return [s.name for s in self._specs]

    @property
    def count(self) -> int:
        return len(self._specs)

    def __len__(self) -> int:
        return len(self._specs)

    def __contains__(self, name: object) -> bool:
        return name in self._index

    def __iter__(self) -> Iterator[str]:
        return iter(self.names())

    def index_of(self, name: str) -> int:
        """Index of `name` (KeyError if unknown)."""
        return self._index[name]

    def name_at(self, index: int) -> str:
        """Name at `index` (IndexError if out of range, including negative indices)."""
        if not 0 <= index < len(self._specs):
            raise IndexError(f"param index {index} out of range 0..{len(self._specs) - 1}")
        return self._specs[index].name

    def spec(self, name: str) -> ParamSpec:
        return self._specs[self._index[name]]

    def get(self, name: str) -> float:
        return self._values[self._index[name]]

    def type_of(self, name: str) -> int:
        """MAV_PARAM_TYPE of `name` (PX4: INT32 6 or REAL32 9; ArduPilot: INT8 2, INT16 4, INT32 6, REAL32 9)."""
        return self._specs[self._index[name]].type

    def items(self) -> list[tuple[str, float]]:
        return [(s.name, v) for s, v in zip(self._specs, self._values)]

    # -------------------------------------------------------------------------------------------- writing
    def validate(self, name: str, value: float) -> float:
        """The value a write of `value` would store (see the module docstring for the rules)."""
        spec = self._specs[self._index[name]]
        current = self._values[self._index[name]]
        try:
            v = float(value)
        except (TypeError, ValueError):
            return current
        if not math.isfinite(v):
            return current
        if spec.type in _INT_TYPES:
            v = float(round(v))
        return min(spec.max, max(spec.min, v))

    def set(self, name: str, value: float) -> float:
        """Store a validated `value`; returns the stored value. Subscribers hear about real changes."""
        i = self._index[name]
        v = self.validate(name, value)
        changed = v != self._values[i]
        self._values[i] = v
        if changed:
            for fn in list(self._subscribers):
                fn(name, v)
        return v

    def reset_value(self, name: str, value: float) -> None:
        """Store a value without telling subscribers (used to show what the simulator really flies)."""
        self._values[self._index[name]] = self.validate(name, value)

    def subscribe(self, fn: Callable[[str, float], None]) -> None:
        """Call `fn(name, new_value)` after every write that changed a value."""
        self._subscribers.append(fn)
