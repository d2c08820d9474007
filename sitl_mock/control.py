"""The mock's flight-control cascade, shaped like PX4's multicopter stack (no physics, no I/O, no clock).

Owns the setpoint type (`Target`, PX4's NaN = "not set" convention), the limits and gains, and
`Controller`: position -> velocity -> acceleration/tilt (outer loop, run at `outer_hz`, ~50 Hz like PX4's
mc_pos_control) and attitude -> body rates -> mixer -> normalised motor commands (inner loop, every physics
step, like mc_att_control + mc_rate_control). Time only enters as the `dt_s` given at construction; the
outer loop reads the position/velocity it is handed (the simulator passes its `Estimator`'s output, not the
truth), the inner loop the attitude and rates.

Like PX4's PositionControl: P on position, PID on velocity (D on the low-passed derivative of the estimated
velocity, MPC_VELD_LP), default gains = PX4's defaults, and NO model-based drag compensation: the velocity
integrator takes up drag and wind, so a pos + vel feed-forward setpoint on a curve lags outwards unless the
acceleration feed-forward is given too. The commanded velocity (feed-forward or velocity-only setpoint) is
A velocity-only setpoint is slew-limited at `Limits.max_acc_hor_m_s2` (MPC_ACC_HOR) / the vertical acceleration
limits, like PX4's setpoint smoothing (no jerk limit); position setpoints and their feed-forward are used as
given (a streamed reference is smooth already). The
ArduPilot personality shares this cascade (its PSC_* parameters map onto the same gains).

Per axis: a set position is tracked with the velocity (+ acceleration) as feed-forward; a NaN position axis
is velocity-controlled; NaN position and velocity means acceleration-controlled (0 if that is NaN too, i.e.
hover thrust on z). Yaw: a set yaw is tracked the shortest way (yaw rate as feed-forward); yaw rate alone is
integrated into the yaw setpoint; neither holds the current heading.

Size (~560 lines, over the ~500 guideline): one cascade read top to bottom like PX4's mc_pos_control →
mc_att_control → mc_rate_control, with the setpoint, limit and gain types it is defined by; splitting it
would scatter one algorithm.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

from gcs.core.angles import wrap_pi
from sitl_mock.dynamics import GRAVITY_M_S2, QuadParams

NAN = float("nan")
GROUND_TARGET_M = 0.05  # a position target less than this above the ground (z = 0) is a touchdown
TOUCHDOWN_SINK_M_S = 0.3  # minimum sink rate towards such a target
_TILT_CAP_RAD = math.radians(89.0)


@dataclass(frozen=True, slots=True)
class Limits:
    """Flight envelope (PX4 parameter in brackets). Use `dataclasses.replace` for changed copies."""

    max_vel_xy_m_s: float = 12.0  # MPC_XY_VEL_MAX
    max_vel_up_m_s: float = 3.0  # MPC_Z_VEL_MAX_UP
    max_vel_down_m_s: float = 1.5  # MPC_Z_VEL_MAX_DN
    max_tilt_rad: float = math.radians(35.0)  # MPC_TILTMAX_AIR
    max_acc_xy_m_s2: float = 5.0  # MPC_ACC_HOR_MAX: clamp on the velocity loop's output
    max_yaw_rate_rad_s: float = math.radians(200.0)  # MC_YAWRATE_MAX
    max_acc_up_m_s2: float = 4.0  # MPC_ACC_UP_MAX
    max_acc_down_m_s2: float = 3.0  # MPC_ACC_DOWN_MAX
    max_rollpitch_rate_rad_s: float = math.radians(220.0)  # MC_ROLLRATE_MAX / MC_PITCHRATE_MAX
    min_thrust_fraction: float = 0.08  # MPC_THR_MIN (of maximum collective thrust)
    max_thrust_fraction: float = 0.95  # MPC_THR_MAX
    max_acc_hor_m_s2: float = 3.0  # MPC_ACC_HOR: slew limit of the commanded velocity


@dataclass(frozen=True, slots=True)
class Gains:
    """Cascade gains. Velocity gains act in m/s^2 per m/s; rate gains in rad/s^2 per rad/s (times inertia)."""

    pos_p_xy: float = 0.95  # 1/s (MPC_XY_P)
    pos_p_z: float = 1.0  # 1/s (MPC_Z_P)
    vel_p_xy: float = 1.8  # 1/s (MPC_XY_VEL_P_ACC)
    vel_i_xy: float = 0.4  # 1/s^2 (MPC_XY_VEL_I_ACC)
    vel_d_xy: float = 0.2  # 1 (MPC_XY_VEL_D_ACC)
    vel_p_z: float = 4.0  # 1/s (MPC_Z_VEL_P_ACC)
    vel_i_z: float = 2.0  # 1/s^2 (MPC_Z_VEL_I_ACC)
    vel_d_z: float = 0.0  # 1 (MPC_Z_VEL_D_ACC)
    vel_i_max_m_s2: float = GRAVITY_M_S2  # integrator clamp (PX4 clamps the vertical one at g)
    vel_i_band_m_s: float = math.inf  # the integrator sees the velocity error clipped to +-this (PX4: none)
    vel_d_lp_hz: float = 5.0  # MPC_VELD_LP: low-pass on the velocity derivative used by the D term
    att_p_rp: float = 6.5  # 1/s (MC_ROLL_P / MC_PITCH_P)
    att_p_yaw: float = 2.8  # 1/s (MC_YAW_P)
    yaw_weight: float = 0.4  # MC_YAW_WEIGHT: yaw's share of a combined attitude error (tilt first)
    rate_p_rp: float = 20.0
    rate_i_rp: float = 8.0
    rate_d_rp: float = 0.3
    rate_p_yaw: float = 8.0
    rate_i_yaw: float = 2.0
    rate_d_yaw: float = 0.0
    rate_i_max_rad_s2: float = 10.0
    rate_i_band_rad_s: float = 0.2  # the rate integrators see the rate error clipped to +-this
    idle_motor_speed: float = 0.1  # normalised rotor speed while armed with nothing to do


@dataclass(frozen=True, slots=True)
class Target:
    """An outer-loop setpoint in local NED. NaN = not set (PX4 convention), per axis."""

    pos_ned_m: tuple[float, float, float] = (NAN, NAN, NAN)
    vel_ned_m_s: tuple[float, float, float] = (NAN, NAN, NAN)
    acc_ned_m_s2: tuple[float, float, float] = (NAN, NAN, NAN)
    yaw_rad: float = NAN
    yaw_rate_rad_s: float = NAN


def _finite_or_nan(v: float, cap: float = 1e6) -> float:
    """Non-finite -> NaN (unset); finite values clipped to +-cap so later arithmetic cannot overflow."""
    v = float(v)
    if v != v or v in (math.inf, -math.inf):
        return NAN
    return cap if v > cap else (-cap if v < -cap else v)


_CAP = 1e6


def _clean3(v) -> tuple[float, float, float]:
    a, b, c = v
    if (
        type(a) is float
        and type(b) is float
        and type(c) is float
        and (a != a or -_CAP <= a <= _CAP)
        and (b != b or -_CAP <= b <= _CAP)
        and (c != c or -_CAP <= c <= _CAP)
    ):
        return v if type(v) is tuple else (a, b, c)
    return (_finite_or_nan(a), _finite_or_nan(b), _finite_or_nan(c))


def sanitize(target: Target) -> Target:
    """Target whose fields are all floats, infinities treated as unset, magnitudes capped at 1e6 (may be `target`)."""
    p, v, a = _clean3(target.pos_ned_m), _clean3(target.vel_ned_m_s), _clean3(target.acc_ned_m_s2)
    y, yr = target.yaw_rad, target.yaw_rate_rad_s
    if (
        p is target.pos_ned_m
        and v is target.vel_ned_m_s
        and a is target.acc_ned_m_s2
        and type(y) is float
        and type(yr) is float
        and (y != y or -_CAP <= y <= _CAP)
        and (yr != yr or -_CAP <= yr <= _CAP)
    ):
        return target
    return Target(p, v, a, _finite_or_nan(y), _finite_or_nan(yr))


class Controller:
    """PX4-like cascade with explicit state (integrators, last attitude setpoint); see the module docstring.

    `outer(x, target, limits, on_ground)` runs every `outer_every` physics steps and updates the attitude
    and thrust setpoint; `inner(x)` runs every physics step and returns four normalised motor commands.
    """

    def __init__(self, params: QuadParams, gains: Gains, physics_dt_s: float, outer_every: int) -> None:
        self.params = params
        self.dt_s = float(physics_dt_s)
        self.outer_every = int(outer_every)
        self.outer_dt_s = self.dt_s * self.outer_every
        self.gains = gains
        self.reset(0.0)

    # ----------------------------------------------------------------------------------------------- state
    def reset(self, yaw_rad: float) -> None:
        """Zero the integrators; setpoint = level at `yaw_rad`, zero thrust."""
        self.yaw_sp_rad = float(yaw_rad)
        self.vel_int = [0.0, 0.0, 0.0]
        self.prev_vel: tuple[float, float, float] | None = None
        self.vel_dot = [0.0, 0.0, 0.0]
        self.vel_cmd = [NAN, NAN, NAN]  # slew-limited commanded velocity (NaN: axis not velocity-fed)
        self.q_sp = (math.cos(0.5 * yaw_rad), 0.0, 0.0, math.sin(0.5 * yaw_rad))
        self._zd = (0.0, 0.0, 1.0)
        self.thrust_sp_n = 0.0
        self.rate_ff = (0.0, 0.0, 0.0)
        self.acc_sp_ned = (0.0, 0.0, 0.0)
        self.vel_sp_ned = (NAN, NAN, NAN)
        self.reset_rates()

    def reset_rates(self) -> None:
        self._ri0 = self._ri1 = self._ri2 = 0.0
        self._pp = self._pq = self._pr = 0.0

    @property
    def gains(self) -> Gains:
        return self._gains

    @gains.setter
    def gains(self, g: Gains) -> None:
        self._gains = g
        self._yaw_w = min(1.0, max(1e-3, g.yaw_weight))
        fc = g.vel_d_lp_hz
        dt_o = self.outer_dt_s
        self._veld_alpha = 1.0 if not fc > 0.0 else min(1.0, dt_o / (dt_o + 1.0 / (2.0 * math.pi * fc)))
        p = self.params
        ixx, iyy, izz = p.inertia_kg_m2
        self._c = (
            g.att_p_rp,
            g.att_p_yaw,
            g.rate_p_rp,
            g.rate_i_rp * self.dt_s,
            g.rate_d_rp / self.dt_s,
            g.rate_p_yaw,
            g.rate_i_yaw * self.dt_s,
            g.rate_d_yaw / self.dt_s,
            g.rate_i_max_rad_s2,
            ixx,
            iyy,
            izz,
            4.0 * p.arm_length_m / math.sqrt(2.0),
            4.0 * p.k_drag_torque,
            p.max_thrust_per_motor_n,
            1.0 / p.max_thrust_per_motor_n,
            g.idle_motor_speed,
            g.rate_i_band_rad_s,
        )

    # ------------------------------------------------------------------------------------------ outer loop
    def outer(self, x, target: Target, limits: Limits, on_ground: bool) -> None:
        """Position/velocity/acceleration loop -> attitude quaternion + collective thrust setpoint.

        Written out per axis with scalar floats (this runs every outer tick; numpy would dominate the cost).
        """
        g = self._gains
        dt = self.outer_dt_s
        px, py, pz, vx, vy, vz, qw, qx, qy, qz = x[:10]
        tpx, tpy, tpz = target.pos_ned_m
        tvx, tvy, tvz = target.vel_ned_m_s
        tax, tay, taz = target.acc_ned_m_s2
        nan_ax, nan_ay, nan_az = tax != tax, tay != tay, taz != taz
        vmax = limits.max_vel_xy_m_s
        vup, vdn = limits.max_vel_up_m_s, limits.max_vel_down_m_s

        # Velocity-only axes: the commanded velocity is slew-limited like PX4's setpoint smoothing, starting from
        # the estimated velocity when the axis becomes velocity-controlled. Position axes take the velocity
        # feed-forward as given (a streamed reference is already smooth; a bare position setpoint has none).
        cx_, cy_, cz_ = self.vel_cmd
        vel_x, vel_y, vel_z = tpx != tpx and tvx == tvx, tpy != tpy and tvy == tvy, tpz != tpz and tvz == tvz
        if vel_x or vel_y:
            if cx_ != cx_:
                cx_ = vx
            if cy_ != cy_:
                cy_ = vy
            ddx = (tvx - cx_) if vel_x else 0.0
            ddy = (tvy - cy_) if vel_y else 0.0
            dn = math.hypot(ddx, ddy)
            step = limits.max_acc_hor_m_s2 * dt
            if dn > step:
                ddx *= step / dn
                ddy *= step / dn
            cx_ += ddx
            cy_ += ddy
        if not vel_x:
            cx_ = NAN
        if not vel_y:
            cy_ = NAN
        if vel_z:
            cz_ = vz if cz_ != cz_ else cz_
            cz_ += max(-limits.max_acc_up_m_s2 * dt, min(limits.max_acc_down_m_s2 * dt, tvz - cz_))
        else:
            cz_ = NAN
        self.vel_cmd = [cx_, cy_, cz_]

        # Position -> velocity setpoint (NaN where the axis is acceleration-controlled).
        sx = (g.pos_p_xy * (tpx - px) + (0.0 if tvx != tvx else tvx)) if tpx == tpx else cx_
        sy = (g.pos_p_xy * (tpy - py) + (0.0 if tvy != tvy else tvy)) if tpy == tpy else cy_
        if tpz == tpz:
            sz = g.pos_p_z * (tpz - pz) + (0.0 if tvz != tvz else tvz)
            # A height target at (or below) the ground means "land": keep a minimum sink rate so the approach
            # is not asymptotic and touchdown (hence the land detector) actually happens.
            if tpz > -GROUND_TARGET_M and sz < TOUCHDOWN_SINK_M_S:
                sz = TOUCHDOWN_SINK_M_S
        else:
            sz = cz_
        set_x, set_y, set_z = sx == sx, sy == sy, sz == sz
        # Velocity limits: horizontal norm, vertical up/down.
        if set_x and set_y:
            n = math.hypot(sx, sy)
            if n > vmax:
                sx *= vmax / n
                sy *= vmax / n
        else:
            if set_x:
                sx = vmax if sx > vmax else (-vmax if sx < -vmax else sx)
            if set_y:
                sy = vmax if sy > vmax else (-vmax if sy < -vmax else sy)
        if set_z:
            sz = -vup if sz < -vup else (vdn if sz > vdn else sz)
        self.vel_sp_ned = (sx, sy, sz)

        # Velocity -> acceleration setpoint: PID + acceleration feed-forward, as PX4: the D term acts on the
        # low-passed derivative of the estimated velocity; there is no drag model (the integrators take drag
        # and wind up, so they lag on a curve or after a speed change).
        pv = self.prev_vel
        pvx, pvy, pvz = pv if pv is not None else (vx, vy, vz)
        self.prev_vel = (vx, vy, vz)
        prm = self.params
        inv_m = 1.0 / prm.mass_kg
        alp = self._veld_alpha
        vd = self.vel_dot
        ddx_ = vd[0] + alp * ((vx - pvx) / dt - vd[0])
        ddy_ = vd[1] + alp * ((vy - pvy) / dt - vd[1])
        ddz_ = vd[2] + alp * ((vz - pvz) / dt - vd[2])
        self.vel_dot = [ddx_, ddy_, ddz_]
        ix, iy, iz = self.vel_int
        ex = ey = ez = 0.0
        if set_x:
            ex = sx - vx
            ax = g.vel_p_xy * ex + ix - g.vel_d_xy * ddx_ + (0.0 if nan_ax else tax)
        else:
            ax = 0.0 if nan_ax else tax
        if set_y:
            ey = sy - vy
            ay = g.vel_p_xy * ey + iy - g.vel_d_xy * ddy_ + (0.0 if nan_ay else tay)
        else:
            ay = 0.0 if nan_ay else tay
        if set_z:
            ez = sz - vz
            az = g.vel_p_z * ez + iz - g.vel_d_z * ddz_ + (0.0 if nan_az else taz)
        else:
            az = 0.0 if nan_az else taz
        # Whatever the mode (acceleration-only axes, large acceleration feed-forward), the velocity limits
        # hold: beyond a limit, acceleration that would go faster is replaced by braking towards the limit.
        vh = math.hypot(vx, vy)
        if vh > vmax:
            ux, uy = vx / vh, vy / vh
            along = ax * ux + ay * uy
            if along > 0.0:
                brake = g.vel_p_xy * (vmax - vh) - along
                ax += brake * ux
                ay += brake * uy
        if vz < -vup and az < 0.0:
            az = g.vel_p_z * (-vup - vz)
        elif vz > vdn and az > 0.0:
            az = g.vel_p_z * (vdn - vz)

        # Sitting on the ground and not asked to climb: spool down to minimum thrust (PX4 keeps a landed
        # vehicle at idle), so a "hold here" on the ground does not hover at zero height and the land
        # detector can trigger.
        ground_idle = on_ground and not (az < -0.3 or (set_z and sz < -0.2))
        if ground_idle:
            ax, ay, az = 0.0, 0.0, GRAVITY_M_S2
            ix = iy = iz = 0.0

        # Acceleration limits.
        amax = limits.max_acc_xy_m_s2
        n = math.hypot(ax, ay)
        sat_xy = n > amax
        if sat_xy:
            ax *= amax / n
            ay *= amax / n
        a_up = limits.max_acc_up_m_s2
        a_dn = GRAVITY_M_S2 if ground_idle else min(limits.max_acc_down_m_s2, 0.95 * GRAVITY_M_S2)
        sat_z = az < -a_up or az > a_dn
        az = -a_up if az < -a_up else (a_dn if az > a_dn else az)

        # Acceleration -> thrust vector (NED force), with tilt and thrust limits; vertical has priority.
        m = prm.mass_kg
        fmax = 4.0 * prm.max_thrust_per_motor_n
        ftot_max = limits.max_thrust_fraction * fmax
        fz = m * (az - GRAVITY_M_S2)
        fz = min(fz, -limits.min_thrust_fraction * fmax)
        fz = max(fz, -ftot_max)
        fx, fy = m * ax, m * ay
        fh = math.hypot(fx, fy)
        fh_max = -fz * math.tan(min(limits.max_tilt_rad, _TILT_CAP_RAD))
        fh_max = min(fh_max, math.sqrt(max(ftot_max * ftot_max - fz * fz, 0.0)))
        if fh > fh_max:
            sat_xy = True
            fx *= fh_max / fh
            fy *= fh_max / fh
        self.acc_sp_ned = (fx * inv_m, fy * inv_m, fz * inv_m + GRAVITY_M_S2)

        # Integrators: frozen while saturated in that direction and while idling on the ground; on the ground
        # the horizontal ones are held at zero and the vertical one may not push down. They integrate the
        # velocity error clipped to +-band, so transients wind them up little.
        if not ground_idle:
            band, lim, dt_i = g.vel_i_band_m_s, g.vel_i_max_m_s2, dt
            ki = g.vel_i_xy * dt_i
            if set_x:
                if on_ground:
                    ix = 0.0
                elif not (sat_xy and ex * ax > 0.0):
                    ix += ki * (band if ex > band else (-band if ex < -band else ex))
                    ix = lim if ix > lim else (-lim if ix < -lim else ix)
            if set_y:
                if on_ground:
                    iy = 0.0
                elif not (sat_xy and ey * ay > 0.0):
                    iy += ki * (band if ey > band else (-band if ey < -band else ey))
                    iy = lim if iy > lim else (-lim if iy < -lim else iy)
            if set_z:
                if on_ground and ez > 0.0:
                    iz = min(iz, 0.0)
                elif not (sat_z and ez * az > 0.0):
                    iz += g.vel_i_z * dt_i * (band if ez > band else (-band if ez < -band else ez))
                    iz = lim if iz > lim else (-lim if iz < -lim else iz)
        self.vel_int = [ix, iy, iz]

        # Yaw setpoint.
        cur_yaw = math.atan2(2.0 * (qw * qz + qx * qy), 1.0 - 2.0 * (qy * qy + qz * qz))
        yr_max = limits.max_yaw_rate_rad_s
        yr = target.yaw_rate_rad_s
        yr = 0.0 if yr != yr else (yr_max if yr > yr_max else (-yr_max if yr < -yr_max else yr))
        tyaw = target.yaw_rad
        if tyaw == tyaw:
            self.yaw_sp_rad = wrap_pi(tyaw)
        elif yr != 0.0:
            # Integrate, but never run further ahead of the vehicle than one second of yaw rate.
            ahead = wrap_pi(self.yaw_sp_rad + yr * dt - cur_yaw)
            lim_a = abs(yr)
            ahead = lim_a if ahead > lim_a else (-lim_a if ahead < -lim_a else ahead)
            self.yaw_sp_rad = wrap_pi(cur_yaw + ahead)
        if on_ground and fz > -prm.weight_n:
            self.yaw_sp_rad = cur_yaw  # nothing to yaw against while sitting on the ground
        ysp = self.yaw_sp_rad

        # Attitude setpoint: body z along -F, heading ysp.
        fn = math.sqrt(fx * fx + fy * fy + fz * fz)
        zbx, zby, zbz = -fx / fn, -fy / fn, -fz / fn
        cy, sy_ = math.cos(ysp), math.sin(ysp)
        # y_b = z_b x x_c, x_c = (cy, sy, 0)
        ybx, yby, ybz = -zbz * sy_, zbz * cy, zbx * sy_ - zby * cy
        ny = 1.0 / math.sqrt(ybx * ybx + yby * yby + ybz * ybz)
        ybx, yby, ybz = ybx * ny, yby * ny, ybz * ny
        xbx, xby, xbz = yby * zbz - ybz * zby, ybz * zbx - ybx * zbz, ybx * zby - yby * zbx
        self.q_sp = _rot_to_quat(xbx, ybx, zbx, xby, yby, zby, xbz, ybz, zbz)
        self._zd = (zbx, zby, zbz)
        self.thrust_sp_n = fn
        # Yaw-rate feed-forward, expressed in body axes: R^T (0, 0, yr).
        r20 = 2.0 * (qx * qz - qw * qy)
        r21 = 2.0 * (qy * qz + qw * qx)
        r22 = 1.0 - 2.0 * (qx * qx + qy * qy)
        self.rate_ff = (yr * r20, yr * r21, yr * r22)
        self._rate_max = (limits.max_rollpitch_rate_rad_s, yr_max)

    # ------------------------------------------------------------------------------------------ inner loop
    def inner(self, x) -> tuple[float, float, float, float]:
        """Attitude -> rates -> torques -> mixer. Returns normalised motor speed commands 0..1."""
        (kap, kay, krp, kri, krd, kyp, kyi, kyd, rimax, ixx, iyy, izz, d4, k4, tmax, inv_tmax, idle, band) = self._c
        qw, qx, qy, qz, p, q, r = x[6:13]
        sw, sx, sy, sz = self.q_sp
        # PX4's AttitudeControl: tilt first, yaw weighted. qr = the setpoint reached from q by the shortest
        # tilt (aligning body z axes), then only `yaw_w` of the remaining yaw about z is added; the error
        # gain on yaw is divided by yaw_w so small yaw errors still see att_p_yaw. A large yaw step therefore
        # cannot tilt the vehicle beyond what the tilt setpoint asks.
        yaw_w = self._yaw_w
        cx_ = 2.0 * (qx * qz + qw * qy)  # current body z in world
        cy_ = 2.0 * (qy * qz - qw * qx)
        cz_ = 1.0 - 2.0 * (qx * qx + qy * qy)
        dx_, dy_, dz_ = self._zd  # desired body z in world
        dw = 1.0 + cx_ * dx_ + cy_ * dy_ + cz_ * dz_
        if dw > 1e-6 and yaw_w < 1.0:
            # world-frame shortest rotation c -> d: (1 + c.d, c x d), normalised; then qr = that (x) q
            ax_ = cy_ * dz_ - cz_ * dy_
            ay_ = cz_ * dx_ - cx_ * dz_
            az_ = cx_ * dy_ - cy_ * dx_
            nn = 1.0 / math.sqrt(dw * dw + ax_ * ax_ + ay_ * ay_ + az_ * az_)
            dw, ax_, ay_, az_ = dw * nn, ax_ * nn, ay_ * nn, az_ * nn
            rw = dw * qw - ax_ * qx - ay_ * qy - az_ * qz
            rx = dw * qx + ax_ * qw + ay_ * qz - az_ * qy
            ry = dw * qy - ax_ * qz + ay_ * qw + az_ * qx
            rz = dw * qz + ax_ * qy - ay_ * qx + az_ * qw
            # q_mix = conj(qr) (x) q_sp is a rotation about body z: keep its w and z parts
            mw = rw * sw + rx * sx + ry * sy + rz * sz
            mz = rw * sz - rx * sy + ry * sx - rz * sw
            if mw < 0.0:
                mw, mz = -mw, -mz
            mw = 1.0 if mw > 1.0 else mw
            mz = 1.0 if mz > 1.0 else (-1.0 if mz < -1.0 else mz)
            hw = math.cos(yaw_w * math.acos(mw))
            hz = math.sin(yaw_w * math.asin(mz))
            # target = qr (x) (hw, 0, 0, hz)
            tw = rw * hw - rz * hz
            tx = rx * hw + ry * hz
            ty = ry * hw - rx * hz
            tz = rz * hw + rw * hz
        else:
            tw, tx, ty, tz = sw, sx, sy, sz
        # q_err = conj(q) (x) target, shortest way.
        ew = qw * tw + qx * tx + qy * ty + qz * tz
        ex = qw * tx - qx * tw - qy * tz + qz * ty
        ey = qw * ty + qx * tz - qy * tw - qz * tx
        ez = qw * tz - qx * ty + qy * tx - qz * tw
        if ew < 0.0:
            ex, ey, ez = -ex, -ey, -ez
        ffp, ffq, ffr = self.rate_ff
        rpmax, ymax = self._rate_max
        sp_p = 2.0 * kap * ex + ffp
        sp_q = 2.0 * kap * ey + ffq
        sp_r = 2.0 * kay / yaw_w * ez + ffr
        sp_p = rpmax if sp_p > rpmax else (-rpmax if sp_p < -rpmax else sp_p)
        sp_q = rpmax if sp_q > rpmax else (-rpmax if sp_q < -rpmax else sp_q)
        sp_r = ymax if sp_r > ymax else (-ymax if sp_r < -ymax else sp_r)
        # Rate PID (D on measurement), output angular acceleration -> torque.
        e0, e1, e2 = sp_p - p, sp_q - q, sp_r - r
        # Integrators see the error clipped to +-band: large transients (e.g. torque-saturated yaw steps) wind
        # up little, so they leave no slowly decaying attitude offset.
        i0 = self._ri0 + kri * (band if e0 > band else (-band if e0 < -band else e0))
        i1 = self._ri1 + kri * (band if e1 > band else (-band if e1 < -band else e1))
        i2 = self._ri2 + kyi * (band if e2 > band else (-band if e2 < -band else e2))
        i0 = rimax if i0 > rimax else (-rimax if i0 < -rimax else i0)
        i1 = rimax if i1 > rimax else (-rimax if i1 < -rimax else i1)
        i2 = rimax if i2 > rimax else (-rimax if i2 < -rimax else i2)
        self._ri0, self._ri1, self._ri2 = i0, i1, i2
        tl = ixx * (krp * e0 + i0 - krd * (p - self._pp))
        tm = iyy * (krp * e1 + i1 - krd * (q - self._pq))
        tn = izz * (kyp * e2 + i2 - kyd * (r - self._pr))
        self._pp, self._pq, self._pr = p, q, r
        return mix(self.thrust_sp_n, tl, tm, tn, d4, k4, tmax, inv_tmax, idle)


def mix(
    f: float, tl: float, tm: float, tn: float, d4: float, k4: float, tmax: float, inv_tmax: float, idle: float
) -> tuple[float, float, float, float]:
    """Quad-X mixer with PX4-like priorities: roll/pitch first, then collective (shifted, airmode-style), yaw last.

    `d4` = 4 * arm / sqrt(2), `k4` = 4 * torque/thrust ratio. Returns normalised rotor speeds sqrt(T / Tmax).
    """
    a = tl / d4
    b = tm / d4
    c = tn / k4
    f = 0.25 * f
    # roll/pitch parts: motor0 = b - a, motor1 = a - b, motor2 = a + b, motor3 = -(a + b)
    s = b - a
    t = a + b
    m_rp = max(abs(s), abs(t))
    if 2.0 * m_rp > tmax:
        k = tmax / (2.0 * m_rp)
        s *= k
        t *= k
        m_rp = 0.5 * tmax
    if f < m_rp:
        f = m_rp
    elif f > tmax - m_rp:
        f = tmax - m_rp
    abs_s, abs_t = abs(s), abs(t)
    c_hi = min(tmax - f - abs_s, f - abs_t)
    c_lo = max(abs_s - f, f + abs_t - tmax)
    c = c_hi if c > c_hi else (c_lo if c < c_lo else c)
    t0 = f + s + c
    t1 = f - s + c
    t2 = f + t - c
    t3 = f - t - c
    lo = idle * idle * tmax
    sqrt = math.sqrt
    return (
        sqrt((t0 if t0 > lo else lo) * inv_tmax),
        sqrt((t1 if t1 > lo else lo) * inv_tmax),
        sqrt((t2 if t2 > lo else lo) * inv_tmax),
        sqrt((t3 if t3 > lo else lo) * inv_tmax),
    )


def _rot_to_quat(r00, r01, r02, r10, r11, r12, r20, r21, r22) -> tuple[float, float, float, float]:
    """Rotation matrix (row-major elements) to unit quaternion (w, x, y, z) with w >= 0 (Shepperd)."""
    tr = r00 + r11 + r22
    if tr > 0.0:
        s = 2.0 * math.sqrt(tr + 1.0)
        w, x, y, z = 0.25 * s, (r21 - r12) / s, (r02 - r20) / s, (r10 - r01) / s
    elif r00 > r11 and r00 > r22:
        s = 2.0 * math.sqrt(1.0 + r00 - r11 - r22)
        w, x, y, z = (r21 - r12) / s, 0.25 * s, (r01 + r10) / s, (r02 + r20) / s
    elif r11 > r22:
        s = 2.0 * math.sqrt(1.0 + r11 - r00 - r22)
        w, x, y, z = (r02 - r20) / s, (r01 + r10) / s, 0.25 * s, (r12 + r21) / s
    else:
        s = 2.0 * math.sqrt(1.0 + r22 - r00 - r11)
        w, x, y, z = (r10 - r01) / s, (r02 + r20) / s, (r12 + r21) / s, 0.25 * s
    if w < 0.0:
        w, x, y, z = -w, -x, -y, -z
    n = 1.0 / math.sqrt(w * w + x * x + y * y + z * z)
    return w * n, x * n, y * n, z * n
