"""The mock's flight-control cascade, shaped like PX4's multicopter stack (no physics, no I/O, no clock).

Owns the setpoint type (`Target`, PX4's NaN = "not set" convention), the limits and gains, and
`Controller`: position -> velocity -> acceleration/tilt (outer loop, run at `outer_hz`, ~50 Hz like PX4's
mc_pos_control) and attitude -> body rates -> mixer -> normalised motor commands (inner loop, every physics
step, like mc_att_control + mc_rate_control). Time only enters as the `dt_s` given at construction; the
controller reads the state it is handed (ground truth: the mock's "estimator" is perfect).

Per axis: a set position is tracked with the velocity (+ acceleration) as feed-forward; a NaN position axis
is velocity-controlled; NaN position and velocity means acceleration-controlled (0 if that is NaN too, i.e.
hover thrust on z). Yaw: a set yaw is tracked the shortest way (yaw rate as feed-forward); yaw rate alone is
integrated into the yaw setpoint; neither holds the current heading.
"""
from __future__ import annotations

import math
from dataclasses import dataclass

from sitl_mock.dynamics import GRAVITY_M_S2, QuadParams

NAN = float("nan")
GROUND_TARGET_M = 0.05          # a position target less than this above the ground (z = 0) is a touchdown
TOUCHDOWN_SINK_M_S = 0.3        # minimum sink rate towards such a target
_isnan = math.isnan


@dataclass(frozen=True, slots=True)
class Limits:
    """Flight envelope (PX4 parameter in brackets). Use `dataclasses.replace` for changed copies."""

    max_vel_xy_m_s: float = 12.0                 # MPC_XY_VEL_MAX
    max_vel_up_m_s: float = 3.0                  # MPC_Z_VEL_MAX_UP
    max_vel_down_m_s: float = 1.5                # MPC_Z_VEL_MAX_DN
    max_tilt_rad: float = math.radians(35.0)     # MPC_TILTMAX_AIR
    max_acc_xy_m_s2: float = 5.0                 # MPC_ACC_HOR_MAX
    max_yaw_rate_rad_s: float = math.radians(200.0)  # MC_YAWRATE_MAX
    max_acc_up_m_s2: float = 4.0                 # MPC_ACC_UP_MAX
    max_acc_down_m_s2: float = 3.0               # MPC_ACC_DOWN_MAX
    max_rollpitch_rate_rad_s: float = math.radians(220.0)  # MC_ROLLRATE_MAX / MC_PITCHRATE_MAX
    min_thrust_fraction: float = 0.08            # MPC_THR_MIN (of maximum collective thrust)
    max_thrust_fraction: float = 0.95            # MPC_THR_MAX


@dataclass(frozen=True, slots=True)
class Gains:
    """Cascade gains. Velocity gains act in m/s^2 per m/s; rate gains in rad/s^2 per rad/s (times inertia)."""

    pos_p_xy: float = 0.95         # 1/s (MPC_XY_P)
    pos_p_z: float = 1.2           # 1/s (MPC_Z_P)
    vel_p_xy: float = 2.2          # 1/s (MPC_XY_VEL_P_ACC)
    vel_i_xy: float = 1.0          # 1/s^2
    vel_d_xy: float = 0.15         # 1
    vel_p_z: float = 4.0           # 1/s (MPC_Z_VEL_P_ACC)
    vel_i_z: float = 2.0
    vel_d_z: float = 0.0
    vel_i_max_m_s2: float = 3.0    # integrator clamp
    vel_i_band_m_s: float = 0.5    # the integrator sees the velocity error clipped to +-this
    att_p_rp: float = 6.5          # 1/s (MC_ROLL_P / MC_PITCH_P)
    att_p_yaw: float = 2.8         # 1/s (MC_YAW_P)
    rate_p_rp: float = 20.0
    rate_i_rp: float = 8.0
    rate_d_rp: float = 0.3
    rate_p_yaw: float = 8.0
    rate_i_yaw: float = 2.0
    rate_d_yaw: float = 0.0
    rate_i_max_rad_s2: float = 10.0
    rate_i_band_rad_s: float = 0.2     # the rate integrators see the rate error clipped to +-this
    idle_motor_speed: float = 0.1  # normalised rotor speed while armed with nothing to do


@dataclass(frozen=True, slots=True)
class Target:
    """An outer-loop setpoint in local NED. NaN = not set (PX4 convention), per axis."""

    pos_ned_m: tuple[float, float, float] = (NAN, NAN, NAN)
    vel_ned_m_s: tuple[float, float, float] = (NAN, NAN, NAN)
    acc_ned_m_s2: tuple[float, float, float] = (NAN, NAN, NAN)
    yaw_rad: float = NAN
    yaw_rate_rad_s: float = NAN


def wrap_pi(a: float) -> float:
    """Angle wrapped to [-pi, pi)."""
    return (a + math.pi) % (2.0 * math.pi) - math.pi


def _finite_or_nan(v: float, cap: float = 1e6) -> float:
    """Non-finite -> NaN (unset); finite values clipped to +-cap so later arithmetic cannot overflow."""
    v = float(v)
    if v != v or v in (math.inf, -math.inf):
        return NAN
    return cap if v > cap else (-cap if v < -cap else v)


_CAP = 1e6


def _clean3(v) -> tuple[float, float, float]:
    a, b, c = v
    if (type(a) is float and type(b) is float and type(c) is float
            and (a != a or -_CAP <= a <= _CAP) and (b != b or -_CAP <= b <= _CAP) and (c != c or -_CAP <= c <= _CAP)):
        return v if type(v) is tuple else (a, b, c)
    return (_finite_or_nan(a), _finite_or_nan(b), _finite_or_nan(c))


def sanitize(target: Target) -> Target:
    """Target whose fields are all floats, infinities treated as unset, magnitudes capped at 1e6 (may be `target`)."""
    p, v, a = _clean3(target.pos_ned_m), _clean3(target.vel_ned_m_s), _clean3(target.acc_ned_m_s2)
    y, yr = target.yaw_rad, target.yaw_rate_rad_s
    if (p is target.pos_ned_m and v is target.vel_ned_m_s and a is target.acc_ned_m_s2 and type(y) is float
            and type(yr) is float and (y != y or -_CAP <= y <= _CAP) and (yr != yr or -_CAP <= yr <= _CAP)):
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
        self.q_sp = (math.cos(0.5 * yaw_rad), 0.0, 0.0, math.sin(0.5 * yaw_rad))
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
        p = self.params
        ixx, iyy, izz = p.inertia_kg_m2
        self._c = (g.att_p_rp, g.att_p_yaw, g.rate_p_rp, g.rate_i_rp * self.dt_s, g.rate_d_rp / self.dt_s,
                   g.rate_p_yaw, g.rate_i_yaw * self.dt_s, g.rate_d_yaw / self.dt_s, g.rate_i_max_rad_s2,
                   ixx, iyy, izz, 4.0 * p.arm_length_m / math.sqrt(2.0), 4.0 * p.k_drag_torque,
                   p.max_thrust_per_motor_n, 1.0 / p.max_thrust_per_motor_n, g.idle_motor_speed,
                   g.rate_i_band_rad_s)

    # ------------------------------------------------------------------------------------------ outer loop
    def outer(self, x, target: Target, limits: Limits, on_ground: bool) -> None:
        """Position/velocity/acceleration loop -> attitude quaternion + collective thrust setpoint."""
        g = self._gains
        dt = self.outer_dt_s
        px, py, pz, vx, vy, vz, qw, qx, qy, qz = x[:10]
        pos, vel, acc = target.pos_ned_m, target.vel_ned_m_s, target.acc_ned_m_s2

        # Position -> velocity setpoint (NaN where the axis is acceleration-controlled).
        vsp = [NAN, NAN, NAN]
        for i, (kp, cur) in enumerate(((g.pos_p_xy, px), (g.pos_p_xy, py), (g.pos_p_z, pz))):
            if not _isnan(pos[i]):
                ff = vel[i]
                vsp[i] = kp * (pos[i] - cur) + (0.0 if _isnan(ff) else ff)
            elif not _isnan(vel[i]):
                vsp[i] = vel[i]
        # A height target at (or below) the ground means "land": keep a minimum sink rate so the approach is
        # not asymptotic and touchdown (hence the land detector) actually happens.
        if not _isnan(vsp[2]) and pos[2] > -GROUND_TARGET_M and vsp[2] < TOUCHDOWN_SINK_M_S:
            vsp[2] = TOUCHDOWN_SINK_M_S
        # Velocity limits: horizontal norm, vertical up/down.
        vmax = limits.max_vel_xy_m_s
        if not _isnan(vsp[0]) and not _isnan(vsp[1]):
            n = math.hypot(vsp[0], vsp[1])
            if n > vmax:
                vsp[0] *= vmax / n
                vsp[1] *= vmax / n
        else:
            for i in (0, 1):
                if not _isnan(vsp[i]):
                    vsp[i] = max(-vmax, min(vmax, vsp[i]))
        if not _isnan(vsp[2]):
            vsp[2] = max(-limits.max_vel_up_m_s, min(limits.max_vel_down_m_s, vsp[2]))
        self.vel_sp_ned = (vsp[0], vsp[1], vsp[2])

        # Velocity -> acceleration setpoint (PID, D on measurement, conditional integration).
        v = (vx, vy, vz)
        pv = self.prev_vel if self.prev_vel is not None else v
        self.prev_vel = v
        asp = [0.0, 0.0, 0.0]
        err = [0.0, 0.0, 0.0]
        # Drag compensation from the airframe model and the measured ground velocity (the wind is unknown:
        # the integrators take it up), so the integrators are not left holding cruise drag after a stop.
        cx, _cy, cz = self.params.drag_linear
        cq = self.params.drag_quadratic * math.sqrt(vx * vx + vy * vy + vz * vz)
        inv_m = 1.0 / self.params.mass_kg
        drag = ((cx + cq) * vx * inv_m, (cx + cq) * vy * inv_m, (cz + cq) * vz * inv_m)
        for i in range(3):
            kp, kd = (g.vel_p_z, g.vel_d_z) if i == 2 else (g.vel_p_xy, g.vel_d_xy)
            ff = acc[i]
            if not _isnan(vsp[i]):
                e = vsp[i] - v[i]
                err[i] = e
                asp[i] = (kp * e + self.vel_int[i] - kd * (v[i] - pv[i]) / dt + (0.0 if _isnan(ff) else ff)
                          + drag[i])
            else:
                asp[i] = 0.0 if _isnan(ff) else ff
        # Whatever the mode (acceleration-only axes, large acceleration feed-forward), the velocity limits
        # hold: beyond a limit, acceleration that would go faster is replaced by braking towards the limit.
        vh = math.hypot(vx, vy)
        if vh > vmax:
            ux, uy = vx / vh, vy / vh
            along = asp[0] * ux + asp[1] * uy
            if along > 0.0:
                brake = g.vel_p_xy * (vmax - vh) - along
                asp[0] += brake * ux
                asp[1] += brake * uy
        if vz < -limits.max_vel_up_m_s and asp[2] < 0.0:
            asp[2] = g.vel_p_z * (-limits.max_vel_up_m_s - vz)
        elif vz > limits.max_vel_down_m_s and asp[2] > 0.0:
            asp[2] = g.vel_p_z * (limits.max_vel_down_m_s - vz)

        # Sitting on the ground and not asked to climb: spool down to minimum thrust (PX4 keeps a landed
        # vehicle at idle), so a "hold here" on the ground does not hover at zero height and the land
        # detector can trigger.
        ground_idle = on_ground and not (asp[2] < -0.3 or (not _isnan(vsp[2]) and vsp[2] < -0.2))
        if ground_idle:
            asp = [0.0, 0.0, GRAVITY_M_S2]
            self.vel_int = [0.0, 0.0, 0.0]

        # Acceleration limits.
        amax = limits.max_acc_xy_m_s2
        n = math.hypot(asp[0], asp[1])
        sat_xy = n > amax
        if sat_xy:
            asp[0] *= amax / n
            asp[1] *= amax / n
        a_up = limits.max_acc_up_m_s2
        a_dn = GRAVITY_M_S2 if ground_idle else min(limits.max_acc_down_m_s2, 0.95 * GRAVITY_M_S2)
        sat_z = asp[2] < -a_up or asp[2] > a_dn
        asp[2] = max(-a_up, min(a_dn, asp[2]))

        # Acceleration -> thrust vector (NED force), with tilt and thrust limits; vertical has priority.
        p = self.params
        m = p.mass_kg
        fmax = 4.0 * p.max_thrust_per_motor_n
        fz = m * (asp[2] - GRAVITY_M_S2)
        fz = min(fz, -limits.min_thrust_fraction * fmax)
        fz = max(fz, -limits.max_thrust_fraction * fmax)
        fx, fy = m * asp[0], m * asp[1]
        fh = math.hypot(fx, fy)
        fh_max = -fz * math.tan(min(limits.max_tilt_rad, math.radians(89.0)))
        ftot_max = limits.max_thrust_fraction * fmax
        fh_max = min(fh_max, math.sqrt(max(ftot_max * ftot_max - fz * fz, 0.0)))
        if fh > fh_max:
            sat_xy = True
            fx *= fh_max / fh
            fy *= fh_max / fh
        self.acc_sp_ned = (fx / m, fy / m, fz / m + GRAVITY_M_S2)

        # Integrators: frozen while saturated in that direction; on the ground they may not push down/sideways.
        for i, ki, sat in ((0, g.vel_i_xy, sat_xy), (1, g.vel_i_xy, sat_xy), (2, g.vel_i_z, sat_z)):
            if _isnan(vsp[i]) or ground_idle:
                continue
            if on_ground and (i < 2 or err[i] > 0.0):
                self.vel_int[i] = 0.0 if i < 2 else min(self.vel_int[i], 0.0)
                continue
            if sat and err[i] * asp[i] > 0.0:
                continue                                 # saturated: no windup
            band = g.vel_i_band_m_s                      # integrate the clipped error: transients wind up little
            e = max(-band, min(band, err[i]))
            lim = g.vel_i_max_m_s2
            self.vel_int[i] = max(-lim, min(lim, self.vel_int[i] + ki * e * dt))

        # Yaw setpoint.
        cur_yaw = math.atan2(2.0 * (qw * qz + qx * qy), 1.0 - 2.0 * (qy * qy + qz * qz))
        yr_max = limits.max_yaw_rate_rad_s
        yr = target.yaw_rate_rad_s
        yr = 0.0 if _isnan(yr) else max(-yr_max, min(yr_max, yr))
        if not _isnan(target.yaw_rad):
            self.yaw_sp_rad = wrap_pi(target.yaw_rad)
        elif yr != 0.0:
            # Integrate, but never run further ahead of the vehicle than one second of yaw rate.
            ahead = wrap_pi(self.yaw_sp_rad + yr * dt - cur_yaw)
            ahead = max(-abs(yr), min(abs(yr), ahead))
            self.yaw_sp_rad = wrap_pi(cur_yaw + ahead)
        if on_ground and fz > -p.weight_n:
            self.yaw_sp_rad = cur_yaw                    # nothing to yaw against while sitting on the ground
        ysp = self.yaw_sp_rad

        # Attitude setpoint: body z along -F, heading ysp.
        fn = math.sqrt(fx * fx + fy * fy + fz * fz)
        zbx, zby, zbz = -fx / fn, -fy / fn, -fz / fn
        cy, sy = math.cos(ysp), math.sin(ysp)
        # y_b = z_b x x_c, x_c = (cy, sy, 0)
        ybx, yby, ybz = -zbz * sy, zbz * cy, zbx * sy - zby * cy
        ny = math.sqrt(ybx * ybx + yby * yby + ybz * ybz)
        ybx, yby, ybz = ybx / ny, yby / ny, ybz / ny
        xbx, xby, xbz = yby * zbz - ybz * zby, ybz * zbx - ybx * zbz, ybx * zby - yby * zbx
        self.q_sp = _rot_to_quat(xbx, ybx, zbx, xby, yby, zby, xbz, ybz, zbz)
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
        (kap, kay, krp, kri, krd, kyp, kyi, kyd, rimax, ixx, iyy, izz, d4, k4, tmax, inv_tmax,
         idle, band) = self._c
        qw, qx, qy, qz, p, q, r = x[6:13]
        sw, sx, sy, sz = self.q_sp
        # q_err = conj(q) (x) q_sp, shortest way.
        ew = qw * sw + qx * sx + qy * sy + qz * sz
        ex = qw * sx - qx * sw - qy * sz + qz * sy
        ey = qw * sy + qx * sz - qy * sw - qz * sx
        ez = qw * sz - qx * sy + qy * sx - qz * sw
        if ew < 0.0:
            ex, ey, ez = -ex, -ey, -ez
        ffp, ffq, ffr = self.rate_ff
        rpmax, ymax = self._rate_max
        sp_p = 2.0 * kap * ex + ffp
        sp_q = 2.0 * kap * ey + ffq
        sp_r = 2.0 * kay * ez + ffr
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


def mix(f: float, tl: float, tm: float, tn: float, d4: float, k4: float, tmax: float, inv_tmax: float,
        idle: float) -> tuple[float, float, float, float]:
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
    return (sqrt((t0 if t0 > lo else lo) * inv_tmax), sqrt((t1 if t1 > lo else lo) * inv_tmax),
            sqrt((t2 if t2 > lo else lo) * inv_tmax), sqrt((t3 if t3 > lo else lo) * inv_tmax))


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
