"""The mock's flight logic: modes, arming, failsafes, setpoint handling — a PX4 or ArduCopter personality.

Owns what a real autopilot decides (which mode, armed or not, which setpoint the position controller flies,
what the HEARTBEAT/SYS_STATUS/EXTENDED_SYS_STATE fields say, which STATUSTEXTs go out), and nothing else:
no sockets, no asyncio, no clock reads. Every input carries `now_s`, the vehicle clock (= `sim.t_s`); the
runner calls `tick(now_s)` before each physics step (the mode logic itself runs at `LOGIC_HZ`). Physics and
the control cascade are `sitl_mock.sim.Simulator`'s; MAVLink encoding is `sitl_mock.endpoint`'s.

Behaviour follows the real firmware (PX4 commander/navigator/mavlink_receiver, ArduCopter mode_*.cpp,
events.cpp, GCS_Mavlink.cpp) and what real SITLs were observed to do (the project's MAVLink notes §1-4).
Deliberate simplifications, each also noted where it is coded:
- No RC: PX4 POSCTL behaves as Position mode with centred sticks (= hold); manual PX4 modes (MANUAL,
  ALTCTL, STABILIZED, ACRO) are refused like a PX4 without manual control input. PX4's offboard-loss action
  "Position"/"Altitude"/"Stabilized" (COM_OBL_RC_ACT 0-2) needs RC, so it goes to `px4_no_rc_fallback`
  (Hold by default). As in PX4's Failsafe::checkModeFallback every offboard-loss fallback is immediate and
  ends (back to OFFBOARD) as soon as setpoints arrive again. ArduCopter STABILIZE/ALT_HOLD in the air hold
  altitude and let the vehicle drift (pilot sticks centred).
- One flat ground at the local origin's altitude; terrain frames are treated as relative-to-home.
- Missions are not flown (no AUTO.MISSION / AUTO): those requests are refused as with an empty mission.
- Identical repeated STATUSTEXTs are sent at most once per second (the real ones would flood the link).
- Home is known from boot (the real ones set it when the estimator converges); both move it to the vehicle's
  position at arming.
- A retransmitted NAV_TAKEOFF (same parameters within 1 s) while that takeoff runs gets the same ACK
  (ArduCopter itself would answer FAILED, as it is no longer landed).
"""
from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass, replace
from typing import NamedTuple

from pymavlink.dialects.v20 import ardupilotmega as M

from sitl_mock.params import ParamTable, Personality

try:  # the simulator re-exports the cascade's types
    from sitl_mock.sim import Target
except ImportError:  # pragma: no cover - during bring-up
    from sitl_mock.control import Target

__all__ = ["Personality", "ParamTable", "Autopilot", "Heartbeat", "Battery", "PositionTargetEcho",
           "PX4_MODES", "AP_MODES", "px4_custom_mode"]

NAN = float("nan")
EARTH_RADIUS_M = 6371000.0          # PX4's CONSTANTS_RADIUS_OF_EARTH (map projection)
LOGIC_HZ = 50.0                     # mode logic / setpoint generation rate (PX4 navigator + mc_pos_control)
DUPLICATE_WINDOW_S = 1.0            # identical command within this after an ACCEPTED one: re-ack, no re-run
STATUSTEXT_REPEAT_S = 1.0

ACCEPTED = M.MAV_RESULT_ACCEPTED                    # 0
TEMPORARILY_REJECTED = M.MAV_RESULT_TEMPORARILY_REJECTED  # 1
DENIED = M.MAV_RESULT_DENIED                        # 2
UNSUPPORTED = M.MAV_RESULT_UNSUPPORTED              # 3
FAILED = M.MAV_RESULT_FAILED                        # 4

SEV_CRITICAL = M.MAV_SEVERITY_CRITICAL   # 2 (PX4 mavlink_log_critical)
SEV_ERROR = M.MAV_SEVERITY_ERROR         # 3
SEV_WARNING = M.MAV_SEVERITY_WARNING     # 4
SEV_NOTICE = M.MAV_SEVERITY_NOTICE       # 5
SEV_INFO = M.MAV_SEVERITY_INFO           # 6

FORCE_ARM_MAGIC = 21196

# type_mask bits (set = ignore)
_X, _Y, _Z, _VX, _VY, _VZ, _AX, _AY, _AZ = 1, 2, 4, 8, 16, 32, 64, 128, 256
_FORCE, _YAW, _YAW_RATE = 512, 1024, 2048
_POS_IGNORE, _VEL_IGNORE, _ACC_IGNORE = 7, 56, 448


# ------------------------------------------------------------------------------------------ mode tables
def px4_custom_mode(main: int, sub: int = 0) -> int:
    """PX4's packed custom_mode: main mode in byte 2, sub mode in byte 3."""
    return (int(main) & 0xFF) << 16 | (int(sub) & 0xFF) << 24


PX4_MODES: dict[str, tuple[int, int]] = {
    "MANUAL": (1, 0), "ALTCTL": (2, 0), "POSCTL": (3, 0), "AUTO.READY": (4, 1), "AUTO.TAKEOFF": (4, 2),
    "AUTO.LOITER": (4, 3), "AUTO.MISSION": (4, 4), "AUTO.RTL": (4, 5), "AUTO.LAND": (4, 6),
    "AUTO.FOLLOW_TARGET": (4, 8), "AUTO.PRECLAND": (4, 9), "ACRO": (5, 0), "OFFBOARD": (6, 0),
    "STABILIZED": (7, 0),
}
_PX4_BY_PAIR = {v: k for k, v in PX4_MODES.items()}
_PX4_HUMAN = {"MANUAL": "Manual", "ALTCTL": "Altitude", "POSCTL": "Position", "AUTO.READY": "Auto",
              "AUTO.TAKEOFF": "Takeoff", "AUTO.LOITER": "Hold", "AUTO.MISSION": "Mission",
              "AUTO.RTL": "Return", "AUTO.LAND": "Land", "AUTO.FOLLOW_TARGET": "Follow Target",
              "AUTO.PRECLAND": "Precision Land", "ACRO": "Acro", "OFFBOARD": "Offboard",
              "STABILIZED": "Stabilized"}
_PX4_MANUAL_MODES = {"MANUAL", "ALTCTL", "STABILIZED", "ACRO"}
_PX4_FLOWN = {"POSCTL", "OFFBOARD", "AUTO.TAKEOFF", "AUTO.LOITER", "AUTO.LAND", "AUTO.RTL"}
# After a disarm PX4 returns to the last mode the user chose that is not one of these (UserModeIntention).
_PX4_NOT_KEPT_AFTER_DISARM = {"AUTO.TAKEOFF", "AUTO.LAND", "AUTO.RTL", "AUTO.PRECLAND"}

AP_MODES: dict[str, int] = {
    "STABILIZE": 0, "ACRO": 1, "ALT_HOLD": 2, "AUTO": 3, "GUIDED": 4, "LOITER": 5, "RTL": 6, "CIRCLE": 7,
    "LAND": 9, "DRIFT": 11, "SPORT": 13, "FLIP": 14, "AUTOTUNE": 15, "POSHOLD": 16, "BRAKE": 17,
    "THROW": 18, "AVOID_ADSB": 19, "GUIDED_NOGPS": 20, "SMART_RTL": 21, "FLOWHOLD": 22, "FOLLOW": 23,
    "ZIGZAG": 24, "SYSTEMID": 25, "AUTOROTATE": 26, "AUTO_RTL": 27, "TURTLE": 28,
}
_AP_BY_NUMBER = {v: k for k, v in AP_MODES.items()}
_AP_FLOWN = {"STABILIZE", "ALT_HOLD", "GUIDED", "LOITER", "RTL", "LAND", "POSHOLD", "BRAKE"}
_AP_GUIDED_FLAG_MODES = {"AUTO", "AUTO_RTL", "RTL", "LOITER", "AVOID_ADSB", "FOLLOW", "GUIDED", "CIRCLE",
                         "POSHOLD", "BRAKE", "SMART_RTL"}
_AP_REQUIRES_POSITION = {"AUTO", "GUIDED", "LOITER", "RTL", "CIRCLE", "POSHOLD", "BRAKE", "SMART_RTL",
                         "FOLLOW", "ZIGZAG", "AUTO_RTL", "AVOID_ADSB"}
_AP_ARMABLE = {"STABILIZE", "ACRO", "ALT_HOLD", "GUIDED", "LOITER", "POSHOLD", "SPORT", "DRIFT", "FLOWHOLD",
               "THROW", "ZIGZAG"}
_AP_USER_TAKEOFF = {"GUIDED", "LOITER", "POSHOLD"}   # modes whose do_user_takeoff accepts a GCS takeoff

# ------------------------------------------------------------------------------------- SYS_STATUS bits
_S = M
SENSORS_PRESENT = (_S.MAV_SYS_STATUS_SENSOR_3D_GYRO | _S.MAV_SYS_STATUS_SENSOR_3D_ACCEL
                   | _S.MAV_SYS_STATUS_SENSOR_3D_MAG | _S.MAV_SYS_STATUS_SENSOR_ABSOLUTE_PRESSURE
                   | _S.MAV_SYS_STATUS_SENSOR_GPS | _S.MAV_SYS_STATUS_SENSOR_ANGULAR_RATE_CONTROL
                   | _S.MAV_SYS_STATUS_SENSOR_ATTITUDE_STABILIZATION | _S.MAV_SYS_STATUS_SENSOR_YAW_POSITION
                   | _S.MAV_SYS_STATUS_SENSOR_Z_ALTITUDE_CONTROL | _S.MAV_SYS_STATUS_SENSOR_XY_POSITION_CONTROL
                   | _S.MAV_SYS_STATUS_SENSOR_MOTOR_OUTPUTS | _S.MAV_SYS_STATUS_AHRS
                   | _S.MAV_SYS_STATUS_SENSOR_BATTERY | _S.MAV_SYS_STATUS_PREARM_CHECK)
_ALWAYS_HEALTHY = (_S.MAV_SYS_STATUS_SENSOR_3D_GYRO | _S.MAV_SYS_STATUS_SENSOR_3D_ACCEL
                   | _S.MAV_SYS_STATUS_SENSOR_3D_MAG | _S.MAV_SYS_STATUS_SENSOR_ABSOLUTE_PRESSURE
                   | _S.MAV_SYS_STATUS_SENSOR_ANGULAR_RATE_CONTROL
                   | _S.MAV_SYS_STATUS_SENSOR_ATTITUDE_STABILIZATION | _S.MAV_SYS_STATUS_SENSOR_YAW_POSITION
                   | _S.MAV_SYS_STATUS_SENSOR_Z_ALTITUDE_CONTROL | _S.MAV_SYS_STATUS_SENSOR_XY_POSITION_CONTROL
                   | _S.MAV_SYS_STATUS_SENSOR_MOTOR_OUTPUTS)
ESTIMATOR_ALL_OK = (M.ESTIMATOR_ATTITUDE | M.ESTIMATOR_VELOCITY_HORIZ | M.ESTIMATOR_VELOCITY_VERT
                    | M.ESTIMATOR_POS_HORIZ_REL | M.ESTIMATOR_POS_HORIZ_ABS | M.ESTIMATOR_POS_VERT_ABS
                    | M.ESTIMATOR_PRED_POS_HORIZ_REL | M.ESTIMATOR_PRED_POS_HORIZ_ABS)
ESTIMATOR_INIT = M.ESTIMATOR_ATTITUDE | M.ESTIMATOR_VELOCITY_VERT | M.ESTIMATOR_POS_VERT_ABS | M.ESTIMATOR_CONST_POS_MODE

# LiPo open-circuit voltage per cell against state of charge (typical curve).
_LIPO_OCV = ((0.0, 3.27), (0.05, 3.61), (0.10, 3.69), (0.15, 3.71), (0.20, 3.73), (0.30, 3.77), (0.40, 3.79),
             (0.50, 3.82), (0.60, 3.87), (0.70, 3.92), (0.80, 3.97), (0.90, 4.07), (1.00, 4.20))
_ELECTRONICS_A = 0.4                # flight controller + receiver + GPS draw, always on


class Heartbeat(NamedTuple):
    type: int
    autopilot: int
    base_mode: int
    custom_mode: int
    system_status: int


class Battery(NamedTuple):
    voltage_v: float
    current_a: float
    remaining_pct: float
    consumed_mah: float


@dataclass(frozen=True, slots=True)
class PositionTargetEcho:
    """The setpoint the position controller flies, as POSITION_TARGET_LOCAL_NED reports it (frame 1, NED)."""

    t_s: float                      # vehicle time this target was last changed
    type_mask: int
    frame: int
    pos_ned_m: tuple[float, float, float]
    vel_ned_m_s: tuple[float, float, float]
    acc_ned_m_s2: tuple[float, float, float]
    yaw_rad: float
    yaw_rate_rad_s: float


def _fin(v: float) -> bool:
    return v == v and v not in (math.inf, -math.inf)


def _nan3() -> tuple[float, float, float]:
    return (NAN, NAN, NAN)


def _wrap_pi(a: float) -> float:
    return (a + math.pi) % (2.0 * math.pi) - math.pi


def _interp(table: Sequence[tuple[float, float]], x: float) -> float:
    if x <= table[0][0]:
        return table[0][1]
    for (x0, y0), (x1, y1) in zip(table, table[1:]):
        if x <= x1:
            return y0 + (y1 - y0) * (x - x0) / (x1 - x0)
    return table[-1][1]


class _Leg:
    """A reference point moving at constant speed (with accel/decel ramps) towards a goal: smooth auto legs."""

    def __init__(self, start: Sequence[float], goal: Sequence[float], speed_m_s: float, acc_m_s2: float,
                 v0_m_s: float = 0.0) -> None:
        self.ref = [float(v) for v in start]
        self.goal = [float(v) for v in goal]
        self.speed_m_s = max(0.05, float(speed_m_s))
        self.acc_m_s2 = max(0.1, float(acc_m_s2))
        self.v = max(0.0, float(v0_m_s))
        self.dir = (0.0, 0.0, 0.0)

    def remaining_m(self) -> float:
        return math.dist(self.ref, self.goal)

    @property
    def done(self) -> bool:
        return self.remaining_m() < 1e-3

    def step(self, dt_s: float) -> tuple[tuple[float, float, float], tuple[float, float, float]]:
        d = [g - r for g, r in zip(self.goal, self.ref)]
        dist = math.sqrt(d[0] * d[0] + d[1] * d[1] + d[2] * d[2])
        if dist < 1e-6:
            self.v = 0.0
            return (tuple(self.goal), (0.0, 0.0, 0.0))  # type: ignore[return-value]
        u = (d[0] / dist, d[1] / dist, d[2] / dist)
        self.dir = u
        self.v = min(self.speed_m_s, self.v + self.acc_m_s2 * dt_s, math.sqrt(2.0 * self.acc_m_s2 * dist))
        step = min(dist, self.v * dt_s)
        self.ref = [r + ui * step for r, ui in zip(self.ref, u)]
        vel = (u[0] * self.v, u[1] * self.v, u[2] * self.v)
        return (tuple(self.ref), vel)  # type: ignore[return-value]


class Autopilot:
    """PX4 or ArduCopter mode logic on top of a `Simulator`; see the module docstring.

    `boot_s`: vehicle seconds from boot until the estimator is valid and arming is possible (default: PX4
    2.5 s, real SITL ~2-5 s; ArduPilot 4 s, real SITL ~40 s at 1x). `ap_mode_reset_s`: ArduPilot only — a
    mode set during this first part of the init is acknowledged and then overwritten by INITIAL_MODE when
    the init ends (real quirk); default a quarter of `boot_s`, 0 disables. `offboard_min_stream_s`: PX4
    only — how long setpoints must already have been streaming before OFFBOARD is accepted (real PX4 only
    checks freshness against COM_OF_LOSS_T, so the default is 0: one fresh setpoint suffices).
    `px4_no_rc_fallback`: PX4 only — where an offboard loss with COM_OBL_RC_ACT Position/Altitude/Stabilized
    goes without RC. Default Hold; PX4's Failsafe::checkModeFallback would go on to Return when Position
    cannot run (no manual control), so "AUTO.RTL" is the stricter imitation.
    """

    def __init__(self, personality: Personality | str, sim, params: ParamTable | None = None,
                 home_lat_lon_alt: tuple[float, float, float] = (47.397742, 8.545594, 488.0),
                 boot_s: float | None = None, *, ap_mode_reset_s: float | None = None,
                 offboard_min_stream_s: float = 0.0, px4_no_rc_fallback: str = "AUTO.LOITER",
                 sysid: int = 1) -> None:
        self.personality = Personality.parse(personality)
        self.px4 = self.personality is Personality.PX4
        self.sim = sim
        self.params = params if params is not None else ParamTable(self.personality)
        if self.params.personality is not self.personality:
            raise ValueError(f"parameter table is {self.params.personality.value}, autopilot is "
                             f"{self.personality.value}")
        lat, lon, alt = (float(v) for v in home_lat_lon_alt)
        if not (-90.0 <= lat <= 90.0 and -180.0 <= lon <= 180.0 and math.isfinite(alt)):
            raise ValueError(f"home must be lat,lon,alt with |lat|<=90, |lon|<=180, got {home_lat_lon_alt!r}")
        self.origin_lat_lon_alt = (lat, lon, alt)
        self._ref_lat = math.radians(lat)
        self._ref_lon = math.radians(lon)
        self._ref_sin_lat = math.sin(self._ref_lat)
        self._ref_cos_lat = math.cos(self._ref_lat)
        self.boot_s = float(boot_s) if boot_s is not None else (2.5 if self.px4 else 4.0)
        if not self.boot_s >= 0.0:
            raise ValueError(f"boot_s must be >= 0, got {boot_s!r}")
        self.ap_mode_reset_s = (0.25 * self.boot_s if ap_mode_reset_s is None else float(ap_mode_reset_s))
        self.offboard_min_stream_s = float(offboard_min_stream_s)
        if px4_no_rc_fallback not in ("AUTO.LOITER", "AUTO.RTL", "AUTO.LAND"):
            raise ValueError(f"px4_no_rc_fallback must be AUTO.LOITER, AUTO.RTL or AUTO.LAND, got {px4_no_rc_fallback!r}")
        self.px4_no_rc_fallback = px4_no_rc_fallback
        self.sysid = int(sysid)

        self._t0: float | None = None           # first now_s seen = boot
        self._now = 0.0
        self._next_logic_s = -math.inf
        self._last_logic_s: float | None = None
        self._statustexts: list[tuple[int, str]] = []
        self._text_last: dict[str, float] = {}
        self._events: list[str] = []

        # arming / flight state
        self.armed = False
        self._armed_at_s = 0.0
        self._took_off = False
        self._landed = True
        self._landed_since_s = 0.0
        self._init_done = False
        self._mode_set_during_init = False
        # modes
        self._mode = "POSCTL" if self.px4 else "STABILIZE"
        self._user_mode = self._mode            # PX4: user intention (failsafes override the nav state)
        self._mode_after_disarm = self._mode    # PX4 UserModeIntention after disarm
        self._failsafe: str | None = None      # reason while a failsafe is active
        self._fs_mode: str | None = None        # PX4: nav state forced by a failsafe
        self._fs_clears_on_signal = False
        self._fs_pending: tuple[str, float] | None = None   # PX4: (action mode, at_s) after COM_FAIL_ACT_T
        # behaviour state
        self._hold_pos: tuple[float, float, float] | None = None
        self._hold_yaw = NAN
        self._takeoff: dict | None = None
        self._land: dict | None = None
        self._rtl: dict | None = None
        self._ext: dict | None = None           # last accepted external setpoint (offboard / guided)
        self._ext_first_s = -math.inf           # start of the current continuous setpoint stream
        self._ext_last_s = -math.inf            # proof of life (PX4) / last update (ArduPilot)
        self._offboard_liftoff: dict | None = None
        self._target: Target | None = None
        self._echo: PositionTargetEcho | None = None
        self._cruise_override_m_s: float | None = None
        self._pending_takeoff: tuple[float, float] | None = None
        self._goto: _Leg | None = None
        # links
        self._gcs_last_s: float | None = None
        self._gcs_lost = False
        # fence
        self.fence_breached = False
        self._fence_reported = False
        # battery
        self._consumed_mah = 0.0
        self._bat_dt = 0.0
        self._battery = Battery(NAN, 0.0, 100.0, 0.0)
        self._bat_warned = 0
        self._last_cmd: tuple[tuple, float, int] | None = None
        # home
        self._home_local = (0.0, 0.0, 0.0)
        # Home is available from boot (the boot position; the real ones set it when the estimator converges,
        # a few seconds later) and is moved to the vehicle's position at every arming, as both real ones do.
        self._home_set = True
        self._ap_takeoff_started = False         # ArduCopter: land_complete cleared by a takeoff

        self.params.subscribe(self._on_param)
        self._apply_limits()
        self._show_gains()
        self._update_battery(0.0)

    # ===================================================================================== basic read-outs
    @property
    def mode_name(self) -> str:
        return self._mode

    @property
    def custom_mode(self) -> int:
        if self.px4:
            return px4_custom_mode(*PX4_MODES[self._mode])
        return AP_MODES[self._mode]

    @property
    def in_failsafe(self) -> bool:
        return self._failsafe is not None

    @property
    def heartbeat(self) -> Heartbeat:
        """HEARTBEAT fields as the real firmware fills them (mavlink-notes §1)."""
        if self.px4:
            base = M.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED
            m = self._mode
            if m in ("MANUAL", "ACRO"):
                base |= M.MAV_MODE_FLAG_MANUAL_INPUT_ENABLED | (M.MAV_MODE_FLAG_STABILIZE_ENABLED if m == "MANUAL" else 0)
            elif m in ("STABILIZED", "ALTCTL"):
                base |= M.MAV_MODE_FLAG_MANUAL_INPUT_ENABLED | M.MAV_MODE_FLAG_STABILIZE_ENABLED
            elif m == "POSCTL":
                base |= (M.MAV_MODE_FLAG_MANUAL_INPUT_ENABLED | M.MAV_MODE_FLAG_STABILIZE_ENABLED
                         | M.MAV_MODE_FLAG_GUIDED_ENABLED)
            else:
                base |= M.MAV_MODE_FLAG_AUTO_ENABLED | M.MAV_MODE_FLAG_STABILIZE_ENABLED | M.MAV_MODE_FLAG_GUIDED_ENABLED
            if self.armed:
                base |= M.MAV_MODE_FLAG_SAFETY_ARMED
                status = M.MAV_STATE_CRITICAL if self.in_failsafe else M.MAV_STATE_ACTIVE
            else:
                status = M.MAV_STATE_STANDBY
            return Heartbeat(M.MAV_TYPE_QUADROTOR, M.MAV_AUTOPILOT_PX4, base, self.custom_mode, status)
        base = (M.MAV_MODE_FLAG_STABILIZE_ENABLED | M.MAV_MODE_FLAG_MANUAL_INPUT_ENABLED
                | M.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED)
        if self._mode in _AP_GUIDED_FLAG_MODES:
            base |= M.MAV_MODE_FLAG_GUIDED_ENABLED
        if self.armed:
            base |= M.MAV_MODE_FLAG_SAFETY_ARMED
        if not self._init_done:
            status = M.MAV_STATE_BOOT
        elif self.in_failsafe:
            status = M.MAV_STATE_CRITICAL
        elif self._landed:
            status = M.MAV_STATE_STANDBY
        else:
            status = M.MAV_STATE_ACTIVE
        return Heartbeat(M.MAV_TYPE_QUADROTOR, M.MAV_AUTOPILOT_ARDUPILOTMEGA, base, self.custom_mode, status)

    @property
    def landed_state(self) -> int:
        """MAV_LANDED_STATE: 1 on ground, 2 in air, 3 taking off, 4 landing."""
        if self._landed and not (self._takeoff is not None and self._takeoff.get("climbing")):
            return M.MAV_LANDED_STATE_ON_GROUND
        if self._takeoff is not None:
            return M.MAV_LANDED_STATE_TAKEOFF
        if self._land is not None or (self._rtl is not None and self._rtl["phase"] == "land"):
            return M.MAV_LANDED_STATE_LANDING
        return M.MAV_LANDED_STATE_IN_AIR

    def time_boot_ms(self, now_s: float) -> int:
        self._see(now_s)
        return int((now_s - (self._t0 or 0.0)) * 1000.0) & 0xFFFFFFFF

    def estimate_valid(self, now_s: float) -> bool:
        """Estimator has converged (position, velocity, heading): GPS fix, home, arming possible."""
        self._see(now_s)
        return now_s - self._t0 >= self.boot_s

    def prearm_ok(self, now_s: float) -> bool:
        return not self._arm_denial(now_s)

    @property
    def sensors_present(self) -> int:
        return SENSORS_PRESENT

    @property
    def sensors_enabled(self) -> int:
        return SENSORS_PRESENT

    def sensors_health(self, now_s: float | None = None) -> int:
        """SYS_STATUS onboard_control_sensors_health (GPS/AHRS once the estimate is valid, PREARM once armable)."""
        now = self._now if now_s is None else now_s
        h = _ALWAYS_HEALTHY
        if self.estimate_valid(now):
            h |= M.MAV_SYS_STATUS_SENSOR_GPS | M.MAV_SYS_STATUS_AHRS
        if self._battery_level() < 2:
            h |= M.MAV_SYS_STATUS_SENSOR_BATTERY
        if self.armed or self.prearm_ok(now):
            h |= M.MAV_SYS_STATUS_PREARM_CHECK
        return h

    def estimator_flags(self, now_s: float | None = None) -> int:
        """ESTIMATOR_STATUS / EKF_STATUS_REPORT flags (same bit values)."""
        now = self._now if now_s is None else now_s
        self._see(now)
        age = now - self._t0
        if age >= self.boot_s:
            return ESTIMATOR_ALL_OK
        if age >= 0.2 * self.boot_s:
            return ESTIMATOR_INIT
        return 0 if self.px4 else M.EKF_UNINITIALIZED

    @property
    def battery(self) -> Battery:
        """(voltage V, current A, remaining %, consumed mAh) of the 4S LiPo model."""
        return self._battery

    @property
    def home(self) -> tuple[float, float, float] | None:
        """Home (lat deg, lon deg, alt m AMSL); its local NED position is `home_local_ned_m`."""
        if not self._home_set:
            return None
        return self.local_to_global(self._home_local)

    @property
    def home_local_ned_m(self) -> tuple[float, float, float]:
        return self._home_local

    @property
    def position_target(self) -> PositionTargetEcho | None:
        """What the position controller flies now (None when disarmed / idle on the ground)."""
        return self._echo

    def pop_statustexts(self) -> list[tuple[int, str]]:
        out, self._statustexts = self._statustexts, []
        return out

    def pop_events(self) -> list[str]:
        out, self._events = self._events, []
        return out

    # ================================================================================ coordinate helpers
    def local_to_global(self, n: float | Sequence[float], e: float | None = None,
                        d: float | None = None) -> tuple[float, float, float]:
        """Local NED (m, origin = the boot position) -> (lat deg, lon deg, alt m AMSL); PX4's azimuthal
        equidistant projection. Accepts `(n, e, d)` or one 3-sequence."""
        if e is None:
            n, e, d = n  # type: ignore[misc]
        x_rad = float(n) / EARTH_RADIUS_M
        y_rad = float(e) / EARTH_RADIUS_M
        c = math.hypot(x_rad, y_rad)
        if c > 1e-15:
            sin_c, cos_c = math.sin(c), math.cos(c)
            lat = math.asin(max(-1.0, min(1.0, cos_c * self._ref_sin_lat + x_rad * sin_c * self._ref_cos_lat / c)))
            lon = self._ref_lon + math.atan2(y_rad * sin_c,
                                             c * self._ref_cos_lat * cos_c - x_rad * self._ref_sin_lat * sin_c)
        else:
            lat, lon = self._ref_lat, self._ref_lon
        return (math.degrees(lat), (math.degrees(lon) + 180.0) % 360.0 - 180.0,
                self.origin_lat_lon_alt[2] - float(d))  # type: ignore[arg-type]

    def global_to_local(self, lat_int: float, lon_int: float, alt_m: float) -> tuple[float, float, float]:
        """(lat deg*1e7, lon deg*1e7, alt m AMSL) -> local NED m."""
        lat = math.radians(lat_int * 1e-7)
        lon = math.radians(lon_int * 1e-7)
        sin_lat, cos_lat = math.sin(lat), math.cos(lat)
        cos_d_lon = math.cos(lon - self._ref_lon)
        arg = max(-1.0, min(1.0, self._ref_sin_lat * sin_lat + self._ref_cos_lat * cos_lat * cos_d_lon))
        c = math.acos(arg)
        k = 1.0 if abs(c) < 1e-12 else c / math.sin(c)
        x = k * (self._ref_cos_lat * sin_lat - self._ref_sin_lat * cos_lat * cos_d_lon) * EARTH_RADIUS_M
        y = k * cos_lat * math.sin(lon - self._ref_lon) * EARTH_RADIUS_M
        return (x, y, self.origin_lat_lon_alt[2] - float(alt_m))

    # ===================================================================================== MAVLink inputs
    def gcs_heartbeat(self, sysid: int, now_s: float) -> None:
        """A GCS heartbeat (PX4: any GCS; ArduPilot counts only SYSID_MYGCS, also for other GCS traffic)."""
        self._see(now_s)
        if not self.px4 and int(sysid) != int(self.params.get("SYSID_MYGCS")):
            return
        self._gcs_last_s = now_s
        if self._gcs_lost:
            self._gcs_lost = False
            if self.px4:
                self._text(SEV_INFO, "Data link regained")
                if self._failsafe == "gcs" and self._fs_clears_on_signal:
                    self._clear_failsafe("GCS heartbeat back")
                    self._set_mode_now(self._user_mode, now_s, "data link regained")
            elif self._failsafe == "gcs":
                self._text(SEV_WARNING, "GCS Failsafe Cleared")
                self._clear_failsafe("GCS heartbeat back")

    def command_long(self, command: int, p1: float = 0.0, p2: float = 0.0, p3: float = 0.0, p4: float = 0.0,
                     p5: float = 0.0, p6: float = 0.0, p7: float = 0.0, now_s: float = 0.0) -> int | None:
        """A COMMAND_LONG; returns the MAV_RESULT or None if it is not a flight command."""
        return self._command(int(command), None, (p1, p2, p3, p4, p5, p6, p7), now_s)

    def command_int(self, command: int, frame: int, p1: float = 0.0, p2: float = 0.0, p3: float = 0.0,
                    p4: float = 0.0, x: int = 0, y: int = 0, z: float = 0.0, now_s: float = 0.0) -> int | None:
        """A COMMAND_INT (x/y = lat/lon deg*1e7 in global frames); MAV_RESULT or None if not a flight command."""
        return self._command(int(command), int(frame), (p1, p2, p3, p4, x, y, z), now_s)

    def set_mode(self, base_mode: int, custom_mode: int, now_s: float) -> int:
        """SET_MODE message (and DO_SET_MODE, packed); returns the MAV_RESULT."""
        self._see(now_s)
        base_mode, custom_mode = int(base_mode), int(custom_mode) & 0xFFFFFFFF
        if not base_mode & M.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED:
            if self.px4:
                # PX4 maps bare base-mode flags: AUTO -> Mission, MANUAL_INPUT(+GUIDED) -> Position/Stab/Manual
                if base_mode & M.MAV_MODE_FLAG_AUTO_ENABLED:
                    name = "AUTO.MISSION"
                elif base_mode & M.MAV_MODE_FLAG_MANUAL_INPUT_ENABLED:
                    name = ("POSCTL" if base_mode & M.MAV_MODE_FLAG_GUIDED_ENABLED else
                            "STABILIZED" if base_mode & M.MAV_MODE_FLAG_STABILIZE_ENABLED else "MANUAL")
                else:
                    return ACCEPTED                 # nothing requested (PX4 acks a no-op)
                return self._request_mode(name, now_s, "command")
            return UNSUPPORTED
        if self.px4:
            main, sub = (custom_mode >> 16) & 0xFF, (custom_mode >> 24) & 0xFF
            if main == 4 and sub == 0:
                sub = 4                             # AUTO without sub mode = Mission
            name = _PX4_BY_PAIR.get((main, sub))
            if name is None:
                if main == 4:
                    self._text(SEV_CRITICAL, "Unsupported auto mode")
                    return TEMPORARILY_REJECTED
                return ACCEPTED                     # Commander: unknown main mode = no transition, ACCEPTED
            return self._request_mode(name, now_s, "command")
        name = _AP_BY_NUMBER.get(custom_mode)
        if name is None:
            return FAILED
        return self._request_mode(name, now_s, "command")

    def position_target_local_ned(self, type_mask: int, frame: int, x: float, y: float, z: float, vx: float,
                                  vy: float, vz: float, afx: float, afy: float, afz: float, yaw: float,
                                  yaw_rate: float, now_s: float) -> bool:
        """SET_POSITION_TARGET_LOCAL_NED (target ids already checked); False = rejected/ignored."""
        self._see(now_s)
        type_mask, frame = int(type_mask), int(frame)
        if self.px4:
            return self._px4_local_setpoint(type_mask, frame, (x, y, z), (vx, vy, vz), (afx, afy, afz), yaw,
                                            yaw_rate, now_s)
        return self._ap_local_setpoint(type_mask, frame, (x, y, z), (vx, vy, vz), (afx, afy, afz), yaw,
                                       yaw_rate, now_s)

    def position_target_global_int(self, type_mask: int, frame: int, lat_int: int, lon_int: int, alt: float,
                                   vx: float, vy: float, vz: float, afx: float, afy: float, afz: float,
                                   yaw: float, yaw_rate: float, now_s: float) -> bool:
        """SET_POSITION_TARGET_GLOBAL_INT: converted to local NED, then handled like frame LOCAL_NED."""
        self._see(now_s)
        type_mask, frame = int(type_mask), int(frame)
        amsl = {M.MAV_FRAME_GLOBAL_INT, M.MAV_FRAME_GLOBAL}
        rel = {M.MAV_FRAME_GLOBAL_RELATIVE_ALT_INT, M.MAV_FRAME_GLOBAL_RELATIVE_ALT,
               M.MAV_FRAME_GLOBAL_TERRAIN_ALT_INT, M.MAV_FRAME_GLOBAL_TERRAIN_ALT}
        ok_frames = ({M.MAV_FRAME_GLOBAL_INT, M.MAV_FRAME_GLOBAL_RELATIVE_ALT_INT, M.MAV_FRAME_GLOBAL_TERRAIN_ALT_INT}
                     if self.px4 else amsl | rel)
        if frame not in ok_frames:
            if self.px4:
                self._text(SEV_CRITICAL, f"SET_POSITION_TARGET_GLOBAL_INT invalid coordinate frame {frame}")
            return False
        pos = _nan3()
        if (type_mask & _POS_IGNORE) != _POS_IGNORE:
            if not (_fin(lat_int) and _fin(lon_int) and _fin(alt)) or abs(lat_int) > 9e8 or abs(lon_int) > 1.8e9:
                return self._invalid_setpoint("SET_POSITION_TARGET_GLOBAL_INT")
            n, e, d = self.global_to_local(lat_int, lon_int, alt)
            if frame in rel:
                d = self._home_local[2] - float(alt)
            pos = (n, e, d)
        return self.position_target_local_ned(type_mask, M.MAV_FRAME_LOCAL_NED, *pos, vx, vy, vz, afx, afy, afz,
                                              yaw, yaw_rate, now_s)

    # ============================================================================================ tick
    def tick(self, now_s: float) -> None:
        """Advance the mode logic to `now_s` (cheap between logic steps; call it before every sim step)."""
        self._see(now_s)
        self._now = now_s
        if now_s < self._next_logic_s:
            return
        self._next_logic_s = now_s + 1.0 / LOGIC_HZ - 1e-9
        dt = 0.0 if self._last_logic_s is None else max(0.0, min(0.5, now_s - self._last_logic_s))
        self._last_logic_s = now_s
        st = self.sim.state()
        self._bat_dt += dt
        if self._bat_dt >= 0.1:                  # battery model at 10 Hz
            self._update_battery(self._bat_dt)
            self._bat_dt = 0.0
        self._update_init(now_s)
        self._update_land_detector(now_s, st)
        if self.armed:
            self._check_offboard_loss(now_s)
            self._check_gcs_loss(now_s)
            self._check_fence(now_s, st)
            self._check_battery(now_s)
            self._run_pending_failsafe(now_s)
            self._auto_disarm(now_s)
        self._fly(now_s, dt, st)

    # ========================================================================================= internals
    def _see(self, now_s: float) -> None:
        if self._t0 is None:
            self._t0 = float(now_s)
            self._ext_first_s = self._ext_last_s = -math.inf
            self._armed_at_s = float(now_s)
        if now_s > self._now:
            self._now = now_s

    def _text(self, severity: int, text: str) -> None:
        last = self._text_last.get(text)
        if last is not None and self._now - last < STATUSTEXT_REPEAT_S:
            return
        if len(self._text_last) > 256:
            self._text_last = {k: v for k, v in self._text_last.items() if self._now - v < STATUSTEXT_REPEAT_S}
        self._text_last[text] = self._now
        self._statustexts.append((int(severity), text[:200]))

    def _event(self, line: str) -> None:
        self._events.append(line)

    def _state(self):
        return self.sim.state()

    # ------------------------------------------------------------------------------------------ params
    def _on_param(self, name: str, value: float) -> None:
        self._apply_limits()
        self._apply_gain(name, value)

    def _cruise_xy(self) -> float:
        if self._cruise_override_m_s is not None:
            return self._cruise_override_m_s
        if self.px4:
            return min(self.params.get("MPC_XY_CRUISE"), self.params.get("MPC_XY_VEL_MAX"))
        rtl = self.params.get("RTL_SPEED")
        return (rtl if rtl > 0 and self._rtl is not None else self.params.get("WPNAV_SPEED")) / 100.0

    def _apply_limits(self) -> None:
        """Parameters that shape the envelope -> `sim.limits` (for the current mode)."""
        p = self.params.get
        lim = self.sim.limits
        if self.px4:
            offboard = self._mode == "OFFBOARD"
            yaw_rate = p("MC_YAWRATE_MAX") if offboard else p("MPC_YAWRAUTO_MAX")
            new = replace(lim, max_vel_xy_m_s=p("MPC_XY_VEL_MAX"), max_vel_up_m_s=p("MPC_Z_VEL_MAX_UP"),
                          max_vel_down_m_s=p("MPC_Z_VEL_MAX_DN"), max_tilt_rad=math.radians(p("MPC_TILTMAX_AIR")),
                          max_acc_xy_m_s2=p("MPC_ACC_HOR_MAX"), max_yaw_rate_rad_s=math.radians(yaw_rate))
            if hasattr(lim, "max_acc_up_m_s2"):
                new = replace(new, max_acc_up_m_s2=p("MPC_ACC_UP_MAX"), max_acc_down_m_s2=p("MPC_ACC_DOWN_MAX"))
        else:
            new = replace(lim, max_vel_xy_m_s=p("WPNAV_SPEED") / 100.0, max_vel_up_m_s=p("WPNAV_SPEED_UP") / 100.0,
                          max_vel_down_m_s=p("WPNAV_SPEED_DN") / 100.0,
                          max_tilt_rad=math.radians(p("ANGLE_MAX") / 100.0),
                          max_acc_xy_m_s2=p("WPNAV_ACCEL") / 100.0,
                          max_yaw_rate_rad_s=math.radians(p("ATC_SLEW_YAW") / 100.0))
            if self._mode == "LOITER" and hasattr(lim, "max_vel_xy_m_s"):
                new = replace(new, max_vel_xy_m_s=p("LOIT_SPEED") / 100.0)
        if new != lim:
            self.sim.limits = new

    _GAIN_MAP_PX4 = {"MPC_XY_P": "pos_p_xy", "MPC_Z_P": "pos_p_z", "MPC_XY_VEL_P_ACC": "vel_p_xy",
                     "MPC_XY_VEL_I_ACC": "vel_i_xy", "MPC_XY_VEL_D_ACC": "vel_d_xy", "MPC_Z_VEL_P_ACC": "vel_p_z",
                     "MPC_Z_VEL_I_ACC": "vel_i_z", "MPC_Z_VEL_D_ACC": "vel_d_z", "MC_ROLL_P": "att_p_rp",
                     "MC_YAW_P": "att_p_yaw"}
    _GAIN_MAP_AP = {"PSC_POSXY_P": "pos_p_xy", "PSC_POSZ_P": "pos_p_z", "PSC_VELXY_P": "vel_p_xy",
                    "PSC_VELXY_I": "vel_i_xy", "PSC_VELXY_D": "vel_d_xy", "PSC_VELZ_P": "vel_p_z",
                    "PSC_VELZ_I": "vel_i_z", "ATC_ANG_RLL_P": "att_p_rp", "ATC_ANG_YAW_P": "att_p_yaw"}

    def _gain_map(self) -> dict[str, str]:
        return self._GAIN_MAP_PX4 if self.px4 else self._GAIN_MAP_AP

    def _show_gains(self) -> None:
        """At boot the table shows the gains the simulator's cascade really flies (tuned for its airframe)."""
        g = self.sim.gains
        for name, field in self._gain_map().items():
            if hasattr(g, field):
                self.params.reset_value(name, getattr(g, field))
        if self.px4 and hasattr(g, "att_p_rp"):
            self.params.reset_value("MC_PITCH_P", g.att_p_rp)
        if not self.px4 and hasattr(g, "att_p_rp"):
            self.params.reset_value("ATC_ANG_PIT_P", g.att_p_rp)

    def _apply_gain(self, name: str, value: float) -> None:
        """A written gain parameter -> the matching `sim.gains` field (pitch shares roll's, as in the cascade)."""
        field = self._gain_map().get(name)
        if name in ("MC_PITCH_P", "ATC_ANG_PIT_P"):
            field = "att_p_rp"
        g = self.sim.gains
        if field is not None and hasattr(g, field) and getattr(g, field) != value:
            self.sim.gains = replace(g, **{field: float(value)})

    # ----------------------------------------------------------------------------------------- battery
    def _update_battery(self, dt: float) -> None:
        try:
            motors_a = float(self.sim.current_a) if self.sim.motors_armed else 0.0
        except Exception:
            motors_a = 0.0
        current = _ELECTRONICS_A + max(0.0, motors_a)
        self._consumed_mah += current * dt / 3.6
        p = self.params.get
        if self.px4:
            cells, cap = int(p("BAT1_N_CELLS")), p("BAT1_CAPACITY")
            r_cell = max(0.0, p("BAT1_R_INTERNAL"))
        else:
            cells, cap, r_cell = 4, p("BATT_CAPACITY"), 0.005
        cap = cap if cap > 0 else 5000.0
        soc = max(0.0, 1.0 - self._consumed_mah / cap)
        volt = cells * max(0.0, _interp(_LIPO_OCV, soc) - current * r_cell)
        self._battery = Battery(volt, current, round(100.0 * soc, 3), self._consumed_mah)

    def _battery_level(self) -> int:
        """0 ok, 1 low, 2 critical, 3 emergency (PX4 thresholds; ArduPilot: BATT_LOW_VOLT / BATT_CRT_VOLT)."""
        soc = self._battery.remaining_pct / 100.0
        if self.px4:
            p = self.params.get
            if soc <= p("BAT_EMERGEN_THR"):
                return 3
            if soc <= p("BAT_CRIT_THR"):
                return 2
            if soc <= p("BAT_LOW_THR"):
                return 1
            return 0
        v = self._battery.voltage_v
        crt, low = self.params.get("BATT_CRT_VOLT"), self.params.get("BATT_LOW_VOLT")
        if crt > 0 and v < crt:
            return 2
        if low > 0 and v < low:
            return 1
        return 0

    def _check_battery(self, now_s: float) -> None:
        level = self._battery_level()
        if level <= self._bat_warned:
            return
        self._bat_warned = level
        if self.px4:
            texts = {1: "Low battery level! Return advised", 2: "Critical battery level!",
                     3: "Emergency battery level! Landing"}
            self._text(SEV_CRITICAL if level > 1 else SEV_WARNING, texts[level])
            act = int(self.params.get("COM_LOW_BAT_ACT"))
            if level >= 2 and act in (2, 3):
                mode = "AUTO.RTL" if (act == 3 and level == 2) else "AUTO.LAND"
                self._enter_failsafe("battery", mode, now_s, deferrable=True)
        else:
            v = self._battery.voltage_v
            self._text(SEV_CRITICAL, f"Battery 1 is {'low' if level == 1 else 'critical'} {v:.2f}V used "
                                     f"{self._consumed_mah:.0f} mAh")
            act = int(self.params.get("BATT_FS_LOW_ACT"))
            if act in (1, 2, 3, 4):
                self._enter_failsafe("battery", "LAND" if act == 1 else "RTL", now_s)

    # --------------------------------------------------------------------------------------- init / boot
    def _update_init(self, now_s: float) -> None:
        if self._init_done:
            return
        if self.px4:
            self._init_done = True
            return
        if now_s - self._t0 >= self.ap_mode_reset_s:
            self._init_done = True
            initial = _AP_BY_NUMBER.get(int(self.params.get("INITIAL_MODE")), "STABILIZE")
            if self._mode_set_during_init and self._mode != initial and not self.armed:
                self._set_mode_now(initial, now_s, "init finished (INITIAL_MODE)")

    # ---------------------------------------------------------------------------------- land detection
    def _update_land_detector(self, now_s: float, st) -> None:
        landed = bool(self.sim.landed)
        if landed == self._landed:
            return
        self._landed = landed
        if landed:
            self._landed_since_s = now_s
            if self._took_off:
                self._ap_takeoff_started = False     # ArduCopter: land_complete again
            if self.armed and self._took_off:
                if self.px4:
                    self._text(SEV_INFO, "Landing detected")
                self._event(f"landed at ({st.pos_ned_m[0]:.1f}, {st.pos_ned_m[1]:.1f}) m")
        elif self.armed:
            if not self._took_off and self.px4:
                self._text(SEV_INFO, "Takeoff detected")
            self._took_off = True
            self._event("took off")

    # ----------------------------------------------------------------------------------------- arming
    def _arm_denial(self, now_s: float) -> str | None:
        """Why arming would be refused now (the STATUSTEXT), or None."""
        if self.px4:
            if not self.estimate_valid(now_s):
                return "Arming denied: heading estimate not stable"
            if self.in_failsafe:
                return "Arming denied: failsafe active"
            if self._mode == "OFFBOARD" and not self._offboard_signal(now_s):
                return "Arming denied: no offboard signal"
            if int(self.params.get("NAV_DLL_ACT")) != 0 and self._gcs_connection_lost(now_s):
                return "Arming denied: no connection to the ground control station"
            if self._battery_level() >= 2:
                return "Arming denied: battery level critical"
            return None
        if not self.estimate_valid(now_s):
            return "PreArm: AHRS: waiting for home" if now_s - self._t0 > 0.5 * self.boot_s else \
                "PreArm: EKF3 waiting for GPS config data"
        if self._failsafe == "gcs":
            return "PreArm: GCS failsafe on"
        if self.in_failsafe:
            return "Arm: failsafe active"
        if self._mode not in _AP_ARMABLE:
            return "Arm: Mode not armable"
        if self._battery_level() >= 2:
            return "PreArm: Battery 1 below critical voltage"
        return None

    def _arm(self, now_s: float, force: bool) -> int:
        if self.armed:
            return ACCEPTED
        if not force:
            reason = self._arm_denial(now_s)
            if reason:
                self._text(SEV_CRITICAL, reason)
                return TEMPORARILY_REJECTED if self.px4 else FAILED
        st = self._state()
        self.armed = True
        self.sim.motors_armed = True
        self._armed_at_s = now_s
        self._took_off = not self.sim.landed
        self._landed_since_s = now_s
        # PX4 and ArduPilot set home at arming (current position, on the ground).
        if self.sim.landed:
            self._home_local = tuple(float(v) for v in st.pos_ned_m)  # type: ignore[assignment]
            self._home_set = True
        self._text(SEV_INFO, "Armed by external command" if self.px4 else "Arming motors")
        self._event(f"armed in {self._mode}{' (forced)' if force else ''}")
        self._enter_behaviour(self._mode, now_s, st)
        return ACCEPTED

    def _disarm(self, now_s: float, reason: str, force: bool = False) -> int:
        if not self.armed:
            return ACCEPTED
        if not force and not (self.sim.landed or self.sim.on_ground):
            if self.px4:
                self._text(SEV_CRITICAL, "Disarming denied! Not landed")
                return TEMPORARILY_REJECTED
            return FAILED
        self.armed = False
        self.sim.motors_armed = False
        self.sim.set_target(None)
        self._target = None
        self._echo = None
        self._takeoff = None
        self._ap_takeoff_started = False
        self._offboard_liftoff = None
        self._fs_pending = None
        self._bat_warned = min(self._bat_warned, self._battery_level())
        if self.px4:
            self._text(SEV_INFO, f"Disarmed by {reason}")
        else:
            self._text(SEV_INFO, "Disarming motors")
        self._event(f"disarmed ({reason}) in {self._mode}")
        if self._failsafe is not None and (self.px4 or self._failsafe != "gcs"):
            self._clear_failsafe("disarmed")     # ArduCopter's failsafe.gcs stays until the GCS is heard
        if self.px4:
            self._fs_mode = None
            back = self._mode_after_disarm
            if back != self._mode:
                self._set_mode_now(back, now_s, "after disarm", user=True)
        return ACCEPTED

    def _auto_disarm(self, now_s: float) -> None:
        if not self._landed:
            return
        landed_for = now_s - max(self._landed_since_s, self._armed_at_s)
        if self.px4:
            if self._took_off:
                t = self.params.get("COM_DISARM_LAND")
                if t >= 0 and landed_for >= t:
                    self._disarm(now_s, "landing")
            else:
                t = self.params.get("COM_DISARM_PRFLT")
                climbing = self._takeoff is not None and self._takeoff.get("climbing")
                if t > 0 and not climbing and landed_for >= t:
                    self._disarm(now_s, "auto preflight disarming")
            return
        # ArduCopter: LAND (and RTL's final descent) disarm as soon as the land detector fires; otherwise
        # DISARM_DELAY seconds landed (Copter::auto_disarm_check).
        landing = self._mode == "LAND" or (self._mode == "RTL" and self._rtl is not None
                                           and self._rtl["phase"] == "land")
        if landing and self._took_off:
            self._disarm(now_s, "landed")
            return
        if self._takeoff is not None and self._takeoff.get("climbing"):
            return
        delay = self.params.get("DISARM_DELAY")
        if delay > 0 and landed_for >= delay:
            self._disarm(now_s, "auto disarm")

    # -------------------------------------------------------------------------------------------- modes
    def _mode_refusal(self, name: str, now_s: float) -> str | None:
        """Why switching to `name` is refused now (the STATUSTEXT), or None."""
        if self.px4:
            if name in _PX4_MANUAL_MODES:
                return "No manual control input"
            if name == "AUTO.MISSION":
                return "No valid mission available"
            if name not in _PX4_FLOWN:
                return f"{_PX4_HUMAN.get(name, name)} mode is not supported by this vehicle"
            if name == "OFFBOARD" and not self._offboard_signal(now_s, for_switch=True):
                return "No offboard signal"
            if name in ("AUTO.RTL", "AUTO.LOITER", "AUTO.TAKEOFF", "AUTO.LAND", "POSCTL") and \
                    not self.estimate_valid(now_s):
                return "No valid position estimate"
            return None
        if name not in _AP_FLOWN:
            if name == "AUTO":
                return "Mode change to AUTO failed: no mission"
            return f"Mode change to {name} failed: not supported by the mock"
        if self._init_done and name in _AP_REQUIRES_POSITION and not self.estimate_valid(now_s):
            return f"Mode change to {name} failed: requires position"
        return None

    def _request_mode(self, name: str, now_s: float, why: str) -> int:
        if self.px4:
            if name == self._mode and self._fs_mode is None:
                return ACCEPTED
            refusal = self._mode_refusal(name, now_s)
            if refusal:
                self._text(SEV_CRITICAL, f"Switching to {_PX4_HUMAN.get(name, name)} is currently not possible")
                self._text(SEV_CRITICAL, refusal)
                return TEMPORARILY_REJECTED
            if self._mode == "AUTO.LAND" and self.armed and not self._landed and name != "AUTO.LAND":
                self._event(f"mode change to {name} while landing (accepted)")
            if self._failsafe is not None:
                self._clear_failsafe(f"mode change to {name}")   # PX4: failsafes clear on a mode change
            self._set_mode_now(name, now_s, why, user=True)
            return ACCEPTED
        if name == self._mode:
            return ACCEPTED
        refusal = self._mode_refusal(name, now_s)
        if refusal:
            self._text(SEV_WARNING, refusal)
            return FAILED
        if not self._init_done:
            self._mode_set_during_init = True
        if self._mode == "LAND" and self.armed and not self._landed:
            self._event(f"mode change to {name} while landing (accepted)")
        self._set_mode_now(name, now_s, why, user=True)
        return ACCEPTED

    def _set_mode_now(self, name: str, now_s: float, why: str, user: bool = False) -> None:
        old = self._mode
        if user:
            self._user_mode = name
            if self.px4 and name not in _PX4_NOT_KEPT_AFTER_DISARM:
                self._mode_after_disarm = name
            if self.px4:
                self._fs_mode = None
        self._mode = name
        if old != name:
            self._event(f"mode {old} -> {name} ({why})")
        self._apply_limits()
        self._enter_behaviour(name, now_s, self._state())

    # ------------------------------------------------------------------------------------------- failsafes
    def _enter_failsafe(self, reason: str, mode: str | None, now_s: float, clears_on_signal: bool = False,
                        disarm: bool = False, terminate: bool = False, deferrable: bool = False) -> None:
        """Start a failsafe: `mode` is the action (a mode name of this personality) or None (warning only).

        PX4 (failsafe framework): `clears_on_signal` = ClearCondition::WhenConditionClears (back to the user's
        mode when the cause is gone), otherwise OnModeChangeOrDisarm; a `deferrable` action other than Hold
        is preceded by COM_FAIL_ACT_T seconds of Hold.
        """
        self._failsafe = reason
        self._fs_clears_on_signal = clears_on_signal
        self._event(f"failsafe: {reason} -> {'terminate' if terminate else 'disarm' if disarm else mode}")
        if terminate or disarm:
            self._disarm(now_s, "failsafe" if disarm else "flight termination", force=True)
            return
        if mode is None:
            return
        if self.px4:
            delay = self.params.get("COM_FAIL_ACT_T")
            if deferrable and mode != "AUTO.LOITER" and delay > 0 and not self._landed:
                self._fs_pending = (mode, now_s + delay)
                self._px4_failsafe_mode("AUTO.LOITER", now_s)
                self._text(SEV_CRITICAL, f"Failsafe activated: {_PX4_HUMAN[mode]} in {delay:.0f} seconds")
            else:
                self._px4_failsafe_mode(mode, now_s)
        else:
            self._set_mode_now(mode, now_s, f"failsafe {reason}", user=True)

    def _px4_failsafe_mode(self, mode: str, now_s: float) -> None:
        self._fs_mode = mode
        if self._mode != mode:
            old = self._mode
            self._mode = mode
            self._event(f"mode {old} -> {mode} (failsafe {self._failsafe})")
            self._apply_limits()
            self._enter_behaviour(mode, now_s, self._state())

    def _run_pending_failsafe(self, now_s: float) -> None:
        if self._fs_pending is not None and now_s >= self._fs_pending[1]:
            mode = self._fs_pending[0]
            self._fs_pending = None
            self._px4_failsafe_mode(mode, now_s)

    def _clear_failsafe(self, why: str) -> None:
        if self._failsafe is None:
            return
        self._event(f"failsafe {self._failsafe} cleared ({why})")
        self._failsafe = None
        self._fs_pending = None
        self._fs_mode = None
        self._fs_clears_on_signal = False

    # offboard (PX4) ------------------------------------------------------------------------------------
    def _offboard_signal(self, now_s: float, for_switch: bool = False) -> bool:
        fresh = now_s - self._ext_last_s <= self.params.get("COM_OF_LOSS_T") and self._ext is not None
        if not for_switch:
            return fresh
        return fresh and (now_s - self._ext_first_s >= self.offboard_min_stream_s)

    def _check_offboard_loss(self, now_s: float) -> None:
        if not self.px4:
            return
        signal = self._offboard_signal(now_s)
        if self._failsafe == "offboard" and self._fs_clears_on_signal and signal:
            self._text(SEV_INFO, "Offboard signal regained")
            self._clear_failsafe("setpoints back")
            self._set_mode_now(self._user_mode, now_s, "offboard signal regained")
            return
        if self._user_mode != "OFFBOARD" or self._failsafe is not None or signal:
            return
        act = int(self.params.get("COM_OBL_RC_ACT"))
        # Failsafe::checkModeFallback: immediate (cannot be deferred) and cleared as soon as the signal is
        # back. Position/Altitude/Stabilized (0-2) need RC, which the mock has not: `px4_no_rc_fallback`.
        fallback = self.px4_no_rc_fallback
        mode = {0: fallback, 1: fallback, 2: fallback, 3: "AUTO.RTL", 4: "AUTO.LAND", 5: "AUTO.LOITER"}.get(act)
        human = {6: "Termination", 7: "Disarm"}.get(act) or _PX4_HUMAN[mode or "AUTO.LOITER"]
        self._text(SEV_CRITICAL, f"Offboard lost, switching to {human}")
        self._text(SEV_CRITICAL, "Failsafe activated: no offboard signal")
        self._enter_failsafe("offboard", mode, now_s, clears_on_signal=act not in (6, 7),
                             terminate=act == 6, disarm=act == 7)

    # GCS link -------------------------------------------------------------------------------------------
    def _gcs_connection_lost(self, now_s: float) -> bool:
        timeout = self.params.get("COM_DL_LOSS_T") if self.px4 else self.params.get("FS_GCS_TIMEOUT")
        if self._gcs_last_s is None:
            return self.px4             # PX4 starts "lost"; ArduPilot never fires for an unseen GCS
        return now_s - self._gcs_last_s > timeout

    def _check_gcs_loss(self, now_s: float) -> None:
        lost = self._gcs_connection_lost(now_s)
        if not lost or self._gcs_lost:
            return
        if self._gcs_last_s is None:
            return                      # PX4: never connected -> arming check, not an in-flight failsafe
        self._gcs_lost = True
        if self.px4:
            self._text(SEV_CRITICAL, "Connection to ground station lost")
            act = int(self.params.get("NAV_DLL_ACT"))
            # Failsafe::fromNavDllOrRclActParam; ignored while landing (user mode AUTO.LAND)
            if act == 0 or self._failsafe is not None or self._user_mode == "AUTO.LAND":
                return
            mode = {1: "AUTO.LOITER", 2: "AUTO.RTL", 3: "AUTO.LAND"}.get(act)
            self._text(SEV_CRITICAL, "Failsafe activated: no connection to the ground control station")
            self._enter_failsafe("gcs", mode, now_s, clears_on_signal=act == 1, terminate=act == 5,
                                 disarm=act == 6, deferrable=True)
            return
        act = int(self.params.get("FS_GCS_ENABLE"))
        if act == 0 or self._failsafe is not None:
            return
        if self._landed:
            self._text(SEV_WARNING, "GCS Failsafe - Disarming")
            self._failsafe = "gcs"
            self._disarm(now_s, "GCS failsafe", force=True)
            return
        self._text(SEV_WARNING, "GCS Failsafe")
        mode = "LAND" if act in (4, 5, 7) else "RTL"
        self._enter_failsafe("gcs", mode, now_s)

    # fence ----------------------------------------------------------------------------------------------
    def _check_fence(self, now_s: float, st) -> None:
        p = self.params.get
        n, e, d = st.pos_ned_m
        hn, he, hd = self._home_local
        dist = math.hypot(n - hn, e - he)
        height = hd - d
        breach = None
        if self.px4:
            r, h = p("GF_MAX_HOR_DIST"), p("GF_MAX_VER_DIST")
            if r > 0 and dist > r:
                breach = "Maximum distance from home reached"
            elif h > 0 and height > h:
                breach = "Maximum altitude above home reached"
        elif p("FENCE_ENABLE") >= 1:
            ftype = int(p("FENCE_TYPE"))
            if ftype & 2 and dist > p("FENCE_RADIUS"):
                breach = "Fence Breached: circle"
            elif ftype & 1 and height > p("FENCE_ALT_MAX"):
                breach = "Fence Breached: max altitude"
        self.fence_breached = breach is not None
        if breach is None:
            self._fence_reported = False
            return
        if self._fence_reported:
            return
        self._fence_reported = True
        self._text(SEV_CRITICAL, breach)
        if self.px4:
            act = int(p("GF_ACTION"))
            if act == 0 or act == 1:
                self._event(f"geofence breached ({breach}), warning only")
                return
            mode = {2: "AUTO.LOITER", 3: "AUTO.RTL", 5: "AUTO.LAND"}.get(act)
            if self._failsafe is None or self._failsafe == "offboard":
                self._clear_failsafe("geofence")
                self._enter_failsafe("geofence", mode, now_s, terminate=act == 4)
            return
        act = int(p("FENCE_ACTION"))
        if act == 0:
            self._event(f"fence breached ({breach}), report only")
            return
        mode = {1: "RTL", 2: "LAND", 3: "RTL", 4: "BRAKE", 5: "RTL"}.get(act, "RTL")
        if self._mode != mode:
            self._enter_failsafe("fence", mode, now_s)

    # ------------------------------------------------------------------------------------------- commands
    def _command(self, command: int, frame: int | None, p: tuple, now_s: float) -> int | None:
        self._see(now_s)
        # A retransmission (lost ACK) of a takeoff that is now running is acknowledged the same way. Other
        # commands are idempotent by nature (arm when armed, the mode we are in, LAND while landing: ACCEPTED).
        key = (command, frame, tuple(repr(float(v)) for v in p))
        if (command == M.MAV_CMD_NAV_TAKEOFF and self._last_cmd is not None and self._last_cmd[0] == key
                and now_s - self._last_cmd[1] <= DUPLICATE_WINDOW_S and self._takeoff is not None):
            return self._last_cmd[2]
        result = self._dispatch(command, frame, p, now_s)
        if result == ACCEPTED:
            self._last_cmd = (key, now_s, result)
        return result

    def _dispatch(self, command: int, frame: int | None, p: tuple, now_s: float) -> int | None:
        p1, p2, p3, p4, p5, p6, p7 = (float(v) for v in p)
        if command == M.MAV_CMD_COMPONENT_ARM_DISARM:
            if not _fin(p1) or round(p1) not in (0, 1):
                if self.px4:
                    self._text(SEV_CRITICAL, f"Unsupported ARM_DISARM param: {p1:.3f}")
                    return UNSUPPORTED
                return UNSUPPORTED
            force = _fin(p2) and round(p2) == FORCE_ARM_MAGIC
            if round(p1) == 1:
                return self._arm(now_s, force)
            return self._disarm(now_s, "external command", force=force)
        if command == M.MAV_CMD_DO_SET_MODE:
            if not _fin(p1):
                return DENIED
            base = int(p1)
            if self.px4:
                main = int(p2) if _fin(p2) else 0
                sub = int(p3) if _fin(p3) else 0
                return self.set_mode(base, px4_custom_mode(main, sub), now_s)
            return self.set_mode(base, int(p2) if _fin(p2) else -1, now_s)
        if command == M.MAV_CMD_NAV_TAKEOFF:
            return self._cmd_takeoff(p1, p3, p4, p7, now_s)
        if command == M.MAV_CMD_NAV_LAND:
            if self.px4:
                r = self._request_mode("AUTO.LAND", now_s, "NAV_LAND")
                if r == ACCEPTED:
                    self._text(SEV_INFO, "Landing at current position")
                else:
                    self._text(SEV_CRITICAL, "Landing denied! Please land manually")
                return r
            return self._request_mode("LAND", now_s, "NAV_LAND")
        if command == M.MAV_CMD_NAV_RETURN_TO_LAUNCH:
            if self.px4:
                r = self._request_mode("AUTO.RTL", now_s, "NAV_RETURN_TO_LAUNCH")
                self._text(SEV_INFO if r == ACCEPTED else SEV_CRITICAL,
                           "Returning to launch" if r == ACCEPTED else "Return to launch denied")
                return r
            return self._request_mode("RTL", now_s, "NAV_RETURN_TO_LAUNCH")
        if command == M.MAV_CMD_NAV_LOITER_UNLIM:
            return self._request_mode("AUTO.LOITER" if self.px4 else "LOITER", now_s, "NAV_LOITER_UNLIM")
        if command == M.MAV_CMD_DO_REPOSITION:
            return self._cmd_reposition(frame, p1, p2, p4, p5, p6, p7, now_s)
        if command == M.MAV_CMD_DO_CHANGE_SPEED:
            if not (_fin(p2) and p2 > 0):
                return ACCEPTED if (_fin(p2) and p2 == -1) else DENIED
            self._cruise_override_m_s = p2
            return ACCEPTED
        if command == M.MAV_CMD_DO_SET_HOME:
            return self._cmd_set_home(frame, p1, p5, p6, p7, now_s)
        if command == M.MAV_CMD_DO_FLIGHTTERMINATION:
            if not _fin(p1):
                return DENIED
            if p1 > 0.5:
                self._event("flight termination")
                self._disarm(now_s, "flight termination", force=True)
            return ACCEPTED
        if command == M.MAV_CMD_MISSION_START:
            if self.px4:
                self._text(SEV_CRITICAL, "Mission start denied! No valid mission")
                return DENIED
            return FAILED
        if command == M.MAV_CMD_DO_FENCE_ENABLE and not self.px4:
            if _fin(p1) and round(p1) in (0, 1):
                self.params.set("FENCE_ENABLE", round(p1))
                return ACCEPTED
            return DENIED
        if command in (M.MAV_CMD_DO_ORBIT, M.MAV_CMD_NAV_WAYPOINT, M.MAV_CMD_DO_SET_ROI_LOCATION,
                       M.MAV_CMD_NAV_FOLLOW):
            return UNSUPPORTED                    # real flight commands this mock does not fly
        if command == M.MAV_CMD_CONDITION_YAW:
            return self._cmd_condition_yaw(p1, p2, p3, p4, now_s)
        return None

    def _cmd_takeoff(self, pitch: float, flags: float, yaw_deg: float, alt: float, now_s: float) -> int:
        st = self._state()
        if self.px4:
            if alt == alt and not _fin(alt):
                return DENIED
            if self._mode == "AUTO.TAKEOFF" and self._takeoff is not None:
                return ACCEPTED                   # already taking off (PX4 re-accepts)
            refusal = self._mode_refusal("AUTO.TAKEOFF", now_s)
            if refusal:
                self._text(SEV_CRITICAL, "Takeoff denied! Please disarm and retry")
                return TEMPORARILY_REJECTED
            z_min = self._home_local[2] - self.params.get("MIS_TAKEOFF_ALT")
            z_goal = z_min if math.isnan(alt) else self.origin_lat_lon_alt[2] - alt
            if z_goal > st.pos_ned_m[2] - 0.1 and not self._landed:
                self._text(SEV_CRITICAL, "Already higher than takeoff altitude")
                z_goal = st.pos_ned_m[2]
            elif z_goal > z_min:
                # navigator: the takeoff altitude is at least MIS_TAKEOFF_ALT above home
                self._text(SEV_CRITICAL, f"Using minimum takeoff altitude: {self.params.get('MIS_TAKEOFF_ALT'):.2f} m")
                z_goal = z_min
            self._pending_takeoff = (z_goal, math.radians(yaw_deg) if _fin(yaw_deg) else NAN)
            self._set_mode_now("AUTO.TAKEOFF", now_s, "NAV_TAKEOFF", user=True)
            if self._failsafe is not None:
                self._clear_failsafe("takeoff")
            return ACCEPTED
        # ArduCopter Mode::do_user_takeoff: armed, landed, a mode with user takeoff, target above us.
        if not _fin(alt):
            return FAILED
        if not self.armed:
            return FAILED
        must_navigate = not (_fin(flags) and flags != 0)   # p3: horizontal navigation by pilot acceptable
        if self._mode not in _AP_USER_TAKEOFF and not (self._mode == "ALT_HOLD" and not must_navigate):
            return FAILED
        if not self._landed:
            return FAILED
        z_goal = self._home_local[2] - alt
        if z_goal >= st.pos_ned_m[2]:
            return FAILED                         # "can't takeoff downwards"
        self._start_takeoff(z_goal, NAN, now_s, st, speed=self.params.get("WPNAV_SPEED_UP") / 100.0)
        self._ap_takeoff_started = True
        return ACCEPTED

    def _cmd_condition_yaw(self, angle_deg: float, rate_deg_s: float, direction: float, relative: float,
                           now_s: float) -> int:
        if self.px4:
            return None  # type: ignore[return-value]  # PX4 handles CONDITION_YAW only in missions
        if not _fin(angle_deg) or self._mode != "GUIDED":
            return FAILED
        st = self._state()
        yaw = math.radians(angle_deg)
        if _fin(relative) and relative > 0:
            yaw = st.yaw_rad + (yaw if not (_fin(direction) and direction < 0) else -yaw)
        self._hold_yaw = _wrap_pi(yaw)
        if self._ext is not None:
            self._ext["yaw"] = self._hold_yaw
        return ACCEPTED

    def _cmd_reposition(self, frame: int | None, speed: float, flags: float, yaw_deg: float, lat: float,
                        lon: float, alt: float, now_s: float) -> int:
        change_mode = _fin(flags) and (int(flags) & 1)
        if frame is None:                         # COMMAND_LONG: degrees as floats
            lat_int, lon_int = lat * 1e7, lon * 1e7
            frame = M.MAV_FRAME_GLOBAL
        else:
            lat_int, lon_int = lat, lon
        st = self._state()
        cur = st.pos_ned_m
        if _fin(lat_int) and _fin(lon_int) and not (lat_int == 0 and lon_int == 0):
            n, e, _ = self.global_to_local(lat_int, lon_int, 0.0)
        else:
            n, e = cur[0], cur[1]
        if _fin(alt):
            rel = frame in (M.MAV_FRAME_GLOBAL_RELATIVE_ALT, M.MAV_FRAME_GLOBAL_RELATIVE_ALT_INT)
            d = (self._home_local[2] - alt) if rel else (self.origin_lat_lon_alt[2] - alt)
        else:
            d = cur[2]
        if self.px4:
            if change_mode and self._mode != "AUTO.LOITER":
                r = self._request_mode("AUTO.LOITER", now_s, "DO_REPOSITION")
                if r != ACCEPTED:
                    self._text(SEV_CRITICAL, "Reposition command rejected")
                    return r
            elif self._mode != "AUTO.LOITER":
                return ACCEPTED                   # PX4 acks, navigator ignores outside Hold
            speed_xy = speed if (_fin(speed) and speed > 0) else self._cruise_xy()
            self._start_goto((n, e, d), speed_xy, math.radians(yaw_deg) if _fin(yaw_deg) else NAN, st)
            return ACCEPTED
        if self._mode != "GUIDED":
            if not change_mode:
                return FAILED
            r = self._request_mode("GUIDED", now_s, "DO_REPOSITION")
            if r != ACCEPTED:
                return r
        self._ext = {"kind": "pos", "pos": (n, e, d), "vel": (0.0, 0.0, 0.0), "acc": (0.0, 0.0, 0.0),
                     "yaw": math.radians(yaw_deg) if _fin(yaw_deg) else NAN, "yaw_rate": NAN, "t": now_s}
        return ACCEPTED

    def _cmd_set_home(self, frame: int | None, use_current: float, lat: float, lon: float, alt: float,
                      now_s: float) -> int:
        if _fin(use_current) and use_current > 0.5:
            st = self._state()
            self._home_local = tuple(float(v) for v in st.pos_ned_m)  # type: ignore[assignment]
            return ACCEPTED
        if not (_fin(lat) and _fin(lon) and _fin(alt)):
            return DENIED
        if frame is None:
            lat, lon = lat * 1e7, lon * 1e7
        self._home_local = self.global_to_local(lat, lon, alt)
        return ACCEPTED

    # ------------------------------------------------------------------------------------------- setpoints
    def _invalid_setpoint(self, what: str) -> bool:
        if self.px4:
            self._text(SEV_CRITICAL, f"{what} invalid")
        return False

    def _px4_local_setpoint(self, mask: int, frame: int, pos, vel, acc, yaw: float, yaw_rate: float,
                            now_s: float) -> bool:
        if frame not in (M.MAV_FRAME_LOCAL_NED, M.MAV_FRAME_BODY_NED):
            self._text(SEV_CRITICAL, f"SET_POSITION_TARGET_LOCAL_NED coordinate frame {frame} unsupported")
            return False
        if mask & _FORCE:
            self._text(SEV_CRITICAL, "SET_POSITION_TARGET_LOCAL_NED force setpoint not supported")
            return False
        bits = ((_X, _Y, _Z), (_VX, _VY, _VZ), (_AX, _AY, _AZ))
        vals = [[NAN if mask & b else float(v) for v, b in zip(vec, bs)] for vec, bs in zip((pos, vel, acc), bits)]
        yaw_v = NAN if mask & _YAW else float(yaw)
        yaw_rate_v = NAN if mask & _YAW_RATE else float(yaw_rate)
        if any(v in (math.inf, -math.inf) for vec in vals for v in vec) or yaw_v in (math.inf, -math.inf) \
                or yaw_rate_v in (math.inf, -math.inf):
            return self._invalid_setpoint("SET_POSITION_TARGET_LOCAL_NED")
        p, v, a = vals
        if frame == M.MAV_FRAME_BODY_NED:
            st = self._state()
            p = [NAN, NAN, NAN]                    # PX4 discards positions in BODY_NED
            cy, sy = math.cos(st.yaw_rad), math.sin(st.yaw_rad)
            if not (math.isnan(v[0]) and math.isnan(v[1])):
                vx, vy = (0.0 if math.isnan(v[0]) else v[0]), (0.0 if math.isnan(v[1]) else v[1])
                v = [cy * vx - sy * vy, sy * vx + cy * vy, v[2]]
            if not all(math.isnan(x) for x in a):
                a = list(_rotate_body_to_ned(st.quat_wxyz, [0.0 if math.isnan(x) else x for x in a]))
        if all(math.isnan(x) for x in p + v + a):
            return self._invalid_setpoint("SET_POSITION_TARGET_LOCAL_NED")
        if now_s - self._ext_last_s > self.params.get("COM_OF_LOSS_T"):
            self._ext_first_s = now_s
        self._ext_last_s = now_s
        self._ext = {"kind": "px4", "pos": tuple(p), "vel": tuple(v), "acc": tuple(a), "yaw": yaw_v,
                     "yaw_rate": yaw_rate_v, "t": now_s}
        return True

    def _ap_local_setpoint(self, mask: int, frame: int, pos, vel, acc, yaw: float, yaw_rate: float,
                           now_s: float) -> bool:
        if self._mode != "GUIDED":
            return False                           # ArduCopter ignores targets outside GUIDED
        if frame not in (M.MAV_FRAME_LOCAL_NED, M.MAV_FRAME_LOCAL_OFFSET_NED, M.MAV_FRAME_BODY_NED,
                         M.MAV_FRAME_BODY_OFFSET_NED):
            self._guided_stop(now_s)
            return False
        pos_ignore = (mask & _POS_IGNORE) == _POS_IGNORE
        vel_ignore = (mask & _VEL_IGNORE) == _VEL_IGNORE
        acc_ignore = (mask & _ACC_IGNORE) == _ACC_IGNORE
        if mask & _FORCE and not acc_ignore:
            self._guided_stop(now_s)
            return False
        used = ([] if pos_ignore else list(pos)) + ([] if vel_ignore else list(vel)) + \
            ([] if acc_ignore else list(acc))
        if any(not _fin(float(v)) for v in used):
            self._guided_stop(now_s)               # non-finite input: stop (hold position)
            return False
        st = self._state()
        body = frame in (M.MAV_FRAME_BODY_NED, M.MAV_FRAME_BODY_OFFSET_NED)
        cy, sy = math.cos(st.yaw_rad), math.sin(st.yaw_rad)

        def rot(x: float, y: float) -> tuple[float, float]:
            return (cy * x - sy * y, sy * x + cy * y) if body else (x, y)

        p = v = a = None
        if not pos_ignore:
            px, py = rot(float(pos[0]), float(pos[1]))
            p = (px, py, float(pos[2]))
            if frame != M.MAV_FRAME_LOCAL_NED:
                p = (p[0] + st.pos_ned_m[0], p[1] + st.pos_ned_m[1], p[2] + st.pos_ned_m[2])
        if not vel_ignore:
            vx, vy = rot(float(vel[0]), float(vel[1]))
            v = (vx, vy, float(vel[2]))
        if not acc_ignore:
            ax, ay = rot(float(acc[0]), float(acc[1]))
            a = (ax, ay, float(acc[2]))
        yaw_v = NAN if (mask & _YAW or not _fin(float(yaw))) else float(yaw)
        if body and _fin(yaw_v):
            yaw_v = _wrap_pi(st.yaw_rad + yaw_v)
        yaw_rate_v = NAN if (mask & _YAW_RATE or not _fin(float(yaw_rate))) else float(yaw_rate)
        if p is not None and v is not None:
            kind = "posvel"
        elif p is None and v is not None:
            kind = "vel"
        elif p is None and v is None and a is not None:
            kind = "acc"
        elif p is not None and v is None and a is None:
            kind = "pos"
        else:
            self._guided_stop(now_s)
            return False
        self._ext = {"kind": kind, "pos": p, "vel": v or (0.0, 0.0, 0.0), "acc": a or (0.0, 0.0, 0.0),
                     "yaw": yaw_v, "yaw_rate": yaw_rate_v, "t": now_s}
        self._ext_last_s = now_s
        if self._takeoff is not None:
            self._takeoff = None                   # a new GUIDED target replaces the takeoff (submode change)
            self._event("GUIDED target received during takeoff: takeoff abandoned")
        return True

    def _guided_stop(self, now_s: float) -> None:
        """ArduCopter `mode_guided.init(true)`: stop at the stopping point and hold."""
        st = self._state()
        self._ext = {"kind": "pos", "pos": self._stopping_point(st), "vel": (0.0, 0.0, 0.0),
                     "acc": (0.0, 0.0, 0.0), "yaw": NAN, "yaw_rate": NAN, "t": now_s}

    # ------------------------------------------------------------------------------------------- behaviours
    def _stopping_point(self, st) -> tuple[float, float, float]:
        a_xy = self.params.get("MPC_ACC_HOR") if self.px4 else self.params.get("WPNAV_ACCEL") / 100.0
        a_z = 3.0
        (n, e, d), (vn, ve, vd) = st.pos_ned_m, st.vel_ned_m_s
        return (n + vn * abs(vn) / (2 * a_xy), e + ve * abs(ve) / (2 * a_xy), d + vd * abs(vd) / (2 * a_z))

    def _enter_behaviour(self, mode: str, now_s: float, st) -> None:
        """Reset the state the new mode flies from (hold point, legs, ...)."""
        self._takeoff = None if mode != "AUTO.TAKEOFF" or not self.px4 else self._takeoff
        self._land = None
        self._rtl = None
        self._hold_pos = self._stopping_point(st) if not self._landed else tuple(st.pos_ned_m)  # type: ignore[assignment]
        self._hold_yaw = st.yaw_rad
        if self.px4:
            if mode == "AUTO.TAKEOFF" and (self._takeoff is None or self._takeoff["climbing"]):
                default = (self._home_local[2] - self.params.get("MIS_TAKEOFF_ALT"), NAN)
                z_goal, yaw = self._pending_takeoff or default
                self._pending_takeoff = None
                self._start_takeoff(z_goal, yaw, now_s, st, speed=self.params.get("MPC_TKO_SPEED"))
            elif mode == "AUTO.LAND":
                self._land = {"xy": self._hold_pos[:2]}
            elif mode == "AUTO.RTL":
                self._start_rtl(st)
            elif mode == "OFFBOARD":
                self._offboard_liftoff = None
        else:
            if mode == "LAND":
                self._land = {"xy": self._hold_pos[:2]}
            elif mode == "RTL":
                self._start_rtl(st)
            elif mode == "GUIDED":
                self._ext = None
        self._goto: _Leg | None = None

    def _start_takeoff(self, z_goal: float, yaw: float, now_s: float, st, speed: float) -> None:
        n, e, d = st.pos_ned_m
        self._takeoff = {"xy": (n, e), "z_goal": z_goal, "yaw": yaw if _fin(yaw) else st.yaw_rad,
                         "z_ref": d, "vz": 0.0, "speed": speed, "climbing": self.armed, "t0": now_s}

    def _start_goto(self, goal, speed_xy: float, yaw: float, st) -> None:
        self._goto = _Leg(st.pos_ned_m, goal, speed_xy, self.params.get("MPC_ACC_HOR") if self.px4 else 2.5,
                          v0_m_s=math.hypot(*st.vel_ned_m_s[:2]))
        self._hold_pos = tuple(goal)  # type: ignore[assignment]
        if _fin(yaw):
            self._hold_yaw = yaw

    def _start_rtl(self, st) -> None:
        p = self.params.get
        hn, he, hd = self._home_local
        n, e, d = st.pos_ned_m
        dist = math.hypot(n - hn, e - he)
        alt_now = hd - d
        if self.px4:
            ret_alt = p("RTL_RETURN_ALT")
            cone = p("RTL_CONE_ANG") if "RTL_CONE_ANG" in self.params else 45.0
            if 0 < cone < 90:
                ret_alt = max(p("RTL_DESCEND_ALT"), min(ret_alt, dist / math.tan(math.radians(cone))))
            ret_alt = max(ret_alt, alt_now)
            final_alt = min(p("RTL_DESCEND_ALT"), ret_alt)
            loiter_s = max(0.0, p("RTL_LAND_DELAY"))
            up, dn = p("MPC_Z_V_AUTO_UP") if "MPC_Z_V_AUTO_UP" in self.params else 3.0, \
                p("MPC_Z_V_AUTO_DN") if "MPC_Z_V_AUTO_DN" in self.params else 1.5
        else:
            rtl_alt = p("RTL_ALT") / 100.0
            ret_alt = alt_now if rtl_alt <= 0 else rtl_alt
            slope = p("RTL_CONE_SLOPE") if "RTL_CONE_SLOPE" in self.params else 3.0
            if slope >= 0.5:
                ret_alt = max(alt_now, min(ret_alt, max(dist * slope, alt_now + 2.5)))
            ret_alt = max(ret_alt, alt_now + p("RTL_CLIMB_MIN") / 100.0)
            final = p("RTL_ALT_FINAL") / 100.0
            final_alt = final if final > 0 else ret_alt
            loiter_s = p("RTL_LOIT_TIME") / 1000.0
            up, dn = p("WPNAV_SPEED_UP") / 100.0, p("WPNAV_SPEED_DN") / 100.0
        if self._landed:
            self._rtl = {"phase": "done", "leg": None}
            return
        self._rtl = {"phase": "climb", "ret_z": hd - ret_alt, "final_z": hd - final_alt, "loiter_s": loiter_s,
                     "up": up, "dn": dn, "leg": _Leg(st.pos_ned_m, (n, e, hd - ret_alt), up, 1.5,
                                                     v0_m_s=max(0.0, -st.vel_ned_m_s[2])),
                     "yaw": st.yaw_rad, "t": 0.0}
        self._event(f"RTL: return altitude {ret_alt:.1f} m, {dist:.1f} m from home")

    # ------------------------------------------------------------------------------------------- flying
    def _fly(self, now_s: float, dt: float, st) -> None:
        if not self.armed:
            if self._target is not None or self.sim.target is not None:
                self.sim.set_target(None)
            self._target = None
            self._echo = None
            return
        target = self._px4_target(now_s, dt, st) if self.px4 else self._ap_target(now_s, dt, st)
        self._set_target(target, now_s)

    def _set_target(self, target: Target | None, now_s: float) -> None:
        if target == self._target and (target is not None or self.sim.target is None):
            return
        self.sim.set_target(target)
        self._target = target
        if target is None:
            self._echo = None
            return
        mask = 0
        for vec, bs in ((target.pos_ned_m, (_X, _Y, _Z)), (target.vel_ned_m_s, (_VX, _VY, _VZ)),
                        (target.acc_ned_m_s2, (_AX, _AY, _AZ))):
            for v, b in zip(vec, bs):
                if math.isnan(v):
                    mask |= b
        if math.isnan(target.yaw_rad):
            mask |= _YAW
        if math.isnan(target.yaw_rate_rad_s):
            mask |= _YAW_RATE
        self._echo = PositionTargetEcho(now_s, mask, M.MAV_FRAME_LOCAL_NED, target.pos_ned_m, target.vel_ned_m_s,
                                        target.acc_ned_m_s2, target.yaw_rad, target.yaw_rate_rad_s)

    def _hold_target(self, dt: float = 1.0 / LOGIC_HZ) -> Target | None:
        if self._goto is not None:
            pos, vel = self._goto.step(dt)
            if self._goto.done:
                self._goto = None
            return Target(pos, vel, _nan3(), self._hold_yaw, NAN)
        if self._landed:
            return None                            # sticks centred / hold on the ground: stay at idle
        return Target(self._hold_pos, _nan3(), _nan3(), self._hold_yaw, NAN)  # type: ignore[arg-type]

    def _takeoff_target(self, now_s: float, dt: float, st) -> Target:
        to = self._takeoff
        assert to is not None
        if not to["climbing"]:
            to["climbing"] = True
            to["z_ref"] = st.pos_ned_m[2]
            to["t0"] = now_s
        ramp_t = self.params.get("MPC_TKO_RAMP_T") if self.px4 else 1.0
        speed = to["speed"]
        acc = speed / ramp_t if ramp_t > 0 else 100.0
        err = to["z_goal"] - to["z_ref"]                 # negative = climb
        direction = -1.0 if err < 0 else 1.0
        v = min(speed, abs(to["vz"]) + acc * dt, math.sqrt(2.0 * 1.0 * abs(err)))
        step = min(abs(err), v * dt)
        to["z_ref"] += direction * step
        to["vz"] = direction * v if abs(err) > 1e-3 else 0.0
        return Target((to["xy"][0], to["xy"][1], to["z_ref"]), (NAN, NAN, to["vz"]), _nan3(), to["yaw"], NAN)

    def _takeoff_done(self, st) -> bool:
        to = self._takeoff
        assert to is not None
        acc_rad = self.params.get("NAV_MC_ALT_RAD") if self.px4 else 0.1
        return abs(to["z_ref"] - to["z_goal"]) < 1e-3 and abs(st.pos_ned_m[2] - to["z_goal"]) < acc_rad

    def _land_target(self, st, phase_speed: float | None = None) -> Target | None:
        assert self._land is not None or self._rtl is not None
        xy = self._land["xy"] if self._land is not None else self._home_local[:2]
        if self._landed and self._took_off:
            return None                            # touched down: idle until the auto-disarm
        h = self._home_local[2] - st.pos_ned_m[2]
        p = self.params.get
        if self.px4:
            v_max, v_land = p("MPC_Z_VEL_MAX_DN"), p("MPC_LAND_SPEED")
            a1, a2 = p("MPC_LAND_ALT1"), p("MPC_LAND_ALT2")
            if h > a1:
                vz = v_max
            elif h > a2 and a1 > a2:
                vz = v_land + (v_max - v_land) * (h - a2) / (a1 - a2)
            else:
                vz = v_land
        else:
            high = p("LAND_SPEED_HIGH") / 100.0 or p("WPNAV_SPEED_DN") / 100.0
            vz = high if h > p("LAND_ALT_LOW") / 100.0 else p("LAND_SPEED") / 100.0
        return Target((xy[0], xy[1], NAN), (NAN, NAN, vz), _nan3(), self._hold_yaw, NAN)

    def _rtl_target(self, now_s: float, dt: float, st) -> Target | None:
        r = self._rtl
        assert r is not None
        hn, he, hd = self._home_local
        phase = r["phase"]
        if phase == "done":
            return None if self._landed else Target(self._hold_pos, _nan3(), _nan3(), self._hold_yaw, NAN)  # type: ignore[arg-type]
        if phase in ("climb", "return", "descend"):
            leg: _Leg = r["leg"]
            pos, vel = leg.step(dt)
            yaw = r["yaw"]
            if phase == "return":
                dn_, de_ = hn - st.pos_ned_m[0], he - st.pos_ned_m[1]
                if math.hypot(dn_, de_) > 2.0:
                    yaw = r["yaw"] = math.atan2(de_, dn_)   # both autopilots face the way home by default
            tgt = Target(pos, vel, _nan3(), yaw, NAN)
            if leg.done and math.dist(st.pos_ned_m, leg.goal) < 1.0:
                if phase == "climb":
                    r["phase"] = "return"
                    r["leg"] = _Leg(leg.goal, (hn, he, r["ret_z"]), self._cruise_xy(),
                                    self.params.get("MPC_ACC_HOR") if self.px4 else
                                    self.params.get("WPNAV_ACCEL") / 100.0)
                elif phase == "return":
                    if r["final_z"] > r["ret_z"] + 0.1:
                        r["phase"] = "descend"
                        r["leg"] = _Leg(leg.goal, (hn, he, r["final_z"]), r["dn"], 1.0)
                    else:
                        r["phase"] = "loiter"
                        r["t"] = now_s
                else:
                    r["phase"] = "loiter"
                    r["t"] = now_s
            return tgt
        if phase == "loiter":
            goal = (hn, he, r["final_z"] if r["final_z"] > r["ret_z"] else r["ret_z"])
            land_now = now_s - r["t"] >= r["loiter_s"]
            if not self.px4 and self.params.get("RTL_ALT_FINAL") > 0:
                land_now = False                  # ArduCopter: hover at RTL_ALT_FINAL
            if self.px4 and self.params.get("RTL_LAND_DELAY") < 0:
                land_now = False
            if land_now:
                r["phase"] = "land"
                self._hold_yaw = r["yaw"]
            return Target(goal, (0.0, 0.0, 0.0), _nan3(), r["yaw"], NAN)
        # land
        return self._land_target(st)

    def _px4_target(self, now_s: float, dt: float, st) -> Target | None:
        mode = self._mode
        if mode == "AUTO.TAKEOFF" and self._takeoff is not None:
            tgt = self._takeoff_target(now_s, dt, st)
            if self._takeoff_done(st):
                to = self._takeoff
                self._takeoff = None
                # COM_TAKEOFF_ACT 1 (Mission) needs a mission: without one PX4 holds, as with 0
                self._set_mode_now("AUTO.LOITER", now_s, "takeoff complete", user=True)
                self._hold_pos = (to["xy"][0], to["xy"][1], to["z_goal"])
                self._hold_yaw = to["yaw"]
                return Target(self._hold_pos, _nan3(), _nan3(), self._hold_yaw, NAN)  # type: ignore[arg-type]
            return tgt
        if mode in ("POSCTL", "AUTO.LOITER", "AUTO.TAKEOFF"):
            return self._hold_target(dt)
        if mode == "AUTO.LAND":
            return self._land_target(st)
        if mode == "AUTO.RTL":
            return self._rtl_target(now_s, dt, st)
        if mode == "OFFBOARD":
            return self._offboard_target(now_s, st, dt)
        return self._hold_target(dt)

    def _offboard_target(self, now_s: float, st, dt: float = 1.0 / LOGIC_HZ) -> Target | None:
        sp = self._ext
        if sp is None:
            return self._hold_target(dt)
        pos, vel, acc = sp["pos"], sp["vel"], sp["acc"]
        if self._landed and self._offboard_liftoff is None:
            # PX4 TakeoffHandling: on the ground the vehicle waits at idle for a climb demand.
            want = (not math.isnan(pos[2]) and pos[2] < st.pos_ned_m[2] - 0.2) or \
                   (not math.isnan(vel[2]) and vel[2] < -0.3) or (not math.isnan(acc[2]) and acc[2] < -1.0)
            if not want:
                return None
            self._offboard_liftoff = {"xy": tuple(st.pos_ned_m[:2]), "t0": now_s, "yaw": st.yaw_rad}
        lo = self._offboard_liftoff
        if lo is not None:
            # Horizontal setpoints are not tracked until the takeoff climb has ended (observed on PX4 SITL).
            ramp_t = self.params.get("MPC_TKO_RAMP_T")
            if not math.isnan(pos[2]):
                climb_done = abs(st.pos_ned_m[2] - pos[2]) < self.params.get("NAV_MC_ALT_RAD")
            else:
                climb_done = now_s - lo["t0"] >= ramp_t
            if climb_done or now_s - lo["t0"] > 30.0:
                self._offboard_liftoff = None
            else:
                return Target((lo["xy"][0], lo["xy"][1], pos[2]), (NAN, NAN, vel[2]), (NAN, NAN, acc[2]),
                              lo["yaw"], NAN)
        return Target(pos, vel, acc, sp["yaw"], sp["yaw_rate"])

    def _ap_target(self, now_s: float, dt: float, st) -> Target | None:
        mode = self._mode
        if self._takeoff is not None and (mode in _AP_USER_TAKEOFF or mode == "ALT_HOLD"):
            tgt = self._takeoff_target(now_s, dt, st)
            if self._takeoff_done(st):
                to = self._takeoff
                self._takeoff = None
                self._hold_pos = (to["xy"][0], to["xy"][1], to["z_goal"])
                self._hold_yaw = to["yaw"]
                self._ext = {"kind": "pos", "pos": self._hold_pos, "vel": (0.0, 0.0, 0.0), "acc": (0.0, 0.0, 0.0),
                             "yaw": to["yaw"], "yaw_rate": NAN, "t": now_s}
                self._event("takeoff complete")
            return tgt
        if mode == "LAND":
            return self._land_target(st)
        if mode == "RTL":
            return self._rtl_target(now_s, dt, st)
        if self._landed and not self._ap_takeoff_started:
            return None                            # GUIDED/LOITER/STABILIZE on the ground: idle until takeoff
        if mode in ("LOITER", "POSHOLD", "BRAKE"):
            return self._hold_target(dt)
        if mode in ("STABILIZE", "ALT_HOLD"):
            # Sticks centred: level (no horizontal acceleration), hold the climb rate at zero.
            return Target(_nan3(), (NAN, NAN, 0.0), (0.0, 0.0, NAN), NAN, NAN)
        if mode == "GUIDED":
            return self._guided_target(now_s, st, dt)
        return self._hold_target(dt)

    def _guided_target(self, now_s: float, st, dt: float = 1.0 / LOGIC_HZ) -> Target | None:
        sp = self._ext
        if sp is None:
            return self._hold_target(dt)
        timeout = self.params.get("GUID_TIMEOUT")
        kind = sp["kind"]
        expired = now_s - sp["t"] > timeout
        if kind in ("vel", "acc") and expired:
            # GUID_TIMEOUT: velocity/acceleration targets expire -> stop and hold the stopping point.
            self._ext = {"kind": "pos", "pos": self._stopping_point(st), "vel": (0.0, 0.0, 0.0),
                         "acc": (0.0, 0.0, 0.0), "yaw": NAN, "yaw_rate": NAN, "t": now_s, "expired": True}
            self._event(f"GUIDED {kind} target expired after {timeout:.1f} s: stopping")
            sp = self._ext
            kind = "pos"
        yaw_rate = sp["yaw_rate"] if not expired else NAN
        yaw = sp["yaw"]
        if kind == "pos":
            pos, vel, acc = sp["pos"], _nan3(), _nan3()
            if math.isnan(yaw) and math.isnan(yaw_rate):
                d = math.hypot(pos[0] - st.pos_ned_m[0], pos[1] - st.pos_ned_m[1])
                if d > 2.0 and not sp.get("expired"):
                    yaw = math.atan2(pos[1] - st.pos_ned_m[1], pos[0] - st.pos_ned_m[0])  # auto-yaw: face target
                    sp["auto_yaw"] = yaw
                else:
                    yaw = sp.get("auto_yaw", NAN)
        elif kind == "posvel":
            pos = sp["pos"]
            vel = sp["vel"] if not expired else (0.0, 0.0, 0.0)
            acc = sp["acc"] if not expired else _nan3()
        elif kind == "vel":
            pos, vel, acc = _nan3(), sp["vel"], sp["acc"]
        else:
            pos, vel, acc = _nan3(), _nan3(), sp["acc"]
        if kind in ("vel", "posvel") and math.isnan(yaw) and math.isnan(yaw_rate) and not expired:
            v = sp["vel"]
            if math.hypot(v[0], v[1]) > 0.5:
                yaw = math.atan2(v[1], v[0])   # ArduCopter auto-yaw faces the direction of travel
        return Target(tuple(pos), tuple(vel), tuple(acc), yaw, yaw_rate)  # type: ignore[arg-type]


def _rotate_body_to_ned(q: Sequence[float], v: Sequence[float]) -> tuple[float, float, float]:
    w, x, y, z = q
    vx, vy, vz = v
    r00 = 1 - 2 * (y * y + z * z)
    r01 = 2 * (x * y - w * z)
    r02 = 2 * (x * z + w * y)
    r10 = 2 * (x * y + w * z)
    r11 = 1 - 2 * (x * x + z * z)
    r12 = 2 * (y * z - w * x)
    r20 = 2 * (x * z - w * y)
    r21 = 2 * (y * z + w * x)
    r22 = 1 - 2 * (x * x + y * y)
    return (r00 * vx + r01 * vy + r02 * vz, r10 * vx + r11 * vy + r12 * vz, r20 * vx + r21 * vy + r22 * vz)
