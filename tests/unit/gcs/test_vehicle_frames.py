"""gcs.vehicle.frames: the flight frame's origin and the conversions both ways."""

from __future__ import annotations

import math

import pytest

from gcs.core.types import Setpoint, SetpointFrame
from gcs.vehicle.frames import FlightFrame


def test_positions_shift_by_the_origin_both_ways_velocities_do_not():
    frame = FlightFrame()
    frame.set_origin((10.0, -4.0, 0.5))
    assert frame.to_flight_frame((12.0, -4.0, -4.5)) == pytest.approx((2.0, 0.0, -5.0))
    sp = Setpoint(t_s=1.0, pos_ned_m=(2.0, 0.0, -5.0), vel_ned_m_s=(1.0, 0.0, 0.0), yaw_rad=0.3)
    out = frame.to_vehicle_frame(sp)
    assert out.pos_ned_m == pytest.approx((12.0, -4.0, -4.5))
    assert (out.vel_ned_m_s, out.yaw_rad, out.t_s) == (sp.vel_ned_m_s, sp.yaw_rad, sp.t_s)


def test_setpoints_without_a_position_or_in_body_frame_or_at_zero_origin_pass_unchanged():
    frame = FlightFrame()
    at_origin = Setpoint(t_s=0.0, pos_ned_m=(1.0, 2.0, -3.0))
    assert frame.to_vehicle_frame(at_origin) is at_origin
    frame.set_origin((5.0, 5.0, 0.0))
    velocity_only = Setpoint(t_s=0.0, vel_ned_m_s=(1.0, 0.0, 0.0))
    body = Setpoint(t_s=0.0, pos_ned_m=(1.0, 0.0, 0.0), frame=SetpointFrame.BODY_NED)
    assert frame.to_vehicle_frame(velocity_only) is velocity_only
    assert frame.to_vehicle_frame(body) is body


@pytest.mark.parametrize("bad", [(0.0, 0.0), (0.0, math.nan, 0.0), (math.inf, 0.0, 0.0), (1.0, 2.0, 3.0, 4.0)])
def test_an_origin_must_be_a_finite_ned_vector(bad):
    frame = FlightFrame()
    with pytest.raises(ValueError, match="finite NED 3-vector"):
        frame.set_origin(bad)
    assert frame.origin_ned_m == (0.0, 0.0, 0.0)
