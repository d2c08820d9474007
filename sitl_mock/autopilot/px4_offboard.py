"""PX4's offboard control as the mock imitates it: local setpoints in, the offboard setpoint flown.

Owns: the last accepted offboard setpoint and the stream's proof of life (COM_OF_LOSS_T), mavlink_receiver's
checks of a setpoint (frames, force, non-finite values, BODY_NED rotation), the offboard-signal test that
arming and mode switching use, the offboard-loss failsafe (COM_OBL_RC_ACT, the no-RC fallback), and
TakeoffHandling (the climb from the ground before horizontal setpoints are tracked). Must not: change modes
other than through `ap.set_mode_now` / `ap.failsafes`, or talk MAVLink.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass
from typing import TYPE_CHECKING, cast

from pymavlink.dialects.v20 import ardupilotmega as M

from sitl_mock.autopilot.px4_modes import HUMAN, Px4Mode
from sitl_mock.autopilot.shared import (
    AXIS_BITS,
    FORCE,
    NAN,
    SEV_CRITICAL,
    SEV_INFO,
    YAW,
    YAW_RATE,
    ExternalSetpoint,
    FailsafeReason,
    SetpointKind,
    Vec3,
)
from sitl_mock.control import Target

if TYPE_CHECKING:
    from sitl_mock.autopilot.core import MockAutopilot

_P = Px4Mode
GLOBAL_FRAMES = frozenset(
    {M.MAV_FRAME_GLOBAL_INT, M.MAV_FRAME_GLOBAL_RELATIVE_ALT_INT, M.MAV_FRAME_GLOBAL_TERRAIN_ALT_INT}
)
LIFTOFF_TIMEOUT_S = 30.0


@dataclass(frozen=True, slots=True)
class _Liftoff:
    """The climb from the ground in OFFBOARD, before horizontal setpoints are tracked."""

    xy: tuple[float, float]
    t0: float
    yaw: float


class Px4Offboard:
    """The offboard state of one PX4-personality autopilot."""

    def __init__(self, ap: MockAutopilot, min_stream_s: float, no_rc_fallback: Px4Mode) -> None:
        self.ap = ap
        self.min_stream_s = min_stream_s
        self.no_rc_fallback = no_rc_fallback
        self.setpoint: ExternalSetpoint | None = None  # last accepted offboard setpoint
        self.first_s = -math.inf  # start of the current continuous setpoint stream
        self.last_s = -math.inf  # proof of life
        self.liftoff: _Liftoff | None = None

    def _p(self, name: str) -> float:
        return self.ap.params.get(name)

    def signal(self, now_s: float, for_switch: bool = False) -> bool:
        """Setpoints are fresh (`for_switch`: and have streamed for `min_stream_s`)."""
        fresh = now_s - self.last_s <= self._p("COM_OF_LOSS_T") and self.setpoint is not None
        if not for_switch:
            return fresh
        return fresh and (now_s - self.first_s >= self.min_stream_s)

    def check_loss(self, now_s: float) -> None:
        ap, fs = self.ap, self.ap.failsafes
        signal = self.signal(now_s)
        if fs.reason == FailsafeReason.OFFBOARD and fs.clears_on_signal and signal:
            ap.text(SEV_INFO, "Offboard signal regained")
            fs.clear("setpoints back")
            ap.set_mode_now(ap.user_mode, now_s, "offboard signal regained")
            return
        if ap.user_mode != _P.OFFBOARD or fs.reason is not None or signal:
            return
        act = int(self._p("COM_OBL_RC_ACT"))
        # Failsafe::checkModeFallback: immediate (cannot be deferred) and cleared as soon as the signal is
        # back. Position/Altitude/Stabilized (0-2) need RC, which the mock has not: `no_rc_fallback`.
        fallback = self.no_rc_fallback
        mode = {0: fallback, 1: fallback, 2: fallback, 3: _P.AUTO_RTL, 4: _P.AUTO_LAND, 5: _P.AUTO_LOITER}.get(act)
        human = {6: "Termination", 7: "Disarm"}.get(act) or HUMAN[mode or _P.AUTO_LOITER]
        ap.text(SEV_CRITICAL, f"Offboard lost, switching to {human}")
        ap.text(SEV_CRITICAL, "Failsafe activated: no offboard signal")
        fs.enter(
            FailsafeReason.OFFBOARD,
            mode,
            now_s,
            clears_on_signal=act not in (6, 7),
            terminate=act == 6,
            disarm=act == 7,
        )

    # ----------------------------------------------------------------------------------- setpoints in
    def accept(self, mask: int, frame: int, pos, vel, acc, yaw: float, yaw_rate: float, now_s: float) -> bool:
        """SET_POSITION_TARGET_LOCAL_NED (any mode: PX4 keeps the latest for OFFBOARD); False = rejected."""
        ap = self.ap
        if frame not in (M.MAV_FRAME_LOCAL_NED, M.MAV_FRAME_BODY_NED):
            ap.text(SEV_CRITICAL, f"SET_POSITION_TARGET_LOCAL_NED coordinate frame {frame} unsupported")
            return False
        if mask & FORCE:
            ap.text(SEV_CRITICAL, "SET_POSITION_TARGET_LOCAL_NED force setpoint not supported")
            return False
        vals = [[NAN if mask & b else float(v) for v, b in zip(vec, bs)] for vec, bs in zip((pos, vel, acc), AXIS_BITS)]
        yaw_v = NAN if mask & YAW else float(yaw)
        yaw_rate_v = NAN if mask & YAW_RATE else float(yaw_rate)
        if (
            any(v in (math.inf, -math.inf) for vec in vals for v in vec)
            or yaw_v in (math.inf, -math.inf)
            or yaw_rate_v in (math.inf, -math.inf)
        ):
            return self.invalid("SET_POSITION_TARGET_LOCAL_NED")
        p, v, a = vals
        if frame == M.MAV_FRAME_BODY_NED:
            st = ap.state()
            p = [NAN, NAN, NAN]  # PX4 discards positions in BODY_NED
            cy, sy = math.cos(st.yaw_rad), math.sin(st.yaw_rad)
            if not (math.isnan(v[0]) and math.isnan(v[1])):
                vx, vy = (0.0 if math.isnan(v[0]) else v[0]), (0.0 if math.isnan(v[1]) else v[1])
                v = [cy * vx - sy * vy, sy * vx + cy * vy, v[2]]
            if not all(math.isnan(x) for x in a):
                a = list(_rotate_body_to_ned(st.quat_wxyz, [0.0 if math.isnan(x) else x for x in a]))
        if all(math.isnan(x) for x in p + v + a):
            return self.invalid("SET_POSITION_TARGET_LOCAL_NED")
        if now_s - self.last_s > self._p("COM_OF_LOSS_T"):
            self.first_s = now_s
        self.last_s = now_s
        self.setpoint = ExternalSetpoint(
            SetpointKind.PX4,
            cast(Vec3, tuple(p)),  # p, v and a are 3-vectors (unpacked from vals, or built above)
            cast(Vec3, tuple(v)),
            cast(Vec3, tuple(a)),
            yaw_v,
            yaw_rate_v,
            now_s,
        )
        return True

    def accepts_global_frame(self, frame: int) -> bool:
        if frame in GLOBAL_FRAMES:
            return True
        self.ap.text(SEV_CRITICAL, f"SET_POSITION_TARGET_GLOBAL_INT invalid coordinate frame {frame}")
        return False

    def invalid(self, what: str) -> bool:
        self.ap.text(SEV_CRITICAL, f"{what} invalid")
        return False

    # -------------------------------------------------------------------------------------- flying
    def target(self, now_s: float, st, dt: float) -> Target | None:
        sp = self.setpoint
        if sp is None:
            return self.ap.nav.hold_target(dt)
        pos, vel, acc = sp.pos, sp.vel, sp.acc
        assert pos is not None
        if self.ap.landed and self.liftoff is None:
            # PX4 TakeoffHandling: on the ground the vehicle waits at idle for a climb demand.
            want = (
                (not math.isnan(pos[2]) and pos[2] < st.pos_ned_m[2] - 0.2)
                or (not math.isnan(vel[2]) and vel[2] < -0.3)
                or (not math.isnan(acc[2]) and acc[2] < -1.0)
            )
            if not want:
                return None
            self.liftoff = _Liftoff(tuple(st.pos_ned_m[:2]), now_s, st.yaw_rad)
        lo = self.liftoff
        if lo is not None:
            # Horizontal setpoints are not tracked until the takeoff climb has ended (observed on PX4 SITL).
            ramp_t = self._p("MPC_TKO_RAMP_T")
            if not math.isnan(pos[2]):
                climb_done = abs(st.pos_ned_m[2] - pos[2]) < self._p("NAV_MC_ALT_RAD")
            else:
                climb_done = now_s - lo.t0 >= ramp_t
            if climb_done or now_s - lo.t0 > LIFTOFF_TIMEOUT_S:
                self.liftoff = None
            else:
                return Target((lo.xy[0], lo.xy[1], pos[2]), (NAN, NAN, vel[2]), (NAN, NAN, acc[2]), lo.yaw, NAN)
        return Target(pos, vel, acc, sp.yaw, sp.yaw_rate)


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
