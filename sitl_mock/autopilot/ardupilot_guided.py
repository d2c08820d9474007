"""ArduCopter's GUIDED mode as the mock imitates it: position/velocity/acceleration targets in, the target flown.

Owns: the GUIDED target, ModeGuided's sub-modes (pos, posvel, vel, acc) and what a SET_POSITION_TARGET
selects, the stop on a bad target, GUID_TIMEOUT's stop for velocity / acceleration targets, auto-yaw
(face the target or the direction of travel), and CONDITION_YAW. Must not: change modes or talk MAVLink.
"""

from __future__ import annotations

import math
from typing import TYPE_CHECKING

from pymavlink.dialects.v20 import ardupilotmega as M

from gcs.core.angles import wrap_pi
from sitl_mock.autopilot.ardupilot_modes import ArduMode
from sitl_mock.autopilot.navigation import stopping_point
from sitl_mock.autopilot.shared import (
    ACC_IGNORE,
    ACCEPTED,
    FAILED,
    FORCE,
    NAN,
    POS_IGNORE,
    VEL_IGNORE,
    YAW,
    YAW_RATE,
    ExternalSetpoint,
    SetpointKind,
    fin,
    nan3,
)
from sitl_mock.control import Target

if TYPE_CHECKING:
    from sitl_mock.autopilot.core import MockAutopilot

_LOCAL_FRAMES = (M.MAV_FRAME_LOCAL_NED, M.MAV_FRAME_LOCAL_OFFSET_NED, M.MAV_FRAME_BODY_NED, M.MAV_FRAME_BODY_OFFSET_NED)


class ArduGuided:
    """The GUIDED target of one ArduCopter-personality autopilot."""

    def __init__(self, ap: MockAutopilot) -> None:
        self.ap = ap
        self.setpoint: ExternalSetpoint | None = None

    def hold(self, pos: tuple[float, float, float], yaw: float, now_s: float) -> None:
        """A position target (a reposition, the end of a takeoff, a stop)."""
        self.setpoint = ExternalSetpoint(SetpointKind.POS, pos, (0.0, 0.0, 0.0), (0.0, 0.0, 0.0), yaw, NAN, now_s)

    def accept(self, mask: int, frame: int, pos, vel, acc, yaw: float, yaw_rate: float, now_s: float) -> bool:
        """SET_POSITION_TARGET_LOCAL_NED (or a converted GLOBAL_INT one); False = rejected/ignored."""
        ap = self.ap
        if ap.mode != ArduMode.GUIDED:
            return False  # ArduCopter ignores targets outside GUIDED
        if frame not in _LOCAL_FRAMES:
            self._stop(now_s)
            return False
        pos_ignore = (mask & POS_IGNORE) == POS_IGNORE
        vel_ignore = (mask & VEL_IGNORE) == VEL_IGNORE
        acc_ignore = (mask & ACC_IGNORE) == ACC_IGNORE
        if mask & FORCE and not acc_ignore:
            self._stop(now_s)
            return False
        used = ([] if pos_ignore else list(pos)) + ([] if vel_ignore else list(vel)) + ([] if acc_ignore else list(acc))
        if any(not fin(float(v)) for v in used):
            self._stop(now_s)  # non-finite input: stop (hold position)
            return False
        st = ap.state()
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
        yaw_v = NAN if (mask & YAW or not fin(float(yaw))) else float(yaw)
        if body and fin(yaw_v):
            yaw_v = wrap_pi(st.yaw_rad + yaw_v)
        yaw_rate_v = NAN if (mask & YAW_RATE or not fin(float(yaw_rate))) else float(yaw_rate)
        if p is not None and v is not None:
            kind = SetpointKind.POSVEL
        elif p is None and v is not None:
            kind = SetpointKind.VEL
        elif p is None and v is None and a is not None:
            kind = SetpointKind.ACC
        elif p is not None and v is None and a is None:
            kind = SetpointKind.POS
        else:
            self._stop(now_s)
            return False
        self.setpoint = ExternalSetpoint(kind, p, v or (0.0, 0.0, 0.0), a or (0.0, 0.0, 0.0), yaw_v, yaw_rate_v, now_s)
        if ap.nav.takeoff is not None:
            ap.nav.takeoff = None  # a new GUIDED target replaces the takeoff (submode change)
            ap.event("GUIDED target received during takeoff: takeoff abandoned")
        return True

    def _stop(self, now_s: float) -> None:
        """`mode_guided.init(true)`: stop at the stopping point and hold."""
        self.hold(stopping_point(self.ap.state(), self.ap.firmware.auto_accel_xy()), NAN, now_s)

    def target(self, now_s: float, st, dt: float) -> Target | None:
        """What GUIDED flies now (the target, or the stop after GUID_TIMEOUT, with auto-yaw)."""
        sp = self.setpoint
        if sp is None:
            return self.ap.nav.hold_target(dt)
        timeout = self.ap.params.get("GUID_TIMEOUT")
        kind = sp.kind
        expired = now_s - sp.t > timeout
        if kind in (SetpointKind.VEL, SetpointKind.ACC) and expired:
            # GUID_TIMEOUT: velocity/acceleration targets expire -> stop and hold the stopping point.
            self.setpoint = ExternalSetpoint(
                SetpointKind.POS,
                stopping_point(st, self.ap.firmware.auto_accel_xy()),
                (0.0, 0.0, 0.0),
                (0.0, 0.0, 0.0),
                NAN,
                NAN,
                now_s,
                expired=True,
            )
            self.ap.event(f"GUIDED {kind} target expired after {timeout:.1f} s: stopping")
            sp = self.setpoint
            kind = SetpointKind.POS
        yaw_rate = sp.yaw_rate if not expired else NAN
        yaw = sp.yaw
        if kind == SetpointKind.POS:
            pos, vel, acc = sp.pos, nan3(), nan3()
            assert pos is not None
            if math.isnan(yaw) and math.isnan(yaw_rate):
                d = math.hypot(pos[0] - st.pos_ned_m[0], pos[1] - st.pos_ned_m[1])
                if d > 2.0 and not sp.expired:
                    yaw = math.atan2(pos[1] - st.pos_ned_m[1], pos[0] - st.pos_ned_m[0])  # auto-yaw: face target
                    sp.auto_yaw = yaw
                else:
                    yaw = sp.auto_yaw
        elif kind == SetpointKind.POSVEL:
            pos = sp.pos
            vel = sp.vel if not expired else (0.0, 0.0, 0.0)
            acc = sp.acc if not expired else nan3()
        elif kind == SetpointKind.VEL:
            pos, vel, acc = nan3(), sp.vel, sp.acc
        else:
            pos, vel, acc = nan3(), nan3(), sp.acc
        if kind in (SetpointKind.VEL, SetpointKind.POSVEL) and math.isnan(yaw) and math.isnan(yaw_rate) and not expired:
            v = sp.vel
            if math.hypot(v[0], v[1]) > 0.5:
                yaw = math.atan2(v[1], v[0])  # ArduCopter auto-yaw faces the direction of travel
        return Target(tuple(pos), tuple(vel), tuple(acc), yaw, yaw_rate)  # type: ignore[arg-type]  # 3-tuples (a POS setpoint has a pos)

    def condition_yaw(self, frame: int | None, p: tuple[float, ...], now_s: float) -> int:
        """MAV_CMD_CONDITION_YAW: GUIDED only (the heading is held and the target's yaw replaced)."""
        angle_deg, _rate_deg_s, direction, relative = p[:4]
        ap = self.ap
        if not fin(angle_deg) or ap.mode != ArduMode.GUIDED:
            return FAILED
        st = ap.state()
        yaw = math.radians(angle_deg)
        if fin(relative) and relative > 0:
            yaw = st.yaw_rad + (yaw if not (fin(direction) and direction < 0) else -yaw)
        ap.nav.hold_yaw = wrap_pi(yaw)
        if self.setpoint is not None:
            self.setpoint.yaw = ap.nav.hold_yaw
        return ACCEPTED
