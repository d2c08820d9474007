"""The mock's automatic flight legs: hold, go-to, takeoff climb, landing descent and return-to-launch.

Owns: the navigation state of one autopilot (hold point and heading, the running takeoff, landing, RTL and
go-to legs) and the position-controller `Target` each of them flies now, stepped at the logic rate. The
numbers that differ between PX4 and ArduCopter (climb ramp, acceptance radius, descent speeds, the RTL
altitudes) come from the personality. Must not: pick modes, arm, or talk MAVLink; it changes no mode itself.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass
from enum import StrEnum
from typing import TYPE_CHECKING

from sitl_mock.autopilot.shared import NAN, fin, nan3
from sitl_mock.control import Target

if TYPE_CHECKING:
    from sitl_mock.autopilot.core import MockAutopilot


class Leg:
    """A reference point moving at constant speed (with accel/decel ramps) towards a goal: smooth auto legs."""

    def __init__(
        self, start: Sequence[float], goal: Sequence[float], speed_m_s: float, acc_m_s2: float, v0_m_s: float = 0.0
    ) -> None:
        self.ref = [float(v) for v in start]
        self.goal = [float(v) for v in goal]
        self.speed_m_s = max(0.05, float(speed_m_s))
        self.acc_m_s2 = max(0.1, float(acc_m_s2))
        self.v = max(0.0, float(v0_m_s))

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
            return (tuple(self.goal), (0.0, 0.0, 0.0))  # type: ignore[return-value]  # goal is a 3-list
        u = (d[0] / dist, d[1] / dist, d[2] / dist)
        self.v = min(self.speed_m_s, self.v + self.acc_m_s2 * dt_s, math.sqrt(2.0 * self.acc_m_s2 * dist))
        step = min(dist, self.v * dt_s)
        self.ref = [r + ui * step for r, ui in zip(self.ref, u)]
        vel = (u[0] * self.v, u[1] * self.v, u[2] * self.v)
        return (tuple(self.ref), vel)  # type: ignore[return-value]  # ref is a 3-list


@dataclass(slots=True)
class Takeoff:
    """A vertical climb to `z_goal` over `xy`; `climbing` is False until the vehicle is armed."""

    xy: tuple[float, float]
    z_goal: float
    yaw: float
    z_ref: float
    vz: float
    speed: float
    climbing: bool


class RtlPhase(StrEnum):
    CLIMB = "climb"
    RETURN = "return"
    DESCEND = "descend"
    LOITER = "loiter"
    LAND = "land"
    DONE = "done"  # started on the ground: nothing to do


@dataclass(frozen=True, slots=True)
class RtlProfile:
    """A personality's RTL altitudes (m above home), hover time before landing and vertical speeds."""

    return_alt_m: float
    final_alt_m: float
    loiter_s: float
    up_m_s: float
    down_m_s: float


@dataclass(slots=True)
class ReturnHome:
    phase: RtlPhase
    ret_z: float = NAN
    final_z: float = NAN
    loiter_s: float = 0.0
    dn: float = 0.0
    leg: Leg | None = None
    yaw: float = NAN
    t: float = 0.0


def stopping_point(st, a_xy: float) -> tuple[float, float, float]:
    """Where the vehicle comes to rest braking at `a_xy` horizontally (3 m/s^2 vertically)."""
    a_z = 3.0
    (n, e, d), (vn, ve, vd) = st.pos_ned_m, st.vel_ned_m_s
    return (n + vn * abs(vn) / (2 * a_xy), e + ve * abs(ve) / (2 * a_xy), d + vd * abs(vd) / (2 * a_z))


class Navigator:
    """The automatic legs of one `MockAutopilot` (reads its home, landed flag and personality)."""

    def __init__(self, ap: MockAutopilot) -> None:
        self.ap = ap
        self.hold_pos: tuple[float, float, float] | None = None
        self.hold_yaw = NAN
        self.takeoff: Takeoff | None = None
        self.land_xy: tuple[float, float] | None = None
        self.rtl: ReturnHome | None = None
        self.goto: Leg | None = None

    @property
    def landing(self) -> bool:
        """A landing descent is running (LAND, or RTL's final phase)."""
        return self.land_xy is not None or (self.rtl is not None and self.rtl.phase == RtlPhase.LAND)

    def reset(self, st, keep_takeoff: bool) -> None:
        """A new mode starts: hold where the vehicle would stop (or where it sits)."""
        if not keep_takeoff:
            self.takeoff = None
        self.land_xy = None
        self.rtl = None
        self.hold_pos = (
            stopping_point(st, self.ap.firmware.auto_accel_xy()) if not self.ap.landed else tuple(st.pos_ned_m)
        )
        self.hold_yaw = st.yaw_rad

    # ------------------------------------------------------------------------------------------ starting
    def start_land(self) -> None:
        self.land_xy = self.hold_pos[:2]  # type: ignore[index]  # reset() set hold_pos when the mode began

    def start_takeoff(self, z_goal: float, yaw: float, st, speed: float) -> None:
        n, e, d = st.pos_ned_m
        self.takeoff = Takeoff(
            xy=(n, e),
            z_goal=z_goal,
            yaw=yaw if fin(yaw) else st.yaw_rad,
            z_ref=d,
            vz=0.0,
            speed=speed,
            climbing=self.ap.armed,
        )

    def start_goto(self, goal, speed_xy: float, yaw: float, st, acc_m_s2: float) -> None:
        self.goto = Leg(st.pos_ned_m, goal, speed_xy, acc_m_s2, v0_m_s=math.hypot(*st.vel_ned_m_s[:2]))
        self.hold_pos = tuple(goal)
        if fin(yaw):
            self.hold_yaw = yaw

    def start_rtl(self, st) -> None:
        hn, he, hd = self.ap.home_local
        n, e, d = st.pos_ned_m
        dist = math.hypot(n - hn, e - he)
        alt_now = hd - d
        prof = self.ap.firmware.rtl_profile(dist, alt_now)
        if self.ap.landed:
            self.rtl = ReturnHome(RtlPhase.DONE)
            return
        ret_alt = prof.return_alt_m
        self.rtl = ReturnHome(
            RtlPhase.CLIMB,
            ret_z=hd - ret_alt,
            final_z=hd - prof.final_alt_m,
            loiter_s=prof.loiter_s,
            dn=prof.down_m_s,
            leg=Leg(st.pos_ned_m, (n, e, hd - ret_alt), prof.up_m_s, 1.5, v0_m_s=max(0.0, -st.vel_ned_m_s[2])),
            yaw=st.yaw_rad,
            t=0.0,
        )
        self.ap.event(f"RTL: return altitude {ret_alt:.1f} m, {dist:.1f} m from home")

    # ------------------------------------------------------------------------------------------- targets
    def hold_target(self, dt: float) -> Target | None:
        if self.goto is not None:
            pos, vel = self.goto.step(dt)
            if self.goto.done:
                self.goto = None
            return Target(pos, vel, nan3(), self.hold_yaw, NAN)
        if self.ap.landed:
            return None  # sticks centred / hold on the ground: stay at idle
        return Target(self.hold_pos, nan3(), nan3(), self.hold_yaw, NAN)  # type: ignore[arg-type]  # reset() set hold_pos when the mode began

    def takeoff_target(self, dt: float, st) -> Target:
        to = self.takeoff
        assert to is not None
        if not to.climbing:
            to.climbing = True
            to.z_ref = st.pos_ned_m[2]
        ramp_t = self.ap.firmware.takeoff_ramp_s()
        speed = to.speed
        acc = speed / ramp_t if ramp_t > 0 else 100.0
        err = to.z_goal - to.z_ref  # negative = climb
        direction = -1.0 if err < 0 else 1.0
        v = min(speed, abs(to.vz) + acc * dt, math.sqrt(2.0 * 1.0 * abs(err)))
        step = min(abs(err), v * dt)
        to.z_ref += direction * step
        to.vz = direction * v if abs(err) > 1e-3 else 0.0
        return Target((to.xy[0], to.xy[1], to.z_ref), (NAN, NAN, to.vz), nan3(), to.yaw, NAN)

    def takeoff_done(self, st) -> bool:
        to = self.takeoff
        assert to is not None
        acc_rad = self.ap.firmware.takeoff_acceptance_m()
        return abs(to.z_ref - to.z_goal) < 1e-3 and abs(st.pos_ned_m[2] - to.z_goal) < acc_rad

    def finish_takeoff(self, st) -> Takeoff | None:
        """End the running takeoff if it is done and return it (the personality then holds at its goal), else None."""
        if not self.takeoff_done(st):
            return None
        to, self.takeoff = self.takeoff, None
        return to

    def hold_at(self, to: Takeoff) -> None:
        """Hold at a finished takeoff's goal, facing its heading."""
        self.hold_pos = (to.xy[0], to.xy[1], to.z_goal)
        self.hold_yaw = to.yaw

    def land_target(self, st) -> Target | None:
        ap = self.ap
        xy = self.land_xy if self.land_xy is not None else ap.home_local[:2]
        if ap.landed and ap.took_off:
            return None  # touched down: idle until the auto-disarm
        h = ap.home_local[2] - st.pos_ned_m[2]
        vz = ap.firmware.land_descent_speed(h)
        return Target((xy[0], xy[1], NAN), (NAN, NAN, vz), nan3(), self.hold_yaw, NAN)

    def rtl_target(self, now_s: float, dt: float, st) -> Target | None:
        r = self.rtl
        assert r is not None
        hn, he, _hd = self.ap.home_local
        phase = r.phase
        if phase == RtlPhase.DONE:
            if self.ap.landed:
                return None
            return Target(self.hold_pos, nan3(), nan3(), self.hold_yaw, NAN)  # type: ignore[arg-type]  # reset() set hold_pos when the mode began
        if phase in (RtlPhase.CLIMB, RtlPhase.RETURN, RtlPhase.DESCEND):
            leg = r.leg
            assert leg is not None
            pos, vel = leg.step(dt)
            yaw = r.yaw
            if phase == RtlPhase.RETURN:
                dn_, de_ = hn - st.pos_ned_m[0], he - st.pos_ned_m[1]
                if math.hypot(dn_, de_) > 2.0:
                    yaw = r.yaw = math.atan2(de_, dn_)  # both autopilots face the way home by default
            tgt = Target(pos, vel, nan3(), yaw, NAN)
            if leg.done and math.dist(st.pos_ned_m, leg.goal) < 1.0:
                if phase == RtlPhase.CLIMB:
                    r.phase = RtlPhase.RETURN
                    r.leg = Leg(leg.goal, (hn, he, r.ret_z), self.ap.cruise_xy(), self.ap.firmware.auto_accel_xy())
                elif phase == RtlPhase.RETURN:
                    if r.final_z > r.ret_z + 0.1:
                        r.phase = RtlPhase.DESCEND
                        r.leg = Leg(leg.goal, (hn, he, r.final_z), r.dn, 1.0)
                    else:
                        r.phase = RtlPhase.LOITER
                        r.t = now_s
                else:
                    r.phase = RtlPhase.LOITER
                    r.t = now_s
            return tgt
        if phase == RtlPhase.LOITER:
            goal = (hn, he, r.final_z if r.final_z > r.ret_z else r.ret_z)
            if now_s - r.t >= r.loiter_s and self.ap.firmware.rtl_lands_after_loiter():
                r.phase = RtlPhase.LAND
                self.hold_yaw = r.yaw
            return Target(goal, (0.0, 0.0, 0.0), nan3(), r.yaw, NAN)
        return self.land_target(st)
