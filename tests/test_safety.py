"""Safety envelope: whatever the setpoint, the output obeys the fence, altitude and speed limits."""
import math

import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from gcs.safety import SafetyConfig, SafetyEnvelope
from gcs.types import Setpoint, SetpointFrame, VehicleState

wild = st.floats(allow_nan=True, allow_infinity=True, width=64)
coord = st.floats(-400, 400)
vec = st.tuples(wild, wild, wild)


def _state(n, e, alt, yaw=0.0):
    return VehicleState(t_s=0.0, pos_ned_m=(n, e, -alt), yaw_rad=yaw)


@pytest.mark.parametrize("fence", ["cylinder", "box"])
@settings(max_examples=300, deadline=None)
@given(pos=st.one_of(st.none(), vec), vel=st.one_of(st.none(), vec), yaw=st.one_of(st.none(), wild),
       n=coord, e=coord, alt=st.floats(-5, 60), body=st.booleans())
def test_output_always_within_limits(fence, pos, vel, yaw, n, e, alt, body):
    cfg = SafetyConfig(fence=fence)
    env = SafetyEnvelope(cfg)
    sp = Setpoint(t_s=0.0, pos_ned_m=pos, vel_ned_m_s=vel, yaw_rad=yaw,
                  frame=SetpointFrame.BODY_NED if body else SetpointFrame.LOCAL_NED)
    out = env.apply(sp, _state(n, e, alt))
    assert out.frame == SetpointFrame.LOCAL_NED
    assert out.yaw_rad is not None or out.yaw_rate_rad_s is not None
    if out.pos_ned_m is not None:
        pn, pe, pd = out.pos_ned_m
        assert all(math.isfinite(x) for x in out.pos_ned_m)
        assert env.fence_margin_m((pn, pe, pd)) >= cfg.fence_margin_m - 1e-6
        assert cfg.min_alt_m - 1e-9 <= -pd <= cfg.max_alt_m + 1e-9
    if out.vel_ned_m_s is not None:
        vn, ve, vd = out.vel_ned_m_s
        assert all(math.isfinite(x) for x in out.vel_ned_m_s)
        assert math.hypot(vn, ve) <= cfg.max_speed_xy_m_s + 1e-9
        assert -cfg.max_speed_down_m_s - 1e-9 <= -vd <= cfg.max_speed_up_m_s + 1e-9


@settings(max_examples=200, deadline=None)
@given(r=st.floats(0, 294.9), theta=st.floats(-math.pi, math.pi), speed=st.floats(0, 50))
def test_outward_speed_allows_stopping_before_fence(r, theta, speed):
    cfg = SafetyConfig()
    env = SafetyEnvelope(cfg)
    n, e = r * math.cos(theta), r * math.sin(theta)
    out = env.apply(Setpoint(t_s=0, vel_ned_m_s=(speed * math.cos(theta), speed * math.sin(theta), 0.0)),
                    _state(n, e, 5.0))
    v_out = out.vel_ned_m_s[0] * math.cos(theta) + out.vel_ned_m_s[1] * math.sin(theta)
    stop_dist = max(v_out, 0.0) ** 2 / (2 * cfg.brake_decel_m_s2)
    assert r + stop_dist <= cfg.fence_radius_m - cfg.fence_margin_m + 1e-6


def test_beyond_braking_line_pushes_back_inside_and_counts():
    env = SafetyEnvelope(SafetyConfig(fence="box"))
    out = env.apply(Setpoint(t_s=0, vel_ned_m_s=(3.0, 0.0, 0.0)), _state(299.0, 0.0, 5.0))
    assert out.vel_ned_m_s[0] < 0
    assert env.fence_clamps >= 1 and env.clamps["fence_brake"] == 1


def test_estop_hold_replaces_any_command_with_hold_here():
    env = SafetyEnvelope()
    env.engage_estop("hold")
    st_ = _state(10.0, -3.0, 6.0, yaw=0.7)
    out = env.apply(Setpoint(t_s=1, vel_ned_m_s=(5.0, 5.0, -2.0)), st_)
    assert out.pos_ned_m == pytest.approx((10.0, -3.0, -6.0)) and out.vel_ned_m_s == (0.0, 0.0, 0.0)
    assert out.yaw_rad == pytest.approx(0.7) and env.clamps["estop"] == 1


def test_body_velocity_is_rotated_to_ned_before_limits():
    env = SafetyEnvelope()
    out = env.apply(Setpoint(t_s=0, vel_ned_m_s=(2.0, 0.0, 0.0), yaw_rad=math.pi / 2, frame=SetpointFrame.BODY_NED),
                    _state(0.0, 0.0, 5.0, yaw=math.pi / 2))
    assert out.vel_ned_m_s[0] == pytest.approx(0.0, abs=1e-9) and out.vel_ned_m_s[1] == pytest.approx(2.0)


@pytest.mark.parametrize("kwargs", [dict(fence="sphere"), dict(max_speed_xy_m_s=0), dict(min_alt_m=40),
                                    dict(fence_margin_m=float("nan"))])
def test_bad_config_rejected(kwargs):
    with pytest.raises(ValueError):
        SafetyConfig(**kwargs)
