"""gcs.core.angles: the one angle/attitude module every package uses."""

from __future__ import annotations

import math

from hypothesis import given
from hypothesis import strategies as st

from gcs.core.angles import euler_to_quat_wxyz, quat_wxyz_to_euler, wrap_pi

finite = st.floats(min_value=-1e6, max_value=1e6, allow_nan=False)


@given(finite)
def test_wrap_pi_lands_in_range_and_keeps_the_direction(a):
    w = wrap_pi(a)
    assert -math.pi <= w < math.pi
    assert math.isclose(math.cos(w), math.cos(a), abs_tol=1e-6)
    assert math.isclose(math.sin(w), math.sin(a), abs_tol=1e-6)


def test_wrap_pi_edges():
    assert wrap_pi(math.pi) == -math.pi
    assert wrap_pi(-math.pi) == -math.pi
    assert wrap_pi(0.0) == 0.0
    assert math.isclose(wrap_pi(3 * math.pi / 2), -math.pi / 2)


@given(st.floats(-3.1, 3.1), st.floats(-1.5, 1.5), st.floats(-3.1, 3.1))
def test_euler_quaternion_round_trip(roll, pitch, yaw):
    q = euler_to_quat_wxyz(roll, pitch, yaw)
    assert math.isclose(sum(c * c for c in q), 1.0, rel_tol=1e-12)
    r2, p2, y2 = quat_wxyz_to_euler(*q)
    assert math.isclose(r2, roll, abs_tol=1e-9)
    assert math.isclose(p2, pitch, abs_tol=1e-9)
    assert math.isclose(y2, yaw, abs_tol=1e-9)


def test_yaw_90_rotates_north_to_east():
    w, x, y, z = euler_to_quat_wxyz(0.0, 0.0, math.pi / 2)
    # rotate body x (forward) by q: for a pure yaw the image is (cos, sin, 0)
    fx = 1 - 2 * (y * y + z * z)
    fy = 2 * (x * y + w * z)
    assert math.isclose(fx, 0.0, abs_tol=1e-12) and math.isclose(fy, 1.0)
