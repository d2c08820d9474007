"""Safety envelope: whatever the setpoint, the output obeys the fence, altitude and speed limits."""

import math

import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from gcs.core.types import Setpoint, SetpointFrame, VehicleState
from gcs.flight.safety import SafetyConfig, SafetyEnvelope

wild = st.floats(allow_nan=True, allow_infinity=True, width=64)
coord = st.floats(-400, 400)
vec = st.tuples(wild, wild, wild)


def _state(n, e, alt, yaw=0.0):
    return VehicleState(t_s=0.0, pos_ned_m=(n, e, -alt), yaw_rad=yaw)


@pytest.mark.parametrize("fence", ["cylinder", "box"])
@settings(max_examples=300, deadline=None)
@given(
    pos=st.one_of(st.none(), vec),
    vel=st.one_of(st.none(), vec),
    yaw=st.one_of(st.none(), wild),
    n=coord,
    e=coord,
    alt=st.floats(-5, 60),
    body=st.booleans(),
)
def test_output_always_within_limits(fence, pos, vel, yaw, n, e, alt, body):
    cfg = SafetyConfig(fence=fence)
    env = SafetyEnvelope(cfg)
    sp = Setpoint(
        t_s=0.0,
        pos_ned_m=pos,
        vel_ned_m_s=vel,
        yaw_rad=yaw,
        frame=SetpointFrame.BODY_NED if body else SetpointFrame.LOCAL_NED,
    )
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
    out = env.apply(
        Setpoint(t_s=0, vel_ned_m_s=(speed * math.cos(theta), speed * math.sin(theta), 0.0)), _state(n, e, 5.0)
    )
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
    out = env.apply(
        Setpoint(t_s=0, vel_ned_m_s=(2.0, 0.0, 0.0), yaw_rad=math.pi / 2, frame=SetpointFrame.BODY_NED),
        _state(0.0, 0.0, 5.0, yaw=math.pi / 2),
    )
    assert out.vel_ned_m_s[0] == pytest.approx(0.0, abs=1e-9) and out.vel_ned_m_s[1] == pytest.approx(2.0)


@pytest.mark.parametrize(
    "kwargs", [dict(fence="sphere"), dict(max_speed_xy_m_s=0), dict(min_alt_m=40), dict(fence_margin_m=float("nan"))]
)
def test_bad_config_rejected(kwargs):
    with pytest.raises(ValueError):
        SafetyConfig(**kwargs)


def test_a_far_position_setpoint_is_pulled_to_within_one_second_of_flight():
    """The autopilot flies a position setpoint at its own cruise speed: a 150 m jump (e.g. back to a local
    origin the vehicle was carried away from) must leave as a point at most speed limit x max_lead_s away."""
    cfg = SafetyConfig(max_speed_xy_m_s=5.0, max_speed_up_m_s=2.0, max_speed_down_m_s=1.0, max_lead_s=1.0)
    env = SafetyEnvelope(cfg)
    out = env.apply(Setpoint(t_s=0.0, pos_ned_m=(-150.0, 20.0, -5.0), yaw_rad=0.0), _state(0.0, 0.0, 5.0))
    n, e, _d = out.pos_ned_m
    assert math.hypot(n, e) == pytest.approx(5.0)
    assert math.atan2(e, n) == pytest.approx(math.atan2(20.0, -150.0))  # same direction, shorter
    assert env.clamps["position_lead"] == 1
    climb = env.apply(Setpoint(t_s=0.0, pos_ned_m=(0.0, 0.0, -25.0), yaw_rad=0.0), _state(0.0, 0.0, 5.0))
    assert -climb.pos_ned_m[2] == pytest.approx(7.0)  # 5 m + 2 m/s x 1 s
    sink = env.apply(Setpoint(t_s=0.0, pos_ned_m=(0.0, 0.0, -1.5), yaw_rad=0.0), _state(0.0, 0.0, 5.0))
    assert -sink.pos_ned_m[2] == pytest.approx(4.0)  # 5 m - 1 m/s x 1 s
    near = env.apply(Setpoint(t_s=0.0, pos_ned_m=(3.0, -2.0, -5.5), yaw_rad=0.0), _state(0.0, 0.0, 5.0))
    assert near.pos_ned_m == pytest.approx((3.0, -2.0, -5.5))  # normal tracking: untouched
    assert env.clamps["position_lead"] == 3


@pytest.mark.parametrize("body", [False, True])
def test_unknown_vehicle_heading_still_gives_a_sendable_finite_setpoint(body):
    """A vehicle state with a NaN/inf heading (hostile telemetry): the hold and a body-frame velocity still come
    out finite and sendable (a yaw rate of 0 instead of a yaw), never a crash or a NaN on the wire."""
    from gcs.link import codec

    env = SafetyEnvelope()
    for yaw in (math.nan, math.inf):
        state = _state(0.0, 0.0, 10.0, yaw=yaw)
        sp = Setpoint(
            t_s=0.0, vel_ned_m_s=(1.0, 0.0, 0.0), frame=SetpointFrame.BODY_NED if body else SetpointFrame.LOCAL_NED
        )
        for out in (env.apply(sp, state), env.hold_setpoint(0.0, state)):
            fields = codec.setpoint_fields(out, codec.Autopilot.PX4, 0, 1, 1)
            assert all(math.isfinite(v) for v in fields.values())
            assert out.yaw_rad is None and out.yaw_rate_rad_s == 0.0
    if body:
        assert env.clamps["heading_nonfinite"] == 2


def test_a_vehicle_reported_at_1e38_m_gets_a_finite_velocity():
    """Overflow inside the brake (hypot of ~1e38 components is inf): the velocity becomes a stop, not NaN."""
    env = SafetyEnvelope()
    state = VehicleState(t_s=0.0, pos_ned_m=(3.4e38, 3.4e38, -10.0))
    out = env.apply(Setpoint(t_s=0.0, vel_ned_m_s=(3.4e38, -3.4e38, 0.0), yaw_rad=0.0), state)
    assert out.vel_ned_m_s is not None and all(math.isfinite(v) for v in out.vel_ned_m_s)
