"""Quadrotor rigid-body dynamics: the physics half of the mock autopilot (no control, no I/O, no clock).

Owns the vehicle constants (`QuadParams`), the motor layout, the physics step, ground contact, the wind
(steady + gust) model and batched Gaussian noise. Must not read a clock or the global numpy RNG: every random
draw comes from a `np.random.Generator` the caller injects.

Frames and units: world NED (x north, y east, z down, metres, ground at z = 0), body FRD; attitude is a unit
quaternion (w, x, y, z) rotating body to world. X-frame motor order is PX4's quad-X:
0 front-right (CCW), 1 rear-left (CCW), 2 front-left (CW), 3 rear-right (CW).

The step is written with plain Python floats (no numpy on 3-vectors: numpy's ~1 us per call would cost
more than the whole step). The state is a flat tuple indexed by the `I_*` constants below. Integration is
semi-implicit Euler (motors exactly discretised first-order lags, then rates, attitude; position
trapezoidal, then velocity),
stable and accurate enough at >= 250 Hz; the quaternion is renormalised every step.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass

import numpy as np

GRAVITY_M_S2 = 9.80665

# State tuple layout (17 floats + 3 for the last acceleration, reported as the accelerometer-like truth).
I_PX, I_PY, I_PZ = 0, 1, 2  # position NED, m
I_VX, I_VY, I_VZ = 3, 4, 5  # velocity NED, m/s
I_QW, I_QX, I_QY, I_QZ = 6, 7, 8, 9  # attitude quaternion body->NED
I_P, I_Q, I_R = 10, 11, 12  # body rates FRD, rad/s
I_W0, I_W1, I_W2, I_W3 = 13, 14, 15, 16  # motor speeds, normalised 0..1 (omega / omega_max)
I_AX, I_AY, I_AZ = 17, 18, 19  # acceleration NED of the last step, m/s^2 (coordinate accel, incl. contact)
STATE_LEN = 20

State = tuple  # tuple[float, ...] of STATE_LEN floats


@dataclass(frozen=True, slots=True)
class QuadParams:
    """Physical constants of a ~1.3 kg quad-X (F450-class, 10" props). Units in the names."""

    mass_kg: float = 1.3
    arm_length_m: float = 0.225  # centre to motor axis
    inertia_kg_m2: tuple[float, float, float] = (0.014, 0.014, 0.026)  # Ixx, Iyy, Izz (FRD)
    motor_tau_s: float = 0.03  # first-order lag of rotor speed
    max_thrust_per_motor_n: float = 7.0  # at omega_max (thrust-to-weight ~2.2)
    k_drag_torque: float = 0.016  # rotor reaction torque / thrust, N m per N
    drag_linear: tuple[float, float, float] = (0.25, 0.25, 0.10)  # body-frame linear (rotor) drag, N per m/s
    drag_quadratic: float = 0.03  # isotropic quadratic drag, N per (m/s)^2
    ground_friction_tau_s: float = 0.08  # horizontal sliding decays with this time const.
    current_k_a: float = 0.53  # motor current = k * thrust^1.5, A per N^1.5
    current_idle_a: float = 0.5  # avionics draw, A

    @property
    def inertia(self) -> tuple[float, float, float]:
        """Alias of `inertia_kg_m2` (Ixx, Iyy, Izz)."""
        return self.inertia_kg_m2

    @property
    def weight_n(self) -> float:
        return self.mass_kg * GRAVITY_M_S2

    @property
    def hover_thrust_fraction(self) -> float:
        """Collective thrust / maximum thrust needed to hover (0..1)."""
        return self.weight_n / (4.0 * self.max_thrust_per_motor_n)


# Motor geometry factors: roll torque = d * sum(ROLL_SIGN * T), pitch = d * sum(PITCH_SIGN * T),
# yaw = k * sum(YAW_SIGN * T) with d = arm / sqrt(2) (FRD: thrust along -z, torque = r x F).
ROLL_SIGN = (-1.0, 1.0, 1.0, -1.0)
PITCH_SIGN = (1.0, -1.0, 1.0, -1.0)
YAW_SIGN = (1.0, 1.0, -1.0, -1.0)


def initial_state(pos_ned_m=(0.0, 0.0, 0.0), yaw_rad: float = 0.0) -> State:
    """Level, at rest, motors stopped. A position below ground (z > 0) is lifted to z = 0."""
    x, y, z = (float(v) for v in pos_ned_m)
    h = 0.5 * float(yaw_rad)
    return (
        x,
        y,
        min(z, 0.0),
        0.0,
        0.0,
        0.0,
        math.cos(h),
        0.0,
        0.0,
        math.sin(h),
        0.0,
        0.0,
        0.0,
        0.0,
        0.0,
        0.0,
        0.0,
        0.0,
        0.0,
        0.0,
    )


def make_step(params: QuadParams, dt_s: float) -> Callable[[State, tuple, tuple, tuple], State]:
    """Build the physics step `step(x, motor_cmd, wind_ned_m_s, motor_eff) -> x'` for one `dt_s`.

    `motor_cmd` are four commanded normalised rotor speeds (clamped to 0..1), `wind_ned_m_s` the air
    velocity, `motor_eff` four thrust multipliers (1 healthy, 0 failed). The returned function is pure: the
    same inputs always give the same output; constants are bound once here so the call is cheap.
    """
    if not dt_s > 0:
        raise ValueError(f"dt_s must be > 0, got {dt_s!r}")
    m = params.mass_kg
    inv_m = 1.0 / m
    ixx, iyy, izz = params.inertia_kg_m2
    inv_ixx, inv_iyy, inv_izz = 1.0 / ixx, 1.0 / iyy, 1.0 / izz
    d = params.arm_length_m / math.sqrt(2.0)
    kq = params.k_drag_torque
    tmax = params.max_thrust_per_motor_n
    a_m = 1.0 - math.exp(-dt_s / params.motor_tau_s)
    cx, cy, cz = params.drag_linear
    cq = params.drag_quadratic
    g = GRAVITY_M_S2
    dt = float(dt_s)
    hdt = 0.5 * dt
    fric = math.exp(-dt / params.ground_friction_tau_s)
    sqrt = math.sqrt

    def step(x: State, u: tuple, wind: tuple, eff: tuple) -> State:
        (px, py, pz, vx, vy, vz, qw, qx, qy, qz, p, q, r, w0, w1, w2, w3, _ax, _ay, _az) = x
        u0, u1, u2, u3 = u
        # Motors: saturate the command, exact first-order lag on rotor speed.
        u0 = 0.0 if u0 < 0.0 else (1.0 if u0 > 1.0 else u0)
        u1 = 0.0 if u1 < 0.0 else (1.0 if u1 > 1.0 else u1)
        u2 = 0.0 if u2 < 0.0 else (1.0 if u2 > 1.0 else u2)
        u3 = 0.0 if u3 < 0.0 else (1.0 if u3 > 1.0 else u3)
        w0 += a_m * (u0 - w0)
        w1 += a_m * (u1 - w1)
        w2 += a_m * (u2 - w2)
        w3 += a_m * (u3 - w3)
        e0, e1, e2, e3 = eff
        t0 = tmax * w0 * w0 * e0
        t1 = tmax * w1 * w1 * e1
        t2 = tmax * w2 * w2 * e2
        t3 = tmax * w3 * w3 * e3
        f = t0 + t1 + t2 + t3
        tl = d * (-t0 + t1 + t2 - t3)
        tm = d * (t0 - t1 + t2 - t3)
        tn = kq * (t0 + t1 - t2 - t3)

        # Rotation matrix body->world from the quaternion.
        xx, yy, zz = qx * qx, qy * qy, qz * qz
        xy, xz, yz = qx * qy, qx * qz, qy * qz
        wx, wy, wz = qw * qx, qw * qy, qw * qz
        r00 = 1.0 - 2.0 * (yy + zz)
        r01 = 2.0 * (xy - wz)
        r02 = 2.0 * (xz + wy)
        r10 = 2.0 * (xy + wz)
        r11 = 1.0 - 2.0 * (xx + zz)
        r12 = 2.0 * (yz - wx)
        r20 = 2.0 * (xz - wy)
        r21 = 2.0 * (yz + wx)
        r22 = 1.0 - 2.0 * (xx + yy)

        # Aerodynamic drag on the air-relative velocity: linear in body axes (rotor drag), quadratic in world.
        an = vx - wind[0]
        ae = vy - wind[1]
        ad = vz - wind[2]
        ub = r00 * an + r10 * ae + r20 * ad
        vb = r01 * an + r11 * ae + r21 * ad
        wb = r02 * an + r12 * ae + r22 * ad
        fbx, fby, fbz = -cx * ub, -cy * vb, -cz * wb - f
        sp = sqrt(an * an + ae * ae + ad * ad) * cq
        ax = (r00 * fbx + r01 * fby + r02 * fbz - sp * an) * inv_m
        ay = (r10 * fbx + r11 * fby + r12 * fbz - sp * ae) * inv_m
        az = (r20 * fbx + r21 * fby + r22 * fbz - sp * ad) * inv_m + g

        # Rotational dynamics with the gyroscopic term: I w' = tau - w x I w.
        p += dt * (tl - (izz - iyy) * q * r) * inv_ixx
        q += dt * (tm - (ixx - izz) * p * r) * inv_iyy
        r += dt * (tn - (iyy - ixx) * p * q) * inv_izz
        # Attitude: q' = 0.5 q (x) (0, p, q, r), then renormalise.
        nqw = qw + hdt * (-qx * p - qy * q - qz * r)
        nqx = qx + hdt * (qw * p + qy * r - qz * q)
        nqy = qy + hdt * (qw * q - qx * r + qz * p)
        nqz = qz + hdt * (qw * r + qx * q - qy * p)
        n = 1.0 / sqrt(nqw * nqw + nqx * nqx + nqy * nqy + nqz * nqz)
        qw, qx, qy, qz = nqw * n, nqx * n, nqy * n, nqz * n

        # Translation: trapezoidal position update (exact for constant acceleration).
        px += (vx + hdt * ax) * dt
        py += (vy + hdt * ay) * dt
        pz += (vz + hdt * az) * dt
        vx += ax * dt
        vy += ay * dt
        vz += az * dt

        if pz >= 0.0:
            # Ground contact: no penetration, perfectly inelastic (no bounce). While the ground carries weight
            # (net force pushes down) it also stops sliding (friction), levels the airframe and damps yaw.
            pz = 0.0
            if vz > 0.0:
                vz = 0.0
            if az > 0.0:
                az = 0.0
                vx *= fric
                vy *= fric
                yaw = math.atan2(2.0 * (qw * qz + qx * qy), 1.0 - 2.0 * (qy * qy + qz * qz))
                qw, qx, qy, qz = math.cos(0.5 * yaw), 0.0, 0.0, math.sin(0.5 * yaw)
                p = 0.0
                q = 0.0
                r *= fric
        return (px, py, pz, vx, vy, vz, qw, qx, qy, qz, p, q, r, w0, w1, w2, w3, ax, ay, az)

    return step


def motor_thrusts_n(x: State, params: QuadParams, eff=(1.0, 1.0, 1.0, 1.0)) -> tuple[float, float, float, float]:
    """Thrust of each motor for state `x`, N."""
    tmax = params.max_thrust_per_motor_n
    return tuple(tmax * x[I_W0 + i] ** 2 * eff[i] for i in range(4))


def motor_current_a(thrusts_n, params: QuadParams) -> float:
    """Total current estimate from momentum theory (power ~ thrust^1.5), A. Hover of the default ~ 12 A."""
    return params.current_idle_a + params.current_k_a * sum(max(t, 0.0) ** 1.5 for t in thrusts_n)


class NormalBatch:
    """Standard-normal samples served one float at a time from batches drawn from an injected Generator.

    Drawing 1024 at a time and converting to a Python list makes each sample ~50 ns instead of ~1 us.
    """

    __slots__ = ("_rng", "_size", "_buf", "_i")

    def __init__(self, rng: np.random.Generator, size: int = 1024) -> None:
        self._rng = rng
        self._size = int(size)
        self._buf: list[float] = []
        self._i = 0

    def next(self) -> float:
        i = self._i
        if i >= len(self._buf):
            self._buf = self._rng.standard_normal(self._size).tolist()
            i = 0
        self._i = i + 1
        return self._buf[i]


def default_gust_m_s(steady_ned_m_s) -> float:
    """The one default gust strength of `brainpilot sim --gust` and `brainpilot experiment runway --gust`: a third
    of the steady wind speed (so no gusts in calm air; the paper experiment's tables were made with it)."""
    return math.sqrt(sum(w * w for w in steady_ned_m_s)) / 3.0


class WindModel:
    """Steady wind plus gusts: per-axis first-order Gauss-Markov noise (Dryden-like low-pass turbulence).

    `gust_m_s` is the RMS of each horizontal gust component (vertical is half of it), `tau_s` the gust
    correlation time (Dryden's L / V, ~2 s at low altitude and speed). Update it at any rate with `step(dt_s)`.
    """

    __slots__ = ("steady_ned_m_s", "gust_m_s", "tau_s", "_noise", "_g")

    def __init__(
        self, rng: np.random.Generator, steady_ned_m_s=(0.0, 0.0, 0.0), gust_m_s: float = 0.0, tau_s: float = 2.0
    ) -> None:
        self._noise = NormalBatch(rng)
        self.steady_ned_m_s = (0.0, 0.0, 0.0)
        self.gust_m_s = 0.0
        self.tau_s = float(tau_s)
        self._g = [0.0, 0.0, 0.0]
        self.set(steady_ned_m_s, gust_m_s)

    def set(self, steady_ned_m_s=(0.0, 0.0, 0.0), gust_m_s: float = 0.0) -> None:
        steady = tuple(float(v) for v in steady_ned_m_s)
        if len(steady) != 3 or not all(math.isfinite(v) for v in steady):
            raise ValueError(f"steady wind must be 3 finite numbers (N, E, D m/s), got {steady_ned_m_s!r}")
        gust = float(gust_m_s)
        if not (math.isfinite(gust) and gust >= 0.0):
            raise ValueError(f"gust_m_s must be a finite number >= 0, got {gust_m_s!r}")
        self.steady_ned_m_s = steady
        self.gust_m_s = gust
        if gust == 0.0:
            self._g = [0.0, 0.0, 0.0]

    def current(self) -> tuple[float, float, float]:
        """Wind velocity NED now (steady + gust state), m/s, without advancing."""
        g = self._g
        sn, se, sd = self.steady_ned_m_s
        return sn + g[0], se + g[1], sd + g[2]

    def step(self, dt_s: float) -> tuple[float, float, float]:
        """Advance the gust filters by `dt_s` and return the wind velocity NED, m/s."""
        sn, se, sd = self.steady_ned_m_s
        sigma = self.gust_m_s
        if sigma == 0.0:
            return sn, se, sd
        a = math.exp(-dt_s / self.tau_s)
        b = math.sqrt(1.0 - a * a)
        g = self._g
        nxt = self._noise.next
        g[0] = a * g[0] + b * sigma * nxt()
        g[1] = a * g[1] + b * sigma * nxt()
        g[2] = a * g[2] + b * 0.5 * sigma * nxt()
        return sn + g[0], se + g[1], sd + g[2]
