"""The safety envelope every setpoint passes through before it leaves the GCS (pure, no I/O).

Owns: geofence (cylinder or box around home, with a braking margin that slows outward motion before the
fence and pushes back inside it), altitude ceiling/floor (the floor lifted while `landing`: the GCS descent),
horizontal/vertical speed limits, how far a position setpoint may lead the vehicle, and the e-stop.
Whatever the BCI or a controller asks, the output obeys these limits; each clamp is counted by kind.
Frames: the flight frame (local NED, metres, origin = the take-off point, i.e. home; `VehicleSession.origin_ned_m`
maps it to the autopilot's local frame). Altitudes are metres above home (alt = -down).
"""

from __future__ import annotations

import dataclasses
import logging
import math
from collections import Counter
from dataclasses import dataclass

from gcs.core.types import Setpoint, SetpointFrame, VehicleState

log = logging.getLogger(__name__)

AUTOPILOT_FENCE_ACTIONS = ("warn", "hold", "rtl", "land", "terminate")


@dataclass(frozen=True, slots=True)
class SafetyConfig:
    fence: str = "cylinder"  # "cylinder" | "box" | "none"
    fence_radius_m: float = 300.0  # cylinder radius around home
    fence_north_m: tuple[float, float] = (-100.0, 300.0)  # box extent around home
    fence_east_m: tuple[float, float] = (-100.0, 200.0)
    fence_margin_m: float = 5.0  # braking starts this far inside the fence
    brake_decel_m_s2: float = 2.0  # deceleration assumed when braking before the fence
    max_alt_m: float = 30.0  # ceiling above home
    min_alt_m: float = 1.0  # floor above home while airborne (lifted only for the GCS descent: `landing`)
    max_speed_xy_m_s: float = 8.0
    max_speed_up_m_s: float = 2.5
    max_speed_down_m_s: float = 1.5
    return_gain_1_s: float = 0.5  # inward speed per metre beyond the braking line
    # A position setpoint is flown by the autopilot's own position loop (P about 1 /s on PX4 and ArduPilot) at
    # up to its cruise speed (PX4 MPC_XY_VEL_MAX 12 m/s, ArduCopter WPNAV_SPEED 10 m/s), whatever our speed
    # limits say: so a position may lead the vehicle by at most the speed limit times this many seconds.
    max_lead_s: float = 1.0
    # The autopilot's own geofence (gcs.flight.autopilot_fence): this fence enlarged by the margin, uploaded
    # with the mission protocol, and the ceiling + margin by parameters; the action is the autopilot's on a
    # breach (warn | hold | rtl | land | terminate; ArduPilot has no terminate: hold is its brake).
    autopilot_fence_margin_m: float = 10.0
    autopilot_fence_action: str = "rtl"

    def __post_init__(self) -> None:
        if self.fence not in ("cylinder", "box", "none"):
            raise ValueError(f"fence must be cylinder, box or none, got {self.fence!r}")
        if self.autopilot_fence_action not in AUTOPILOT_FENCE_ACTIONS:
            raise ValueError(
                f"autopilot_fence_action must be one of {', '.join(AUTOPILOT_FENCE_ACTIONS)}, "
                f"got {self.autopilot_fence_action!r}"
            )
        for name in (
            "fence_radius_m",
            "fence_margin_m",
            "brake_decel_m_s2",
            "max_speed_xy_m_s",
            "max_speed_up_m_s",
            "max_speed_down_m_s",
            "return_gain_1_s",
            "max_lead_s",
            "autopilot_fence_margin_m",
        ):
            value = getattr(self, name)
            if not (math.isfinite(value) and value > 0):
                raise ValueError(f"{name} must be a positive number, got {value!r}")
        if not self.min_alt_m < self.max_alt_m:
            raise ValueError(f"min_alt_m ({self.min_alt_m}) must be below max_alt_m ({self.max_alt_m})")
        for name in ("fence_north_m", "fence_east_m"):
            lo, hi = getattr(self, name)
            if not hi - lo > 2 * self.fence_margin_m:
                raise ValueError(f"{name} {lo, hi} is narrower than twice the margin")


def _brake_limit(dist_to_line_m: float, cfg: SafetyConfig) -> float:
    """Largest allowed speed towards a boundary that lies `dist_to_line_m` beyond the braking line.

    Positive distance: still inside; the speed must allow stopping at the line. Negative: past the line;
    the result is negative, i.e. the vehicle is pushed back inside.
    """
    if dist_to_line_m >= 0:
        return math.sqrt(2.0 * cfg.brake_decel_m_s2 * dist_to_line_m)
    return cfg.return_gain_1_s * dist_to_line_m


class SafetyEnvelope:
    """Clamp setpoints to the envelope; `clamps` counts every clamp by kind."""

    def __init__(self, config: SafetyConfig | None = None) -> None:
        self.config = config or SafetyConfig()
        self.clamps: Counter[str] = Counter()
        self.estop: str | None = None  # None | "hold" | "land"
        # the GCS-controlled descent (gcs.flight.landing, when LAND and the land mode both failed): no altitude
        # floor, so setpoints may take the vehicle to the ground; everything else still applies
        self.landing = False

    @property
    def total_clamps(self) -> int:
        return sum(self.clamps.values())

    @property
    def fence_clamps(self) -> int:
        return sum(v for k, v in self.clamps.items() if k.startswith("fence"))

    def engage_estop(self, action: str = "hold") -> None:
        if action not in ("hold", "land"):
            raise ValueError(f"e-stop action must be hold or land, got {action!r}")
        self.estop = action
        log.warning("E-STOP engaged: %s", action)

    def fence_margin_m(self, pos_ned_m: tuple[float, float, float]) -> float:
        """Horizontal distance from `pos` to the fence (negative outside); inf without a fence."""
        c = self.config
        n, e, _ = pos_ned_m
        if c.fence == "cylinder":
            return c.fence_radius_m - math.hypot(n, e)
        if c.fence == "box":
            return min(n - c.fence_north_m[0], c.fence_north_m[1] - n, e - c.fence_east_m[0], c.fence_east_m[1] - e)
        return math.inf

    def _count(self, kind: str) -> None:
        if self.clamps[kind] == 0:
            log.warning("safety clamp: %s (further clamps of this kind are counted, not logged)", kind)
        self.clamps[kind] += 1

    def hold_setpoint(self, t_s: float, state: VehicleState) -> Setpoint:
        """Hold at the current position (clamped inside the envelope), heading kept."""
        return self.apply(
            Setpoint(t_s=t_s, pos_ned_m=state.pos_ned_m, vel_ned_m_s=(0.0, 0.0, 0.0), yaw_rad=state.yaw_rad),
            state,
            count=False,
        )

    def apply(self, sp: Setpoint, state: VehicleState, count: bool = True) -> Setpoint:
        """The setpoint the envelope allows, given where the vehicle is now."""
        note = self._count if count else (lambda kind: None)
        if self.estop is not None:
            note("estop")
            sp = Setpoint(t_s=sp.t_s, pos_ned_m=state.pos_ned_m, vel_ned_m_s=(0.0, 0.0, 0.0), yaw_rad=state.yaw_rad)
        pos = sp.pos_ned_m
        vel = sp.vel_ned_m_s
        acc = sp.acc_ned_m_s2
        if vel is not None and sp.frame == SetpointFrame.BODY_NED:
            if math.isfinite(state.yaw_rad):
                # rotate body (heading) velocity into NED once, here, so the limits are frame-free
                cy, sy = math.cos(state.yaw_rad), math.sin(state.yaw_rad)
                vel = (cy * vel[0] - sy * vel[1], sy * vel[0] + cy * vel[1], vel[2])
            else:  # no heading to rotate by: stop rather than guess
                note("heading_nonfinite")
                vel = (0.0, 0.0, 0.0)
        if pos is not None:
            pos = self._clamp_position(self._clamp_lead(pos, state.pos_ned_m, note), note)
        if vel is not None:
            vel, braked = self._clamp_velocity(vel, state.pos_ned_m, note)
            if braked and acc is not None:
                acc = None  # feed-forward acceleration would fight the brake
        if acc is not None and not all(math.isfinite(a) for a in acc):
            acc = None
        if vel is not None and not all(math.isfinite(v) for v in vel):
            note("velocity_nonfinite")  # overflow in the limits (a vehicle reported at ~1e38 m): stop instead
            vel = (0.0, 0.0, 0.0)
        yaw = sp.yaw_rad
        if yaw is not None and not math.isfinite(yaw):
            note("yaw_nonfinite")
            yaw = state.yaw_rad
        rate = sp.yaw_rate_rad_s
        if rate is not None and not math.isfinite(rate):
            note("yaw_rate_nonfinite")
            rate = 0.0
        if yaw is None and rate is None:
            yaw = state.yaw_rad  # always an explicit yaw: never leave the autopilot to auto-yaw
        if yaw is not None and not math.isfinite(yaw):  # the vehicle's own heading is unknown: keep it turning at 0
            yaw = None
            rate = 0.0 if rate is None else rate
        return dataclasses.replace(
            sp,
            pos_ned_m=pos,
            vel_ned_m_s=vel,
            acc_ned_m_s2=acc,
            yaw_rad=yaw,
            yaw_rate_rad_s=rate,
            frame=SetpointFrame.LOCAL_NED,
        )

    def _clamp_position(self, pos, note):
        c = self.config
        n, e, d = (x if math.isfinite(x) else 0.0 for x in pos)
        if not all(math.isfinite(x) for x in pos):
            note("position_nonfinite")
        inner = c.fence_margin_m
        if c.fence == "cylinder":
            r = math.hypot(n, e)
            limit = c.fence_radius_m - inner
            if r > limit:
                note("fence_position")
                k = limit / r
                n, e = n * k, e * k
        elif c.fence == "box":
            n2 = min(max(n, c.fence_north_m[0] + inner), c.fence_north_m[1] - inner)
            e2 = min(max(e, c.fence_east_m[0] + inner), c.fence_east_m[1] - inner)
            if (n2, e2) != (n, e):
                note("fence_position")
                n, e = n2, e2
        alt = -d
        if alt > c.max_alt_m:
            note("max_altitude")
            alt = c.max_alt_m
        elif alt < c.min_alt_m and not self.landing:
            note("min_altitude")
            alt = c.min_alt_m
        return (n, e, -alt)

    def _clamp_lead(self, pos, vehicle, note):
        """Pull a position setpoint towards the vehicle so it leads by at most speed limit x max_lead_s (a far
        jump would otherwise be flown at the autopilot's cruise speed). The fence and altitude clamps come
        after it and always win; they are nearest-point projections onto convex sets, so with the vehicle
        inside the envelope they keep the lead bound too."""
        c = self.config
        if not all(math.isfinite(x) for x in vehicle):
            return pos
        dn, de, dd = pos[0] - vehicle[0], pos[1] - vehicle[1], pos[2] - vehicle[2]
        h = math.hypot(dn, de)
        h_max = c.max_speed_xy_m_s * c.max_lead_s
        clamped = False
        if h > h_max:
            k = h_max / h
            dn, de = dn * k, de * k
            clamped = True
        d_max = (c.max_speed_down_m_s if dd > 0 else c.max_speed_up_m_s) * c.max_lead_s
        if abs(dd) > d_max:
            dd = math.copysign(d_max, dd)
            clamped = True
        if not clamped:
            return pos
        note("position_lead")
        return (vehicle[0] + dn, vehicle[1] + de, vehicle[2] + dd)

    def _clamp_velocity(self, vel, pos, note):
        c = self.config
        vn, ve, vd = vel
        if not all(math.isfinite(x) for x in vel):
            note("velocity_nonfinite")
            vn, ve, vd = (x if math.isfinite(x) else 0.0 for x in vel)
        braked = False
        sxy = math.hypot(vn, ve)
        if sxy > c.max_speed_xy_m_s:
            note("speed_xy")
            k = c.max_speed_xy_m_s / sxy
            vn, ve = vn * k, ve * k
        if -vd > c.max_speed_up_m_s:
            note("speed_up")
            vd = -c.max_speed_up_m_s
        elif vd > c.max_speed_down_m_s:
            note("speed_down")
            vd = c.max_speed_down_m_s
        n, e, d = pos
        # horizontal fence: limit the outward component of velocity near the fence
        if c.fence == "cylinder":
            r = math.hypot(n, e)
            if r > 1e-6:
                un, ue = n / r, e / r
                v_out = vn * un + ve * ue
                vmax = _brake_limit(c.fence_radius_m - c.fence_margin_m - r, c)
                if v_out > vmax:
                    note("fence_brake")
                    braked = True
                    vn, ve = vn + (vmax - v_out) * un, ve + (vmax - v_out) * ue
        elif c.fence == "box":
            for axis, (lo, hi) in ((0, c.fence_north_m), (1, c.fence_east_m)):
                p = (n, e)[axis]
                v = (vn, ve)[axis]
                vmax = _brake_limit(hi - c.fence_margin_m - p, c)
                vmin = -_brake_limit(p - (lo + c.fence_margin_m), c)
                v2 = min(max(v, vmin), vmax) if vmin <= vmax else 0.5 * (vmin + vmax)
                if v2 != v:
                    note("fence_brake")
                    braked = True
                    if axis == 0:
                        vn = v2
                    else:
                        ve = v2
        # vertical envelope: brake before the ceiling and the floor
        alt = -d
        v_up = -vd
        up_max = _brake_limit(c.max_alt_m - alt, c)
        down_max = math.inf if self.landing else _brake_limit(alt - c.min_alt_m, c)
        if v_up > up_max:
            note("ceiling_brake")
            braked = True
            v_up = up_max
        elif -v_up > down_max:
            note("floor_brake")
            braked = True
            v_up = -down_max
        # the brake may push back inward faster than the speed limits: re-apply them
        sxy = math.hypot(vn, ve)
        if sxy > c.max_speed_xy_m_s:
            k = c.max_speed_xy_m_s / sxy
            vn, ve = vn * k, ve * k
        v_up = min(max(v_up, -c.max_speed_down_m_s), c.max_speed_up_m_s)
        return (float(vn), float(ve), float(-v_up)), braked
