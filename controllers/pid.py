"""A discrete PID as a pure step on explicit frozen state (no clock, no I/O, no hidden memory).

Owns: proportional on error; derivative on the measurement (no setpoint kick) through a first-order low-pass,
or on a measured rate when the caller has one (e.g. velocity for a position loop); integral kept as the
integral *term* (so a gain change does not bump the output), clamped to its own limits, with conditional
integration (it stops integrating while the output is saturated in the error's direction); output limits;
bumpless transfer (`reseed`: choose the integral so the output equals a command that was applied while the
PID had no authority). The P/I/D terms of every step are returned for plotting.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, replace


@dataclass(frozen=True, slots=True)
class PidGains:
    kp: float = 1.0
    ki: float = 0.0
    kd: float = 0.0


@dataclass(frozen=True, slots=True)
class PidLimits:
    """Output and integral-term limits (same unit as the output); None = unbounded."""

    out_min: float = -math.inf
    out_max: float = math.inf
    i_min: float = -math.inf
    i_max: float = math.inf


@dataclass(frozen=True, slots=True)
class PidState:
    integral: float = 0.0  # the integral term (already multiplied by ki), output units
    prev_measurement: float | None = None
    d_filtered: float = 0.0  # low-passed d(error)/dt = -d(measurement)/dt, per second
    last_output: float = 0.0


@dataclass(frozen=True, slots=True)
class PidTerms:
    p: float
    i: float
    d: float
    error: float
    unsaturated: float  # p + i + d before the output limits
    output: float
    saturated: bool


class Pid:
    """`Pid(gains, limits, d_filter_tau_s).step(state, setpoint, measurement, dt_s) -> (state, output, terms)`."""

    def __init__(
        self, gains: PidGains = PidGains(), limits: PidLimits = PidLimits(), d_filter_tau_s: float = 0.05
    ) -> None:
        if limits.out_min > limits.out_max or limits.i_min > limits.i_max:
            raise ValueError(f"PID limits are inverted: {limits}")
        if d_filter_tau_s < 0:
            raise ValueError(f"d_filter_tau_s must be >= 0, got {d_filter_tau_s!r}")
        self.gains = gains
        self.limits = limits
        self.d_filter_tau_s = float(d_filter_tau_s)

    def initial_state(self) -> PidState:
        return PidState()

    def step(
        self,
        state: PidState,
        setpoint: float,
        measurement: float,
        dt_s: float,
        gains_override: PidGains | None = None,
        measurement_rate: float | None = None,
    ) -> tuple[PidState, float, PidTerms]:
        """One control step of dt_s seconds.

        measurement_rate: d(measurement)/dt if the caller measures it (then no differencing is done).
        """
        if not dt_s > 0:
            raise ValueError(f"PID dt_s must be > 0, got {dt_s!r}")
        g = gains_override or self.gains
        lim = self.limits
        error = setpoint - measurement
        # derivative on measurement, low-passed
        if measurement_rate is not None:
            raw = -measurement_rate
        elif state.prev_measurement is None:
            raw = 0.0
        else:
            raw = -(measurement - state.prev_measurement) / dt_s
        a = dt_s / (self.d_filter_tau_s + dt_s)
        d_f = (
            raw
            if state.prev_measurement is None and measurement_rate is not None
            else (state.d_filtered + a * (raw - state.d_filtered))
        )
        p = g.kp * error
        d = g.kd * d_f
        # conditional integration: integrate only if that does not push a saturated output further out
        i_new = min(max(state.integral + g.ki * error * dt_s, lim.i_min), lim.i_max)
        u_try = p + i_new + d
        if (u_try > lim.out_max and error > 0) or (u_try < lim.out_min and error < 0):
            i_new = min(max(state.integral, lim.i_min), lim.i_max)
        u = p + i_new + d
        out = min(max(u, lim.out_min), lim.out_max)
        new = PidState(i_new, measurement, d_f, out)
        return new, out, PidTerms(p, i_new, d, error, u, out, out != u)

    def reseed(
        self,
        state: PidState,
        applied_output: float,
        setpoint: float,
        measurement: float,
        gains_override: PidGains | None = None,
    ) -> PidState:
        """Bumpless transfer: the integral that makes the next output equal `applied_output`.

        Call it when this PID takes authority back; the next `step` at the same error continues from the
        command that was being applied instead of jumping to its own stale output.
        """
        g = gains_override or self.gains
        lim = self.limits
        target = min(max(applied_output, lim.out_min), lim.out_max)
        i = target - g.kp * (setpoint - measurement) - g.kd * state.d_filtered
        i = min(max(i, lim.i_min), lim.i_max)
        return replace(state, integral=i, prev_measurement=measurement, last_output=target)
