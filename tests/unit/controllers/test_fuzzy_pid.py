"""Fuzzy-PID and fixed-gain outer loops: gains, quantisation, feed-forward, limits, bumpless reseed."""

from __future__ import annotations

import math

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from controllers.fuzzy import GainTuner
from controllers.fuzzy_pid import (
    AxisConfig,
    FixedPositionController,
    FuzzyPositionController,
    PositionControllerConfig,
    limit_velocity,
)
from controllers.pid import PidGains
from controllers.trajectory import Reference, ReferenceGenerator, make_track


def ref_at(pos=(0.0, 0.0, -5.0), vel=(0.0, 0.0, 0.0), acc=(0.0, 0.0, 0.0), yaw=0.0) -> Reference:
    return Reference(0.0, pos, vel, acc, yaw, 0.0, 0, False, yaw_rate_rad_s=0.01)


def test_fuzzy_gains_follow_the_tuner_with_quantisation():
    cfg = PositionControllerConfig()
    ctl = FuzzyPositionController(cfg)
    tuner = GainTuner.paper()
    h = cfg.horizontal
    e, ec = (0.2, -0.5, 0.1), (0.1, 0.3, -0.2)
    gains, _extra = ctl.gains_for(e, ec)
    for k, a in enumerate((h, h, cfg.vertical)):
        dkp, dki, dkd = tuner.infer(a.ke * e[k], a.kec * ec[k])
        assert gains[k].kp == pytest.approx(max(0, a.base.kp + a.alpha_p * dkp))
        assert gains[k].ki == pytest.approx(max(0, a.base.ki + a.alpha_i * dki))
        assert gains[k].kd == pytest.approx(max(0, a.base.kd + a.alpha_d * dkd))
    assert h.ke == pytest.approx(3.0 / h.e_max_m) and h.kec == pytest.approx(3.0 / h.ec_max_m_s)
    # beyond e_max the input is at the edge of the universe: same gains
    g1, _ = ctl.gains_for((h.e_max_m, 0, 0), (0, 0, 0))
    g2, _ = ctl.gains_for((10 * h.e_max_m, 0, 0), (0, 0, 0))
    assert g1[0] == g2[0]
    # large error: Kp up (table row PB), Ki pushed below zero by NB and clamped
    big, _ = ctl.gains_for((5.0, 0, 0), (0, 0, 0))
    small, _ = ctl.gains_for((0.0, 0, 0), (0, 0, 0))
    assert big[0].kp > small[0].kp and big[0].ki == 0.0 and small[0].ki > h.base.ki


@settings(max_examples=200, deadline=None)
@given(
    st.tuples(*[st.floats(-20, 20)] * 3),
    st.tuples(*[st.floats(-20, 20)] * 3),
    st.floats(0, 3),
    st.floats(0, 1),
    st.floats(0, 1),
)
def test_gains_are_never_negative(e, ec, ap, ai, ad):
    axis = AxisConfig(base=PidGains(0.1, 0.01, 0.01), alpha_p=ap, alpha_i=ai, alpha_d=ad)
    ctl = FuzzyPositionController(PositionControllerConfig(horizontal=axis, vertical=axis))
    gains, _ = ctl.gains_for(e, ec)
    assert all(g.kp >= 0 and g.ki >= 0 and g.kd >= 0 for g in gains)


def test_fixed_controller_keeps_base_gains():
    ctl = FixedPositionController()
    st0 = ctl.initial_state()
    _, _, diag = ctl.step(st0, ref_at(pos=(3, 0, -5)), (0, 0, -5), (0, 0, 0), 0.05)
    cfg = PositionControllerConfig()
    h, v = cfg.horizontal.base, cfg.vertical.base
    assert diag["kp"] == (h.kp, h.kp, v.kp) and diag["ki"] == (h.ki, h.ki, v.ki) and diag["kd"] == (h.kd, h.kd, v.kd)


def test_on_the_reference_the_command_is_the_feed_forward():
    for ctl in (FuzzyPositionController(), FixedPositionController()):
        r = ref_at(pos=(10, 5, -5), vel=(2.0, 1.0, 0.0), acc=(0.1, -0.2, 0.0), yaw=0.46)
        _s, cmd, diag = ctl.step(ctl.initial_state(), r, r.pos_ned_m, r.vel_ned_m_s, 0.05)
        assert cmd.vel_ned_m_s == pytest.approx(r.vel_ned_m_s)
        assert cmd.acc_ned_m_s2 == r.acc_ned_m_s2 and cmd.yaw_rad == 0.46 and cmd.yaw_rate_rad_s == 0.01
        assert set(diag) >= {"kp", "ki", "kd", "e", "ec", "p", "i", "d", "terms"}
    no_ff = FuzzyPositionController(
        PositionControllerConfig(velocity_feedforward=False, acceleration_feedforward=False)
    )
    _, cmd, _ = no_ff.step(no_ff.initial_state(), r, r.pos_ned_m, r.vel_ned_m_s, 0.05)
    assert cmd.vel_ned_m_s == pytest.approx((0, 0, 0)) and cmd.acc_ned_m_s2 is None


def test_position_error_drives_a_correction_towards_the_reference():
    ctl = FuzzyPositionController()
    _, cmd, diag = ctl.step(ctl.initial_state(), ref_at(pos=(0, 0, -5)), (0.0, -0.5, -4.0), (0, 0, 0), 0.05)
    assert cmd.vel_ned_m_s[0] == pytest.approx(0.0, abs=1e-9)
    assert cmd.vel_ned_m_s[1] > 0.3  # east, back to the line
    assert cmd.vel_ned_m_s[2] < -0.3  # up (NED down negative)
    assert diag["e"] == pytest.approx((0.0, 0.5, -1.0))


@settings(max_examples=200, deadline=None)
@given(st.tuples(*[st.floats(-500, 500)] * 3), st.tuples(*[st.floats(-30, 30)] * 3))
def test_output_velocity_is_limited(pos, vel):
    cfg = PositionControllerConfig()
    ctl = FuzzyPositionController(cfg)
    r = ref_at(vel=(3.0, 0.0, 0.0))
    s = ctl.initial_state()
    for _ in range(3):
        s, cmd, _ = ctl.step(s, r, pos, vel, 0.05)
        v = cmd.vel_ned_m_s
        assert math.hypot(v[0], v[1]) <= cfg.max_speed_xy_m_s + 1e-9
        assert abs(v[2]) <= cfg.max_speed_z_m_s + 1e-9


def test_limit_velocity():
    assert limit_velocity((6.0, 8.0, -5.0), 5.0, 2.0) == pytest.approx((3.0, 4.0, -2.0))
    assert limit_velocity((1.0, 1.0, 0.5), 5.0, 2.0) == (1.0, 1.0, 0.5)


def test_reseed_is_bumpless():
    ctl = FuzzyPositionController()
    s = ctl.initial_state()
    r = ref_at(pos=(0, 0, -5), vel=(3.0, 0.0, 0.0))
    pos, vel = (0.0, -1.2, -5.3), (2.0, 1.0, 0.0)
    s, cmd0, _ = ctl.step(s, r, pos, vel, 0.05)
    applied = (2.5, 0.8, 0.1)  # what the brain was flying
    s = ctl.reseed(s, applied)
    s, cmd, _ = ctl.step(s, r, pos, vel, 0.05)
    assert np.allclose(cmd.vel_ned_m_s, applied, atol=0.05)
    assert not np.allclose(cmd0.vel_ned_m_s, applied, atol=0.05)
    s2 = ctl.reseed(ctl.initial_state(), applied, ref=r, pos_ned_m=pos, vel_ned_m_s=vel)
    _, cmd2, _ = ctl.step(s2, r, pos, vel, 0.05)
    assert np.allclose(cmd2.vel_ned_m_s, applied, atol=0.01)


def _track_runway(ctl, v_tau=0.3, t_end=120.0):
    """First-order velocity loop with acceleration feed-forward; returns RMS cross-track."""
    track = make_track("runway")
    gen = ReferenceGenerator(track, speed_m_s=3.0)
    s = ctl.initial_state()
    pos, vel = np.array([0.0, 0.5, -5.0]), np.zeros(3)
    dt = 0.05
    xt = []
    for i in range(int(t_end / dt)):
        r = gen.at(i * dt)
        s, cmd, _ = ctl.step(s, r, tuple(pos), tuple(vel), dt)
        acc = (np.array(cmd.vel_ned_m_s) - vel) / v_tau + np.array(cmd.acc_ned_m_s2 or (0.0, 0.0, 0.0))
        vel = vel + acc * dt
        pos = pos + vel * dt
        xt.append(track.project(tuple(pos), hint_s_m=r.s_m).cross_track_m)
    return float(np.sqrt(np.mean(np.square(xt[200:]))))


def test_tracks_the_runway_through_a_velocity_loop():
    fuzzy = _track_runway(FuzzyPositionController())
    fixed = _track_runway(FixedPositionController())
    assert fuzzy < 0.1 and fixed < 0.1
    no_acc = _track_runway(FuzzyPositionController(PositionControllerConfig(acceleration_feedforward=False)))
    assert fuzzy < no_acc  # acceleration feed-forward helps on the arc
