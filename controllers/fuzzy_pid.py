"""The paper's assistant: an outer-loop position controller (north, east, down) whose output is a velocity
setpoint for the autopilot, with fuzzy-adapted PID gains, plus the same loop with fixed gains for comparison.

Per axis: e = reference - position (m), ec = its rate = reference velocity - velocity (m/s). Quantisation
factors ke = 3 / e_max and kec = 3 / ec_max map them onto the fuzzy universe [-3, 3]; the tuner of
`controllers.fuzzy` gives (dKp, dKi, dKd) and Kp = Kp0 + alpha_p dKp, Ki = Ki0 + alpha_i dKi,
Kd = Kd0 + alpha_d dKd, each kept >= 0. Command: vel = reference velocity (feed-forward) + PID(e), the
horizontal and vertical speeds limited; acc = the reference acceleration (centripetal on arcs) as
feed-forward; yaw = the path heading (the autopilot holds yaw itself). The derivative uses the measured
velocity, so no position differencing. Hand-over (`reseed`) is bumpless: the next command equals the applied
one, and the difference to the PID's own command is an offset that decays with `bumpless_tau_s` (a leaky
re-seeded integrator: a plain re-seeded integral with the small Ki the fuzzy rules give at large errors
would hold the vehicle off the track for a minute). Pure: no I/O, no clock.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, replace
from typing import cast

from controllers.fuzzy import GainTuner
from controllers.pid import Pid, PidGains, PidLimits, PidState, PidTerms
from controllers.trajectory import Reference
from gcs.core.types import Vec3

# per axis (north, east, down); built with tuple(... for k in range(3)), which mypy sees as tuple[X, ...]
Axes3 = tuple[PidState, PidState, PidState]
Gains3 = tuple[PidGains, PidGains, PidGains]

AXES = ("n", "e", "d")


@dataclass(frozen=True, slots=True)
class AxisConfig:
    """Base gains (velocity m/s per m of error etc.), fuzzy scalings and the limits of one axis."""

    base: PidGains = PidGains(kp=1.5, ki=0.1, kd=0.1)
    alpha_p: float = 0.3  # Kp = Kp0 + alpha_p * dKp, dKp in [-3, 3]
    alpha_i: float = 0.05
    alpha_d: float = 0.03
    e_max_m: float = 0.3  # |e| that maps onto the edge of the universe (ke = 3 / e_max)
    ec_max_m_s: float = 0.5  # |ec| that maps onto the edge (kec = 3 / ec_max)
    correction_max_m_s: float = 2.0  # limit of the PID part of the velocity command
    integral_max_m_s: float = 1.0  # limit of the integral term

    @property
    def ke(self) -> float:
        return 3.0 / self.e_max_m

    @property
    def kec(self) -> float:
        return 3.0 / self.ec_max_m_s


@dataclass(frozen=True, slots=True)
class PositionControllerConfig:
    horizontal: AxisConfig = AxisConfig()
    vertical: AxisConfig = AxisConfig(base=PidGains(kp=1.0, ki=0.1, kd=0.05), correction_max_m_s=1.5)
    max_speed_xy_m_s: float = 8.0
    max_speed_z_m_s: float = 2.0
    velocity_feedforward: bool = True
    acceleration_feedforward: bool = True
    d_filter_tau_s: float = 0.05
    bumpless_tau_s: float = 1.0  # the hand-over offset decays with this time constant


@dataclass(frozen=True, slots=True)
class VelocityCommand:
    """What the outer loop asks of the autopilot's velocity loop (NED)."""

    vel_ned_m_s: Vec3
    acc_ned_m_s2: Vec3 | None = None
    yaw_rad: float | None = None
    yaw_rate_rad_s: float | None = None


@dataclass(frozen=True, slots=True)
class PositionControllerState:
    axes: Axes3 = (PidState(), PidState(), PidState())
    gains: Gains3 | None = None  # gains used at the last step
    last_error_m: Vec3 = (0.0, 0.0, 0.0)
    last_ref_vel_m_s: Vec3 = (0.0, 0.0, 0.0)
    bump_m_s: Vec3 = (0.0, 0.0, 0.0)  # hand-over offset, decaying with bumpless_tau_s
    steps: int = 0


def limit_velocity(vel: Vec3, max_xy_m_s: float, max_z_m_s: float) -> Vec3:
    """Scale the horizontal part to at most max_xy and clip the vertical part to +-max_z."""
    n, e, d = vel
    h = math.hypot(n, e)
    if h > max_xy_m_s > 0:
        k = max_xy_m_s / h
        n, e = n * k, e * k
    elif max_xy_m_s <= 0:
        n = e = 0.0
    return n, e, min(max(d, -max_z_m_s), max_z_m_s)


class _PositionController:
    """Shared machinery of the fuzzy and the fixed-gain controllers; subclasses choose the gains."""

    name = "position"

    def __init__(self, config: PositionControllerConfig = PositionControllerConfig()) -> None:
        self.config = config
        self.axis_config = (config.horizontal, config.horizontal, config.vertical)
        self.pids = tuple(
            Pid(
                a.base,
                PidLimits(-a.correction_max_m_s, a.correction_max_m_s, -a.integral_max_m_s, a.integral_max_m_s),
                config.d_filter_tau_s,
            )
            for a in self.axis_config
        )

    def initial_state(self) -> PositionControllerState:
        return PositionControllerState()

    def gains_for(self, e: Vec3, ec: Vec3) -> tuple[Gains3, dict]:
        return cast(Gains3, tuple(a.base for a in self.axis_config)), {}

    def step(
        self, state: PositionControllerState, ref: Reference, pos_ned_m: Vec3, vel_ned_m_s: Vec3, dt_s: float
    ) -> tuple[PositionControllerState, VelocityCommand, dict]:
        cfg = self.config
        e = cast(Vec3, tuple(ref.pos_ned_m[k] - pos_ned_m[k] for k in range(3)))
        ec = cast(Vec3, tuple(ref.vel_ned_m_s[k] - vel_ned_m_s[k] for k in range(3)))
        gains, extra = self.gains_for(e, ec)
        new_axes, outs, terms = [], [], []
        for k in range(3):
            # setpoint 0 on measurement (pos - ref): derivative = d(error)/dt = ref vel - vel, measured
            s, u, t = self.pids[k].step(
                state.axes[k], 0.0, -e[k], dt_s, gains_override=gains[k], measurement_rate=-ec[k]
            )
            new_axes.append(s)
            outs.append(u)
            terms.append(t)
        ff = ref.vel_ned_m_s if cfg.velocity_feedforward else (0.0, 0.0, 0.0)
        bump = state.bump_m_s
        vel = limit_velocity(
            cast(Vec3, tuple(ff[k] + outs[k] + bump[k] for k in range(3))), cfg.max_speed_xy_m_s, cfg.max_speed_z_m_s
        )
        decay = math.exp(-dt_s / cfg.bumpless_tau_s) if cfg.bumpless_tau_s > 0 else 0.0
        bump = cast(Vec3, tuple(b * decay if abs(b * decay) > 1e-6 else 0.0 for b in bump))
        acc = ref.acc_ned_m_s2 if cfg.acceleration_feedforward else None
        cmd = VelocityCommand(vel, acc, ref.yaw_rad, ref.yaw_rate_rad_s)
        new = PositionControllerState(
            cast(Axes3, tuple(new_axes)), cast(Gains3, tuple(gains)), e, ref.vel_ned_m_s, bump, state.steps + 1
        )
        diag = {
            "kp": tuple(g.kp for g in gains),
            "ki": tuple(g.ki for g in gains),
            "kd": tuple(g.kd for g in gains),
            "e": e,
            "ec": ec,
            "p": tuple(t.p for t in terms),
            "i": tuple(t.i for t in terms),
            "d": tuple(t.d for t in terms),
            "terms": tuple(terms),
            **extra,
        }
        return new, cmd, diag

    def reseed(
        self,
        state: PositionControllerState,
        applied_vel_ned_m_s: Vec3,
        ref: Reference | None = None,
        pos_ned_m: Vec3 | None = None,
        vel_ned_m_s: Vec3 | None = None,
    ) -> PositionControllerState:
        """Bumpless hand-over: the next command continues from the applied velocity, then converges (tau).

        With `ref`, `pos_ned_m` and `vel_ned_m_s` (the values the next `step` will see) the match is exact;
        without them the last step's error, reference velocity and gains are used.
        """
        axes = list(state.axes)
        if ref is not None and pos_ned_m is not None and vel_ned_m_s is not None:
            err = cast(Vec3, tuple(ref.pos_ned_m[k] - pos_ned_m[k] for k in range(3)))
            ec = cast(Vec3, tuple(ref.vel_ned_m_s[k] - vel_ned_m_s[k] for k in range(3)))
            vref = ref.vel_ned_m_s
            gains, _ = self.gains_for(err, ec)
            # the derivative the next step will see (measured rate, see `step`)
            axes = [replace(a, d_filtered=ec[k], prev_measurement=-err[k]) for k, a in enumerate(axes)]
        else:
            err, vref = state.last_error_m, state.last_ref_vel_m_s
            gains = state.gains or cast(Gains3, tuple(a.base for a in self.axis_config))
        if not self.config.velocity_feedforward:
            vref = (0.0, 0.0, 0.0)
        # The integrals restart from zero (while another holder flew they integrated errors that are not
        # the assistant's) and the whole difference to the applied command becomes an offset that decays
        # with bumpless_tau_s: the output is continuous, and no hand-over error is left stored in an
        # integrator to hold the vehicle off the track (a re-seeded integral with small Ki decays only slowly).
        new_axes = cast(Axes3, tuple(replace(axes[k], integral=0.0) for k in range(3)))
        bump = []
        for k in range(3):
            pid_out = gains[k].kp * err[k] + gains[k].kd * new_axes[k].d_filtered
            lim = self.pids[k].limits
            pid_out = min(max(pid_out, lim.out_min), lim.out_max)
            bump.append(applied_vel_ned_m_s[k] - vref[k] - pid_out)
        return replace(state, axes=new_axes, bump_m_s=cast(Vec3, tuple(bump)))


class FixedPositionController(_PositionController):
    """The same outer loop with the base gains held fixed (the comparison the paper's claim needs)."""

    name = "fixed"


class FuzzyPositionController(_PositionController):
    """The paper's fuzzy-adaptive PID outer loop."""

    name = "fuzzy"

    def __init__(
        self, config: PositionControllerConfig = PositionControllerConfig(), tuner: GainTuner | None = None
    ) -> None:
        super().__init__(config)
        self.tuner = tuner or GainTuner.paper()

    def gains_for(self, e: Vec3, ec: Vec3) -> tuple[Gains3, dict]:
        gains, deltas = [], []
        for k, a in enumerate(self.axis_config):
            dkp, dki, dkd = self.tuner.infer(a.ke * e[k], a.kec * ec[k])
            deltas.append((dkp, dki, dkd))
            gains.append(
                PidGains(
                    max(0.0, a.base.kp + a.alpha_p * dkp),
                    max(0.0, a.base.ki + a.alpha_i * dki),
                    max(0.0, a.base.kd + a.alpha_d * dkd),
                )
            )
        return cast(Gains3, tuple(gains)), {"dk": tuple(deltas)}


__all__ = [
    "AXES",
    "AxisConfig",
    "FixedPositionController",
    "FuzzyPositionController",
    "PidTerms",
    "PositionControllerConfig",
    "PositionControllerState",
    "VelocityCommand",
    "limit_velocity",
]
