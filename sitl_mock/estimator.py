"""The mock's state estimator: what the autopilot believes its position and velocity are (no physics, no I/O).

Owns `Estimator`, an error model of an EKF's position/velocity output rather than an EKF: the estimate is the
true state seen through a small latency (`delay_s`, a pure delay at the update rate, like an EKF output that
is not fully delay-compensated) plus, per axis, a slowly wandering error (first-order Gauss-Markov: a
GPS-like position bias with ~`pos_bias_m` RMS and correlation time `pos_bias_tau_s`; a velocity bias with
`vel_bias_m_s` RMS and `vel_bias_tau_s`) plus a little white noise. The biases start at zero (the local
origin is set where the estimator starts) and wander from there. The controller flies on this estimate and
telemetry reports it; the ground truth stays in the simulator.

Attitude and body rates are passed through (an attitude estimate is good to a fraction of a degree; the
attitude loop flies on truth). Must not read a clock or the global RNG: all randomness comes from the
injected `np.random.Generator` (its own stream, drawn only at `update`, so telemetry sampling cannot change the
flight). `scale = 0` and `delay_s = 0` make it exact (estimate = truth), for noiseless tests.
"""

from __future__ import annotations

import math
from collections import deque

import numpy as np


class Estimator:
    """Per-axis latency + Gauss-Markov bias + white noise on position and velocity, updated at a fixed `dt_s`.

    `update(x)` takes the raw dynamics state tuple and returns the estimated (px, py, pz, vx, vy, vz);
    `pos_ned_m`, `vel_ned_m_s` hold the latest estimate, `pos_err_ned_m` the current position bias.
    Horizontal and vertical sizes differ (vertical: barometer-like, larger and slower).
    """

    __slots__ = (
        "dt_s",
        "delay_steps",
        "scale",
        "_rng",
        "_buf",
        "_i",
        "_hist",
        "_pb",
        "_vb",
        "_ap",
        "_bp",
        "_av",
        "_bv",
        "_wp",
        "_wv",
        "pos_ned_m",
        "vel_ned_m_s",
        "exact",
    )

    def __init__(
        self,
        rng: np.random.Generator,
        dt_s: float,
        *,
        scale: float = 1.0,
        delay_s: float = 0.06,
        pos_bias_m: tuple[float, float] = (0.06, 0.10),
        pos_bias_tau_s: tuple[float, float] = (20.0, 30.0),
        vel_bias_m_s: tuple[float, float] = (0.03, 0.03),
        vel_bias_tau_s: float = 2.0,
        pos_white_m: tuple[float, float] = (0.01, 0.015),
        vel_white_m_s: float = 0.01,
    ) -> None:
        scale = float(scale)
        if not (math.isfinite(scale) and scale >= 0.0):
            raise ValueError(f"sensor noise scale must be a finite number >= 0, got {scale!r}")
        if not (math.isfinite(float(delay_s)) and 0.0 <= float(delay_s) <= 1.0):
            raise ValueError(f"estimator delay must be 0..1 s, got {delay_s!r}")
        self._rng = rng
        self._buf: list[float] = []
        self._i = 0
        self.dt_s = float(dt_s)
        self.delay_steps = round(float(delay_s) / self.dt_s)
        self.scale = scale
        self.exact = scale == 0.0 and self.delay_steps == 0
        dt = self.dt_s
        # Gauss-Markov x' = a x + b w with stationary RMS sigma: a = exp(-dt/tau), b = sigma sqrt(1 - a^2).
        ah, av_ = math.exp(-dt / pos_bias_tau_s[0]), math.exp(-dt / pos_bias_tau_s[1])
        self._ap = (ah, ah, av_)
        self._bp = tuple(
            scale * s * math.sqrt(1.0 - a * a) for s, a in zip((pos_bias_m[0], pos_bias_m[0], pos_bias_m[1]), self._ap)
        )
        a = math.exp(-dt / vel_bias_tau_s)
        self._av = a
        self._bv = tuple(
            scale * s * math.sqrt(1.0 - a * a) for s in (vel_bias_m_s[0], vel_bias_m_s[0], vel_bias_m_s[1])
        )
        self._wp = (scale * pos_white_m[0], scale * pos_white_m[0], scale * pos_white_m[1])
        self._wv = scale * vel_white_m_s
        self.reset(None)

    def reset(self, x) -> None:
        """Biases back to zero (a new local origin), the latency line filled with `x` (a state tuple) if given."""
        self._pb = (0.0, 0.0, 0.0)
        self._vb = (0.0, 0.0, 0.0)
        self._hist: deque = deque()
        if x is not None:
            s = tuple(x[0:6])
            self._hist = deque([s] * self.delay_steps)
            self.pos_ned_m = s[0:3]
            self.vel_ned_m_s = s[3:6]
        else:
            self.pos_ned_m = (0.0, 0.0, 0.0)
            self.vel_ned_m_s = (0.0, 0.0, 0.0)

    @property
    def pos_err_ned_m(self) -> tuple[float, float, float]:
        """Current position bias (without latency and white noise), m."""
        return tuple(self._pb)  # type: ignore[return-value]  # _pb is a 3-tuple; tuple() keeps it

    def update(self, x) -> tuple[float, float, float, float, float, float]:
        """Advance one `dt_s` with the true state tuple `x`; return the estimate (pos NED m, vel NED m/s)."""
        s = x[0:6]
        if self.delay_steps:
            h = self._hist
            h.append(s)
            s = h.popleft() if len(h) > self.delay_steps else h[0]
        if self.scale == 0.0:
            px, py, pz, vx, vy, vz = s
        else:
            i, buf = self._i, self._buf
            if i + 12 > len(buf):
                buf = self._buf = self._rng.standard_normal(1200).tolist()
                i = 0
            n0, n1, n2, n3, n4, n5, n6, n7, n8, n9, n10, n11 = buf[i : i + 12]
            self._i = i + 12
            (a0, a1, a2), (b0, b1, b2), (w0, w1, w2) = self._ap, self._bp, self._wp
            av, (c0, c1, c2), wv = self._av, self._bv, self._wv
            p0, p1, p2 = self._pb
            q0, q1, q2 = self._vb
            p0, p1, p2 = a0 * p0 + b0 * n0, a1 * p1 + b1 * n1, a2 * p2 + b2 * n2
            q0, q1, q2 = av * q0 + c0 * n3, av * q1 + c1 * n4, av * q2 + c2 * n5
            self._pb = (p0, p1, p2)
            self._vb = (q0, q1, q2)
            sx, sy, sz, svx, svy, svz = s
            px, py, pz = sx + p0 + w0 * n6, sy + p1 + w1 * n7, sz + p2 + w2 * n8
            vx, vy, vz = svx + q0 + wv * n9, svy + q1 + wv * n10, svz + q2 + wv * n11
        self.pos_ned_m = (px, py, pz)
        self.vel_ned_m_s = (vx, vy, vz)
        return px, py, pz, vx, vy, vz
