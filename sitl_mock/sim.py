"""The in-process stepped simulator: dynamics + estimator + control cascade + wind + land detector.

Owns simulated time (`t_s`, advanced only by `step`) and the composition of `sitl_mock.dynamics` and
`sitl_mock.control`; it is what the mode logic (`sitl_mock.autopilot`) and the MAVLink endpoint drive.
Must not do I/O or read a wall clock. All randomness comes from one injected `np.random.Generator` (or
`seed`), split into independent streams for wind, for the estimator's errors (drawn at the outer-loop rate)
and for the reported attitude/rate noise (drawn per `measured()` call), so the flown trajectory does not
depend on how often telemetry is sampled.

The controller's outer loop flies on `sitl_mock.estimator.Estimator`'s position/velocity (latency + wandering
bias + white noise, `sensor_noise` scales the errors, `estimator_delay_s` the latency; both 0 = fly on the
truth), and `measured()` reports that same estimate; `state()` is the ground truth.

Rates: physics and the attitude/rate loops run at `physics_hz` (250 default, 500 supported); the
position/velocity loop and the wind/gust update run at `outer_hz` (50 default, like PX4's mc_pos_control),
i.e. every `physics_hz // outer_hz` steps. The land detector also runs at `outer_hz`.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import cast

import numpy as np

from gcs.core.angles import euler_to_quat_wxyz, quat_wxyz_to_euler, wrap_pi
from sitl_mock import dynamics as dyn
from sitl_mock.control import Controller, Gains, Limits, Target, sanitize
from sitl_mock.dynamics import GRAVITY_M_S2, QuadParams, WindModel
from sitl_mock.estimator import Estimator

__all__ = ["GRAVITY_M_S2", "Gains", "Limits", "QuadParams", "Simulator", "Target", "TrueState"]

_MOTORS_OFF = (0.0, 0.0, 0.0, 0.0)
LAND_DETECT_S = 0.5  # conditions must hold this long (PX4 land detector ~0.3-1 s per stage)
LAND_MAX_ALT_M = 0.05  # "on/near ground": height above ground
LAND_MAX_VZ_M_S = 0.3  # vertical speed
LAND_MAX_THRUST_OF_WEIGHT = 0.9  # total thrust below this fraction of the weight


@dataclass(frozen=True, slots=True)
class TrueState:
    """Vehicle state, local NED / body FRD. `motor_speeds` are normalised rotor speeds 0..1."""

    t_s: float
    pos_ned_m: tuple[float, float, float]
    vel_ned_m_s: tuple[float, float, float]
    acc_ned_m_s2: tuple[float, float, float]
    quat_wxyz: tuple[float, float, float, float]
    roll_rad: float
    pitch_rad: float
    yaw_rad: float
    rates_frd_rad_s: tuple[float, float, float]
    motor_speeds: tuple[float, float, float, float]
    on_ground: bool


class Simulator:
    """Quadrotor + PX4-like controller, advanced in fixed physics steps of `dt_s` by `step(n)`.

    Public attributes: `t_s` (simulated time, s), `dt_s`, `outer_dt_s`, `physics_hz`, `params`,
    `limits` and `gains` (assign `dataclasses.replace` copies; read at the next outer tick), `motors_armed`
    (False: motors spin down, the vehicle sits or falls; True: the controller drives them, or idle without a
    target), `landed` (land detector: within 5 cm of the ground, |vz| < 0.3 m/s and thrust < 90 % of the
    weight for 0.5 s; true at reset on the ground).

    `sensor_noise` scales the estimator's errors (1 = realistic default, 0 = none); `estimator_delay_s` is its
    latency (default 60 ms); `pos_noise_m` / `vel_noise_m_s` its white-noise part (horizontal; vertical 1.5x).
    """

    # set by reset(), read before it in this file's order
    _target: Target | None
    _eff: tuple[float, float, float, float]

    def __init__(
        self,
        params: QuadParams = QuadParams(),
        limits: Limits = Limits(),
        gains: Gains = Gains(),
        physics_hz: int = 250,
        rng: np.random.Generator | None = None,
        seed: int = 0,
        pos_noise_m: float = 0.01,
        vel_noise_m_s: float = 0.01,
        att_noise_rad: float = 0.002,
        outer_hz: int = 50,
        sensor_noise: float = 1.0,
        estimator_delay_s: float = 0.06,
    ) -> None:
        physics_hz = int(physics_hz)
        if physics_hz < 100:
            raise ValueError(f"physics_hz must be >= 100, got {physics_hz}")
        if not 1 <= outer_hz <= physics_hz:
            raise ValueError(f"outer_hz must be in 1..physics_hz, got {outer_hz}")
        self.params = params
        self.limits = limits
        self.physics_hz = physics_hz
        self.dt_s = 1.0 / physics_hz
        self.outer_every = max(1, round(physics_hz / outer_hz))
        self.outer_dt_s = self.outer_every * self.dt_s
        rng = rng if rng is not None else np.random.default_rng(seed)
        wind_seed, noise_seed = rng.integers(0, 2**63 - 1, size=2)
        self._wind = WindModel(np.random.default_rng(int(wind_seed)))
        self._noise = dyn.NormalBatch(np.random.default_rng(int(noise_seed)))
        est_seed = int(rng.integers(0, 2**63 - 1))
        self.sensor_noise = float(sensor_noise)
        self.pos_noise_m = float(pos_noise_m)
        self.vel_noise_m_s = float(vel_noise_m_s)
        self.att_noise_rad = float(att_noise_rad)
        self._est = Estimator(
            np.random.default_rng(est_seed),
            self.outer_every / physics_hz,
            scale=self.sensor_noise,
            delay_s=float(estimator_delay_s),
            pos_white_m=(self.pos_noise_m, 1.5 * self.pos_noise_m),
            vel_white_m_s=self.vel_noise_m_s,
        )
        self._since_tick = 0
        self._dyn = dyn.make_step(params, self.dt_s)
        self._ctrl = Controller(params, gains, self.dt_s, self.outer_every)
        self.motors_armed = False
        self._state: TrueState | None = None  # state() of the dynamics tuple `_state_x`
        self._state_x: tuple | None = None
        self.reset()

    # ------------------------------------------------------------------------------------------ settings
    @property
    def gains(self) -> Gains:
        return self._ctrl.gains

    @gains.setter
    def gains(self, g: Gains) -> None:
        self._ctrl.gains = g

    @property
    def controller(self) -> Controller:
        """The cascade (read its `vel_sp_ned`, `acc_sp_ned`, `q_sp`, `thrust_sp_n` for logging)."""
        return self._ctrl

    @property
    def target(self) -> Target | None:
        return self._target

    def set_target(self, target: Target | None) -> None:
        """New setpoint (NaN fields unset); None = motors at idle while armed.

        Cheap enough to call every physics step. The outer loop reads it at its next tick (like PX4's
        position controller reading the latest trajectory setpoint), immediately when coming from None.
        """
        if target is not None and not isinstance(target, Target):
            raise TypeError(f"target must be a Target or None, got {type(target).__name__}")
        if target is None:
            self._target = None
            return
        if self._target is None:
            self._outer_due = True  # from idle: run the outer loop at the very next step
        self._target = sanitize(target)  # otherwise picked up at the next outer tick (<= 1/outer_hz later)

    def set_wind(self, steady_ned_m_s=(0.0, 0.0, 0.0), gust_m_s: float = 0.0) -> None:
        """Steady wind (air velocity NED, m/s) plus gusts with RMS `gust_m_s` per horizontal axis."""
        self._wind.set(steady_ned_m_s, gust_m_s)
        self._wind_now = self._wind.current()

    @property
    def wind_ned_m_s(self) -> tuple[float, float, float]:
        """The wind acting now (steady + gust), m/s."""
        return self._wind_now

    def fail_motor(self, index: int, efficiency: float = 0.0) -> None:
        """Scale motor `index`'s thrust (and torque) by `efficiency` (0 = dead, 1 = healthy)."""
        if not 0 <= int(index) < 4:
            raise ValueError(f"motor index must be 0..3, got {index!r}")
        if not math.isfinite(float(efficiency)):
            raise ValueError(f"motor efficiency must be a finite number in 0..1, got {efficiency!r}")
        e = list(self._eff)
        e[int(index)] = max(0.0, min(1.0, float(efficiency)))
        self._eff = cast(tuple[float, float, float, float], tuple(e))

    def reset(self, pos_ned_m=(0.0, 0.0, 0.0), yaw_rad: float = 0.0) -> None:
        """Vehicle at rest, level, motors stopped, at `pos_ned_m` (z > 0 is lifted to the ground); time 0.

        Clears the target, the integrators and motor failures; `motors_armed`, limits, gains and wind stay.
        """
        pos = tuple(float(v) for v in pos_ned_m)
        if len(pos) != 3 or not all(math.isfinite(v) for v in pos) or not math.isfinite(float(yaw_rad)):
            raise ValueError(f"reset needs a finite 3-vector position and yaw, got {pos_ned_m!r}, {yaw_rad!r}")
        self._x = dyn.initial_state(pos, yaw_rad)
        self.t_s = 0.0
        self._steps = 0
        self._k = 0
        self._target = None
        self._outer_due = True
        self._eff = (1.0, 1.0, 1.0, 1.0)
        self._wind_now = self._wind.steady_ned_m_s
        self._ctrl.reset(float(yaw_rad))
        self._est.reset(self._x)
        self._since_tick = 0
        on_ground = self._x[dyn.I_PZ] >= 0.0
        self._land_timer_s = LAND_DETECT_S if on_ground else 0.0
        self.landed = on_ground

    # ------------------------------------------------------------------------------------------ stepping
    def step(self, n: int = 1) -> None:
        """Advance `n` physics steps of `dt_s` (one call with a large `n` saves ~1 us per step of call overhead)."""
        n = int(n)
        x = self._x
        dstep = self._dyn
        every = self.outer_every
        k = self._k
        if self._outer_due:
            self._outer_due = False
            k = 0
        # Arming and the target only change between calls, so the motor source is chosen once.
        if not self.motors_armed:
            inner, fixed = None, _MOTORS_OFF
        elif self._target is None:
            u = self._ctrl.gains.idle_motor_speed
            inner, fixed = None, (u, u, u, u)
        else:
            inner, fixed = self._ctrl.inner, None
        eff = self._eff
        wind = self._wind_now
        for _ in range(n):
            if k == 0:
                self._x = x
                wind = self._wind_now = self._wind.step(self.outer_dt_s)
                self._outer(x)
            k += 1
            if k == every:
                k = 0
            x = dstep(x, fixed if inner is None else inner(x), wind, eff)  # type: ignore[arg-type]  # fixed when inner is None
        self._x = x
        self._k = k
        if n > 0:
            self._since_tick = k if k else every
        self._steps += n
        self.t_s = self._steps * self.dt_s

    def _outer(self, x) -> None:
        """Outer-rate work: controller outer loop, land detector."""
        ctrl = self._ctrl
        on_ground = x[dyn.I_PZ] >= 0.0
        est = self._est
        xe = x if est.exact else (*est.update(x), x[6], x[7], x[8], x[9])
        if not self.motors_armed:
            ctrl.reset(self._yaw(x))
        elif self._target is not None:
            ctrl.outer(xe, self._target, self.limits, on_ground)
            if on_ground:
                ctrl.reset_rates()
        else:
            ctrl.reset(self._yaw(x))
        # Land detector.
        e0, e1, e2, e3 = self._eff
        thrust = self.params.max_thrust_per_motor_n * (
            x[13] * x[13] * e0 + x[14] * x[14] * e1 + x[15] * x[15] * e2 + x[16] * x[16] * e3
        )
        low = (
            x[dyn.I_PZ] > -LAND_MAX_ALT_M
            and abs(x[dyn.I_VZ]) < LAND_MAX_VZ_M_S
            and thrust < LAND_MAX_THRUST_OF_WEIGHT * self.params.weight_n
        )
        if low:
            self._land_timer_s += self.outer_dt_s
        else:
            self._land_timer_s = 0.0
        self.landed = self._land_timer_s >= LAND_DETECT_S - 1e-9

    @staticmethod
    def _yaw(x) -> float:
        qw, qx, qy, qz = x[6:10]
        return math.atan2(2.0 * (qw * qz + qx * qy), 1.0 - 2.0 * (qy * qy + qz * qz))

    # ------------------------------------------------------------------------------------------ read-out
    @property
    def on_ground(self) -> bool:
        """Touching the ground (z at 0)."""
        return self._x[dyn.I_PZ] >= 0.0

    @property
    def state_tuple(self) -> tuple:
        """The raw dynamics state (see `sitl_mock.dynamics.I_*`)."""
        return self._x

    def state(self) -> TrueState:
        """Ground truth (built once per physics step: the mode logic and several telemetry streams read it)."""
        x = self._x
        cached = self._state
        if cached is not None and self._state_x is x and cached.t_s == self.t_s:
            return cached
        roll, pitch, yaw = quat_wxyz_to_euler(*x[6:10])
        self._state_x = x
        self._state = TrueState(
            self.t_s,
            tuple(x[0:3]),
            tuple(x[3:6]),
            tuple(x[17:20]),
            tuple(x[6:10]),
            roll,
            pitch,
            yaw,
            tuple(x[10:13]),
            tuple(x[13:17]),
            x[dyn.I_PZ] >= 0.0,
        )
        return self._state

    @property
    def estimator(self) -> Estimator:
        """The position/velocity estimator the outer loop flies on."""
        return self._est

    def measured(self) -> TrueState:
        """What the autopilot believes (what telemetry reports): the estimator's position and velocity
        (extrapolated along the estimated velocity since its last outer-rate update), attitude and rates with
        small Gaussian noise (its own RNG stream: reading does not change the flight), acceleration truth +
        noise. With `sensor_noise=0, estimator_delay_s=0` position and velocity are the truth."""
        s = self.state()
        nx = self._noise.next
        sa = self.att_noise_rad * self.sensor_noise
        sv = self.vel_noise_m_s * self.sensor_noise
        est = self._est
        if est.exact:
            pos, vel = s.pos_ned_m, s.vel_ned_m_s
        else:
            vel = est.vel_ned_m_s
            h = self._since_tick * self.dt_s
            p = est.pos_ned_m
            pos = (p[0] + h * vel[0], p[1] + h * vel[1], p[2] + h * vel[2])
        acc = tuple(v + 5.0 * sv * nx() for v in s.acc_ned_m_s2)
        roll = s.roll_rad + sa * nx()
        pitch = s.pitch_rad + sa * nx()
        yaw = wrap_pi(s.yaw_rad + sa * nx())
        rates = tuple(v + 5.0 * sa * nx() for v in s.rates_frd_rad_s)
        return TrueState(
            s.t_s,
            pos,
            vel,
            acc,  # type: ignore[arg-type]  # tuple() of a 3-vector's generator: a 3-tuple
            euler_to_quat_wxyz(roll, pitch, yaw),
            roll,
            pitch,
            yaw,
            rates,  # type: ignore[arg-type]  # tuple() of a 3-vector's generator: a 3-tuple
            s.motor_speeds,
            s.on_ground,
        )

    @property
    def motor_thrusts_n(self) -> tuple[float, float, float, float]:
        return dyn.motor_thrusts_n(self._x, self.params, self._eff)

    @property
    def current_a(self) -> float:
        """Total current estimate for the battery model, A (hover ~12 A, armed idle ~0.6 A, disarmed 0.5 A)."""
        return dyn.motor_current_a(self.motor_thrusts_n, self.params)

    @property
    def thrust_fraction(self) -> float:
        """Collective thrust / maximum collective thrust, 0..1 (hover ~0.46)."""
        return sum(self.motor_thrusts_n) / (4.0 * self.params.max_thrust_per_motor_n)
