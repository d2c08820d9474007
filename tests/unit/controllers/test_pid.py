"""Discrete PID: terms, derivative on measurement with low-pass, anti-windup, limits, bumpless transfer."""

from __future__ import annotations

import math

import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from controllers.pid import Pid, PidGains, PidLimits, PidState


def test_terms_add_up_and_state_is_frozen():
    pid = Pid(PidGains(2.0, 0.5, 0.1), d_filter_tau_s=0.0)
    s0 = pid.initial_state()
    s1, u, t = pid.step(s0, 1.0, 0.0, 0.1)
    assert t.p == pytest.approx(2.0) and t.i == pytest.approx(0.05) and t.d == 0.0  # no kick on first step
    assert u == pytest.approx(t.p + t.i + t.d) and not t.saturated
    s2, _u2, t2 = pid.step(s1, 1.0, 0.2, 0.1)  # measurement rose 0.2 in 0.1 s
    assert t2.d == pytest.approx(0.1 * -2.0) and t2.p == pytest.approx(1.6)
    assert t2.i == pytest.approx(0.05 + 0.5 * 0.8 * 0.1)
    with pytest.raises(AttributeError):
        s2.integral = 3.0  # type: ignore[misc]  # frozen: the point of the test
    assert s0 == PidState()  # inputs untouched


def test_no_derivative_kick_on_setpoint_step():
    pid = Pid(PidGains(0.0, 0.0, 1.0), d_filter_tau_s=0.0)
    s, _, _ = pid.step(pid.initial_state(), 0.0, 0.0, 0.1)
    s, u, t = pid.step(s, 10.0, 0.0, 0.1)
    assert t.d == 0.0 and u == 0.0


def test_derivative_low_pass_and_measured_rate():
    tau = 0.2
    pid = Pid(PidGains(0.0, 0.0, 1.0), d_filter_tau_s=tau)
    s = pid.initial_state()
    s, _, _ = pid.step(s, 0.0, 0.0, 0.01)
    outs = []
    m = 0.0
    for _ in range(200):  # measurement ramps at 1/s: d -> -1
        m += 0.01
        s, u, _ = pid.step(s, 0.0, m, 0.01)
        outs.append(u)
    assert outs[0] > -0.1  # filtered: no instant jump
    assert outs[int(tau / 0.01)] == pytest.approx(-(1 - math.exp(-1)), abs=0.03)
    assert outs[-1] == pytest.approx(-1.0, abs=1e-3)
    _s2, u2, _ = Pid(PidGains(0, 0, 2.0)).step(PidState(), 0.0, 0.0, 0.05, measurement_rate=0.5)
    assert u2 == pytest.approx(-1.0)  # measured rate used directly on the first step


def test_output_limits_and_anti_windup():
    pid = Pid(PidGains(1.0, 1.0, 0.0), PidLimits(-1.0, 1.0))
    s = pid.initial_state()
    for _ in range(100):  # large error for 10 s
        s, u, t = pid.step(s, 5.0, 0.0, 0.1)
        assert -1.0 <= u <= 1.0
    assert u == 1.0 and t.saturated
    assert s.integral < 0.2  # conditional integration: no wind-up
    s, u, _ = pid.step(s, 0.0, 0.0, 0.1)  # error gone: output recovers at once
    assert abs(u) < 0.2


def test_integral_limits():
    pid = Pid(PidGains(0.0, 1.0, 0.0), PidLimits(i_min=-0.3, i_max=0.3))
    s = pid.initial_state()
    for _ in range(50):
        s, u, _ = pid.step(s, 1.0, 0.0, 0.1)
    assert s.integral == pytest.approx(0.3) and u == pytest.approx(0.3)


def test_gain_change_does_not_bump_the_integral_term():
    pid = Pid(PidGains(0.0, 1.0, 0.0))
    s = pid.initial_state()
    for _ in range(10):
        s, u, _ = pid.step(s, 1.0, 0.0, 0.1)
    _s2, u2, _ = pid.step(s, 0.0, 0.0, 0.1, gains_override=PidGains(0.0, 5.0, 0.0))
    assert u2 == pytest.approx(u)  # the integral term is stored, not the sum


def test_bumpless_reseed():
    pid = Pid(PidGains(1.5, 0.4, 0.2), PidLimits(-3, 3, -2, 2))
    s = pid.initial_state()
    s, u, _ = pid.step(s, 1.0, 0.3, 0.05)
    s = pid.reseed(s, applied_output=0.9, setpoint=1.0, measurement=0.3)
    s, u, _t = pid.step(s, 1.0, 0.3, 0.05)
    assert u == pytest.approx(0.9 + 0.4 * 0.7 * 0.05, abs=1e-9)  # continues from the applied command
    s = pid.reseed(s, applied_output=50.0, setpoint=1.0, measurement=0.3)
    assert s.integral == pytest.approx(3.0 - 1.5 * 0.7)  # the applied command clamped to the output limit
    s = pid.reseed(s, applied_output=-50.0, setpoint=1.0, measurement=-5.0)
    assert s.integral == -2.0  # and the integral to its own limits


@settings(max_examples=200, deadline=None)
@given(
    st.lists(st.tuples(st.floats(-100, 100), st.floats(-100, 100)), min_size=1, max_size=40),
    st.floats(0.001, 1.0),
    st.floats(0, 10),
    st.floats(0, 10),
    st.floats(0, 10),
)
def test_limits_always_hold(seq, dt, kp, ki, kd):
    pid = Pid(PidGains(kp, ki, kd), PidLimits(-2.0, 3.0, -1.0, 1.0))
    s = pid.initial_state()
    for sp, m in seq:
        s, u, t = pid.step(s, sp, m, dt)
        assert -2.0 <= u <= 3.0 and -1.0 <= s.integral <= 1.0
        assert t.unsaturated == pytest.approx(t.p + t.i + t.d)


def test_bad_arguments():
    with pytest.raises(ValueError):
        Pid(limits=PidLimits(1.0, -1.0))
    with pytest.raises(ValueError):
        Pid().step(PidState(), 0.0, 0.0, 0.0)
