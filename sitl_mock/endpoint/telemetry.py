"""The mock's telemetry messages: what the estimator and the autopilot report, encoded as MAVLink 2 messages.

Owns: one builder per message the mock can send (HEARTBEAT, SYS_STATUS, GPS, attitude, local/global position,
VFR_HUD, position targets, battery, home, extended state, estimator status, AUTOPILOT_VERSION, MISSION_CURRENT,
RC_CHANNELS while the simulated transmitter is on), the once-per-physics-step sample of `sim.measured()`, the
per-service-round cache, the local-frame offset on outgoing positions, and the field clamping MAVLink's integer
types need. Must not: schedule or send (the endpoint does), or change the autopilot.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass
from typing import cast

from pymavlink.dialects.v20 import ardupilotmega as M

from sitl_mock.endpoint.profiles import (
    ATTITUDE,
    ATTITUDE_QUATERNION,
    AUTOPILOT_VERSION,
    BATTERY_STATUS,
    EKF_STATUS_REPORT,
    EXTENDED_SYS_STATE,
    GLOBAL_POSITION_INT,
    GPS_RAW_INT,
    HEARTBEAT,
    HOME_POSITION,
    LOCAL_POSITION_NED,
    MISSION_CURRENT,
    POSITION_TARGET_GLOBAL_INT,
    POSITION_TARGET_LOCAL_NED,
    RC_CHANNELS,
    SYS_STATUS,
    SYSTEM_TIME,
    VFR_HUD,
    WireProfile,
)

_Vec3 = tuple[float, float, float]
_Vec4 = tuple[float, float, float, float]

BATTERY_CELLS = 4


@dataclass(frozen=True, slots=True)
class _Kinematics:
    pos_ned_m: tuple[float, float, float]
    vel_ned_m_s: tuple[float, float, float]
    quat_wxyz: tuple[float, float, float, float]
    roll_rad: float
    pitch_rad: float
    yaw_rad: float
    rates_frd_rad_s: tuple[float, float, float]
    throttle: float


class Telemetry:
    """Message builders for one vehicle; `build(msg_id, now_s)` -> message, or None when there is none."""

    def __init__(
        self,
        wire: WireProfile,
        sim,
        autopilot,
        *,
        unix_epoch_s: float,
        uid: int,
        local_offset_ned_m: tuple[float, float, float],
        warn: Callable[[str, str], None],
    ) -> None:
        self.wire = wire
        self.sim = sim
        self.autopilot = autopilot
        self.unix_epoch_s = unix_epoch_s  # SYSTEM_TIME's unix time at boot (fixed: deterministic)
        self.uid = uid
        self.local_offset_ned_m = local_offset_ned_m
        self._warn = warn
        self.builders: dict[int, Callable[[float], object | None]] = {
            HEARTBEAT: self.heartbeat,
            SYS_STATUS: self._sys_status,
            SYSTEM_TIME: self._system_time,
            GPS_RAW_INT: self._gps_raw_int,
            ATTITUDE: self._attitude,
            ATTITUDE_QUATERNION: self._attitude_quaternion,
            LOCAL_POSITION_NED: self._local_position_ned,
            GLOBAL_POSITION_INT: self._global_position_int,
            VFR_HUD: self._vfr_hud,
            POSITION_TARGET_LOCAL_NED: self._position_target_local_ned,
            POSITION_TARGET_GLOBAL_INT: self._position_target_global_int,
            BATTERY_STATUS: self._battery_status,
            HOME_POSITION: self.home_position,
            EXTENDED_SYS_STATE: self._extended_sys_state,
            AUTOPILOT_VERSION: self.autopilot_version,
            MISSION_CURRENT: self._mission_current,
            RC_CHANNELS: self._rc_channels,
            wire.estimator_msg_id: (
                self._ekf_status_report if wire.estimator_msg_id == EKF_STATUS_REPORT else self._estimator_status
            ),
        }
        self._cache: dict[int, tuple[float, object | None]] = {}
        self._kin_cache: tuple[float, _Kinematics] | None = None

    def new_round(self) -> None:
        """A service round starts: messages built from now on are fresh."""
        self._cache.clear()

    def cached(self, msg_id: int, now_s: float):
        """The message for this round (built once, shared by every link); None if it cannot be built."""
        hit = self._cache.get(msg_id)
        if hit is not None:
            return hit[1]
        build = self.builders.get(msg_id)
        try:
            m = build(now_s) if build is not None else None
        except Exception as exc:  # noqa: BLE001 - a message that cannot be built is skipped, warned once
            self._warn(f"build:{msg_id}", f"building message {msg_id}: {exc!r}")
            m = None
        self._cache[msg_id] = (now_s, m)
        return m

    def local(self, pos_ned_m) -> tuple[float, float, float]:
        """A simulation-frame position in the vehicle's reported local frame."""
        ox, oy, oz = self.local_offset_ned_m
        return (pos_ned_m[0] + ox, pos_ned_m[1] + oy, pos_ned_m[2] + oz)

    def _kin(self) -> _Kinematics:
        """What the estimator reports (`sim.measured()`: truth + noise), sampled once per physics step."""
        t = self.sim.t_s
        if self._kin_cache is not None and self._kin_cache[0] == t:
            return self._kin_cache[1]
        m = self.sim.measured()
        # tuple(map(...)) keeps each vector's length; the casts only say so
        k = _Kinematics(
            cast(_Vec3, tuple(map(float, m.pos_ned_m))),
            cast(_Vec3, tuple(map(float, m.vel_ned_m_s))),
            cast(_Vec4, tuple(map(float, m.quat_wxyz))),
            float(m.roll_rad),
            float(m.pitch_rad),
            float(m.yaw_rad),
            cast(_Vec3, tuple(map(float, m.rates_frd_rad_s))),
            float(self.sim.thrust_fraction),
        )
        self._kin_cache = (t, k)
        return k

    # ------------------------------------------------------------------------------------ builders
    def heartbeat(self, now_s: float):
        hb = self.autopilot.heartbeat
        return M.MAVLink_heartbeat_message(hb.type, hb.autopilot, hb.base_mode, hb.custom_mode, hb.system_status, 3)

    def _sys_status(self, now_s: float):
        ap = self.autopilot
        v, a, pct, _mah = _battery(ap)
        return M.MAVLink_sys_status_message(
            _u32(ap.sensors_present),
            _u32(ap.sensors_enabled),
            _u32(ap.sensors_health(now_s)),
            250,
            _clamp_int(v * 1000.0, 0, 65535),
            _clamp_int(a * 100.0, -1, 32767),
            _clamp_int(pct, -1, 100),
            0,
            0,
            0,
            0,
            0,
            0,
        )

    def _system_time(self, now_s: float):
        return M.MAVLink_system_time_message(int((self.unix_epoch_s + now_s) * 1e6), _boot_ms(now_s))

    def _gps_raw_int(self, now_s: float):
        k = self._kin()
        lat, lon, alt = self.autopilot.local_to_global(k.pos_ned_m)
        vn, ve, _vd = k.vel_ned_m_s
        gs = math.hypot(vn, ve)
        cog = (math.degrees(math.atan2(ve, vn)) % 360.0) if gs > 0.2 else 0.0
        fix = 3 if self.autopilot.estimate_valid(now_s) else 0
        return M.MAVLink_gps_raw_int_message(
            int(now_s * 1e6),
            fix,
            _deg7(lat),
            _deg7(lon),
            _clamp_int(alt * 1000.0, -(2**31), 2**31 - 1),
            80,
            120,
            _clamp_int(gs * 100.0, 0, 65534),
            _clamp_int(cog * 100.0, 0, 35999),
            14,
        )

    def _attitude(self, now_s: float):
        k = self._kin()
        return M.MAVLink_attitude_message(_boot_ms(now_s), k.roll_rad, k.pitch_rad, k.yaw_rad, *k.rates_frd_rad_s)

    def _attitude_quaternion(self, now_s: float):
        k = self._kin()
        return M.MAVLink_attitude_quaternion_message(
            _boot_ms(now_s), *k.quat_wxyz, *k.rates_frd_rad_s, [0.0, 0.0, 0.0, 0.0]
        )

    def _local_position_ned(self, now_s: float):
        k = self._kin()
        return M.MAVLink_local_position_ned_message(_boot_ms(now_s), *self.local(k.pos_ned_m), *k.vel_ned_m_s)

    def _global_position_int(self, now_s: float):
        k = self._kin()
        ap = self.autopilot
        lat, lon, alt = ap.local_to_global(k.pos_ned_m)
        rel = alt - ap.home[2]
        vn, ve, vd = k.vel_ned_m_s
        hdg = round(math.degrees(k.yaw_rad) % 360.0 * 100.0) % 36000
        return M.MAVLink_global_position_int_message(
            _boot_ms(now_s),
            _deg7(lat),
            _deg7(lon),
            _clamp_int(alt * 1000.0, -(2**31), 2**31 - 1),
            _clamp_int(rel * 1000.0, -(2**31), 2**31 - 1),
            _clamp_int(vn * 100, -32768, 32767),
            _clamp_int(ve * 100, -32768, 32767),
            _clamp_int(vd * 100, -32768, 32767),
            hdg,
        )

    def _vfr_hud(self, now_s: float):
        k = self._kin()
        _lat, _lon, alt = self.autopilot.local_to_global(k.pos_ned_m)
        vn, ve, vd = k.vel_ned_m_s
        gs = math.hypot(vn, ve)
        heading = int(math.degrees(k.yaw_rad) % 360.0) % 360
        throttle = _clamp_int(k.throttle * 100.0, 0, 100)
        return M.MAVLink_vfr_hud_message(gs, gs, heading, throttle, alt, -vd)

    def _position_target_local_ned(self, now_s: float):
        t = self.autopilot.position_target
        if t is None:
            return None
        return M.MAVLink_position_target_local_ned_message(
            _boot_ms(now_s),
            int(t.frame),
            int(t.type_mask),
            *self.local(_nz(t.pos_ned_m)),
            *_nz(t.vel_ned_m_s),
            *_nz(t.acc_ned_m_s2),
            _nz1(t.yaw_rad),
            _nz1(t.yaw_rate_rad_s),
        )

    def _position_target_global_int(self, now_s: float):
        t = self.autopilot.position_target
        if t is None:
            return None
        lat, lon, alt = self.autopilot.local_to_global(_nz(t.pos_ned_m))
        return M.MAVLink_position_target_global_int_message(
            _boot_ms(now_s),
            M.MAV_FRAME_GLOBAL_INT,
            int(t.type_mask),
            _deg7(lat),
            _deg7(lon),
            alt,
            *_nz(t.vel_ned_m_s),
            *_nz(t.acc_ned_m_s2),
            _nz1(t.yaw_rad),
            _nz1(t.yaw_rate_rad_s),
        )

    def _battery_status(self, now_s: float):
        v, a, pct, mah = _battery(self.autopilot)
        cell_mv = _clamp_int(v * 1000.0 / BATTERY_CELLS, 0, 65534)
        voltages = [cell_mv] * BATTERY_CELLS + [65535] * 6
        return M.MAVLink_battery_status_message(
            0,
            M.MAV_BATTERY_FUNCTION_ALL,
            M.MAV_BATTERY_TYPE_LIPO,
            2500,
            voltages,
            _clamp_int(a * 100.0, -1, 32767),
            _clamp_int(mah, -1, 2**31 - 1),
            -1,
            _clamp_int(pct, -1, 100),
            0,
            M.MAV_BATTERY_CHARGE_STATE_OK,
            [0, 0, 0, 0],
            0,
            0,
        )

    def home_position(self, now_s: float):
        lat, lon, alt = self.autopilot.home
        hx, hy, hz = self.local(self.autopilot.home_local_ned_m)  # home in the local frame (PX4, AP >= 4.3)
        return M.MAVLink_home_position_message(
            _deg7(lat),
            _deg7(lon),
            _clamp_int(alt * 1000.0, -(2**31), 2**31 - 1),
            hx,
            hy,
            hz,
            [1.0, 0.0, 0.0, 0.0],
            0.0,
            0.0,
            0.0,
            int(now_s * 1e6),
        )

    def _extended_sys_state(self, now_s: float):
        return M.MAVLink_extended_sys_state_message(M.MAV_VTOL_STATE_UNDEFINED, int(self.autopilot.landed_state))

    def _estimator_status(self, now_s: float):
        ok = self.autopilot.estimate_valid(now_s)
        return M.MAVLink_estimator_status_message(
            int(now_s * 1e6),
            int(self.autopilot.estimator_flags(now_s)),
            0.1,
            0.1 if ok else 1.0,
            0.1 if ok else 1.0,
            0.05,
            0.0,
            0.0,
            0.5 if ok else 99.0,
            0.8 if ok else 99.0,
        )

    def _ekf_status_report(self, now_s: float):
        ok = self.autopilot.estimate_valid(now_s)
        v = 0.05 if ok else 1.0
        return M.MAVLink_ekf_status_report_message(int(self.autopilot.estimator_flags(now_s)), v, v, v, 0.02, 0.0, 0.0)

    def _rc_channels(self, now_s: float):
        rc = getattr(self.autopilot, "rc", None)
        read = rc.channels() if rc is not None else None
        if read is None:
            return None  # no transmitter: nothing (the mock without one sends what it always sent)
        pwm, rssi = read
        raw = [int(v) for v in pwm[:18]] + [65535] * (18 - min(18, len(pwm)))
        return M.MAVLink_rc_channels_message(_boot_ms(now_s), len(pwm), *raw, rssi)

    def _mission_current(self, now_s: float):
        return M.MAVLink_mission_current_message(0, 0, 0, 0)

    def autopilot_version(self, now_s: float):
        w = self.wire
        return M.MAVLink_autopilot_version_message(
            w.capabilities,
            w.sw_version,
            0,
            w.os_sw_version,
            0,
            list(w.custom_version),
            [0] * 8,
            [0] * 8,
            0x26AC,
            0x0011,
            self.uid,
            [0] * 18,
        )


# ------------------------------------------------------------------------------------ field encoding
def _boot_ms(now_s: float) -> int:
    return int(now_s * 1000.0) & 0xFFFFFFFF


def _battery(ap) -> tuple[float, float, float, float]:
    b = ap.battery
    return (float(b.voltage_v), float(b.current_a), float(b.remaining_pct), float(b.consumed_mah))


def _u32(v) -> int:
    return int(v) & 0xFFFFFFFF


def _deg7(deg: float) -> int:
    return _clamp_int(deg * 1e7, -(2**31), 2**31 - 1)


def _clamp_int(v: float, lo: int, hi: int) -> int:
    if not math.isfinite(v):
        return lo if v < 0 else hi
    return max(lo, min(hi, int(round(v))))  # noqa: RUF046 - numpy 1.x round() gives a float


def _nz(v) -> tuple[float, float, float]:
    if v is None:
        return (0.0, 0.0, 0.0)
    return tuple(0.0 if (x is None or not math.isfinite(x)) else float(x) for x in v)  # type: ignore[return-value]  # v is a 3-vector


def _nz1(v) -> float:
    return 0.0 if v is None or not math.isfinite(v) else float(v)
