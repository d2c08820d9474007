"""Tracks, projection and the reference generator (controllers.trajectory)."""

from __future__ import annotations

import math

import numpy as np
import pytest

from controllers.trajectory import PathTrack, PointTrack, Projection, Reference, ReferenceGenerator, make_track

RUNWAY_L = 400.0 + 2 * math.pi * 50.0


def close(a, b, tol=1e-6):
    return np.allclose(np.asarray(a, float), np.asarray(b, float), atol=tol)


# --- geometry ---------------------------------------------------------------------------------------------


def test_runway_default_geometry_matches_the_paper():
    t = make_track("runway")
    assert t.closed and t.altitude_m == 5.0
    assert t.length_m == pytest.approx(RUNWAY_L)
    arc = math.pi * 50.0
    assert arc == pytest.approx(157.08, abs=0.01)  # the paper's 157 m arc
    p, tan, k = t.point(0.0)
    assert close(p, (0, 0, -5)) and close(tan, (1, 0, 0)) and k == 0.0  # home, due north
    p, tan, k = t.point(200.0)
    assert close(p, (200, 0, -5)) and close(tan, (1, 0, 0))
    p, tan, k = t.point(200.0 + arc / 2)  # apex of the first arc: centre is east
    assert close(p, (250, 50, -5)) and close(tan, (0, 1, 0)) and k == pytest.approx(1 / 50)
    p, tan, k = t.point(200.0 + arc)
    assert close(p, (200, 100, -5)) and close(tan, (-1, 0, 0))
    p, tan, k = t.point(400.0 + arc)
    assert close(p, (0, 100, -5)) and close(tan, (-1, 0, 0))
    p, tan, k = t.point(400.0 + 1.5 * arc)
    assert close(p, (-50, 50, -5)) and close(tan, (0, -1, 0)) and k == pytest.approx(1 / 50)
    p, tan, _ = t.point(RUNWAY_L)
    assert close(p, (0, 0, -5)) and close(tan, (1, 0, 0))
    assert close(t.point(RUNWAY_L + 10.0)[0], t.point(10.0)[0])  # wraps


def test_runway_dimensions_are_parameters():
    t = make_track(
        "runway",
        altitude_m=8.0,
        straight_m=100.0,
        radius_m=30.0,
        turn="left",
        heading_rad=math.pi / 2,
        start_ne_m=(10.0, 20.0),
    )
    assert t.length_m == pytest.approx(200 + 60 * math.pi)
    p, tan, k = t.point(0.0)
    assert close(p, (10, 20, -8)) and close(tan, (0, 1, 0))  # heading east
    p, tan, k = t.point(100 + 15 * math.pi)  # left of east is north
    assert close(p, (40, 150, -8)) and k == pytest.approx(-1 / 30)
    assert close(t.point(t.length_m)[0], (10, 20, -8))


def test_path_is_continuous_and_tangent_is_the_derivative():
    for t in (make_track("runway"), make_track("square"), make_track("line")):
        s = np.linspace(0, t.length_m, 4001)
        pts = np.array([t.point(x)[0] for x in s])
        tans = np.array([t.point(x)[1] for x in s])
        ds = s[1] - s[0]
        steps = np.linalg.norm(np.diff(pts, axis=0), axis=1)
        assert steps.max() <= ds * 1.0001 and steps.min() >= ds * 0.99
        fd = np.diff(pts, axis=0) / ds
        mid = 0.5 * (tans[1:] + tans[:-1])
        assert np.abs(fd - mid).max() < 0.01
        assert np.allclose(np.linalg.norm(tans, axis=1), 1.0)


def test_square_and_line_and_hover_shapes():
    sq = make_track("square", side_m=40.0, corner_radius_m=4.0)
    assert sq.length_m == pytest.approx(4 * 32 + 2 * math.pi * 4)
    assert close(sq.point(sq.length_m)[0], sq.point(0.0)[0])
    assert close(sq.point(32.0 + 2 * math.pi)[1], (0, 1, 0))  # after the first (right) corner: east
    sharp = make_track("square", side_m=10.0, corner_radius_m=0.0)
    assert sharp.length_m == pytest.approx(40.0)
    assert close(sharp.point(15.0)[0], (10, 5, -5)) and close(sharp.point(40.0)[0], (0, 0, -5))
    line = make_track("line", length_m=30.0)
    assert not line.closed and close(line.point(30.0)[0], (30, 0, -5)) and close(line.point(99.0)[0], (30, 0, -5))
    hover = make_track("hover", altitude_m=3.0)
    assert isinstance(hover, PointTrack) and hover.length_m == 0.0
    assert close(hover.point(12.0)[0], (0, 0, -3))


def test_bad_track_names_and_dims_are_rejected_with_a_message():
    with pytest.raises(ValueError, match="unknown track 'oval'"):
        make_track("oval")
    with pytest.raises(ValueError, match=r"unknown dimension.*radius"):
        make_track("line", radius_m=3.0)
    with pytest.raises(ValueError, match="radius"):
        make_track("runway", radius_m=-1.0)
    with pytest.raises(ValueError, match="side_m"):
        make_track("square", side_m=5.0, corner_radius_m=3.0)


# --- projection -------------------------------------------------------------------------------------------


def test_projection_recovers_arc_length_and_signed_cross_track():
    rng = np.random.default_rng(1)
    for name in ("runway", "square"):
        t = make_track(name)
        lim = 30.0 if name == "runway" else 3.0
        for _ in range(300):
            s = rng.uniform(0, t.length_m)
            d = rng.uniform(-lim, lim)
            h = rng.uniform(-2, 2)
            p, tan, _ = t.point(s)
            right = (-tan[1], tan[0])
            pos = (p[0] + d * right[0], p[1] + d * right[1], p[2] - h)
            for hint in (None, s):
                pr = t.project(pos, hint_s_m=hint)
                assert isinstance(pr, Projection)
                assert pr.cross_track_m == pytest.approx(d, abs=1e-6)
                assert pr.altitude_error_m == pytest.approx(h, abs=1e-9)
                assert abs(pr.along_track_m) < 1e-6
                gap = abs(pr.s_m - s) % t.length_m
                assert min(gap, t.length_m - gap) < 1e-6 * max(1.0, abs(d)) + 1e-6
                assert close(pr.closest_ned_m, p, 1e-6)


def test_cross_track_sign_is_right_of_travel():
    t = make_track("runway")
    assert t.project((100.0, 2.0, -5.0)).cross_track_m == pytest.approx(2.0)  # heading north, east = right
    assert t.project((100.0, -2.0, -5.0)).cross_track_m == pytest.approx(-2.0)
    assert t.project((100.0, 98.0, -5.0)).cross_track_m == pytest.approx(2.0)  # heading south, west = right
    assert t.project((250.5, 50.0, -5.0)).cross_track_m == pytest.approx(-0.5)  # outside the right turn


def test_hint_keeps_the_segment_between_the_straights():
    t = make_track("runway")
    mid = (100.0, 50.0, -5.0)  # equidistant from both straights
    a = t.project(mid, hint_s_m=100.0)
    b = t.project(mid, hint_s_m=457.0)
    assert a.s_m == pytest.approx(100.0) and a.cross_track_m == pytest.approx(50.0)
    assert b.s_m == pytest.approx(200 + 50 * math.pi + 100.0) and b.cross_track_m == pytest.approx(50.0)
    # slightly nearer the second straight, but the hint says we fly the first one
    c = t.project((100.0, 52.0, -5.0), hint_s_m=98.0)
    assert c.s_m == pytest.approx(100.0)
    assert t.project((100.0, 52.0, -5.0)).s_m == pytest.approx(457.08, abs=0.01)
    # a stale hint far from the vehicle relocks onto the global nearest point
    d = t.project((300.0 - 50.0, 50.0, -5.0), hint_s_m=10.0)
    assert d.s_m == pytest.approx(200 + 25 * math.pi, abs=1e-6)


def test_projection_is_robust_at_the_start_finish_join():
    t = make_track("runway")
    before = (-1.0, 0.5, -5.0)  # just before the finish, on the last arc
    p = t.project(before)
    assert 0.0 <= p.s_m < t.length_m and p.s_m == pytest.approx(t.length_m - 1.01, abs=0.01)
    assert p.cross_track_m == pytest.approx(0.49, abs=0.01)
    assert t.project(before, hint_s_m=0.5).s_m == pytest.approx(-1.01, abs=0.01)  # unwrapped near hint
    assert t.project(before, hint_s_m=t.length_m).s_m == pytest.approx(t.length_m - 1.01, abs=0.01)
    after = (0.5, 0.0, -5.0)
    assert t.project(after, hint_s_m=t.length_m - 0.3).s_m == pytest.approx(t.length_m + 0.5)
    assert t.project(after, hint_s_m=2 * t.length_m).s_m == pytest.approx(2 * t.length_m + 0.5)
    assert t.project(after).s_m == pytest.approx(0.5)


def test_open_line_and_hover_measure_along_track_past_the_ends():
    line = make_track("line", length_m=50.0)
    end = line.project((53.0, -1.0, -5.0))
    assert end.s_m == pytest.approx(50.0) and end.along_track_m == pytest.approx(3.0)
    assert end.cross_track_m == pytest.approx(-1.0)
    start = line.project((-2.0, 0.0, -4.0))
    assert start.s_m == 0.0 and start.along_track_m == pytest.approx(-2.0)
    assert start.altitude_error_m == pytest.approx(-1.0)
    hover = make_track("hover")
    h = hover.project((1.0, 2.0, -5.5))
    assert h.cross_track_m == pytest.approx(2.0) and h.along_track_m == pytest.approx(1.0)
    assert h.horizontal_error_m == pytest.approx(math.sqrt(5)) and h.altitude_error_m == pytest.approx(0.5)


# --- reference generator ----------------------------------------------------------------------------------


def _run(gen: ReferenceGenerator, dt: float = 0.05, t_end: float | None = None) -> list[Reference]:
    t_end = gen.duration_s + 2.0 if t_end is None else t_end
    return [gen.at(i * dt) for i in range(int(t_end / dt) + 1)]


def test_reference_starts_at_rest_ramps_smoothly_and_cruises():
    t = make_track("runway")
    gen = ReferenceGenerator(t, speed_m_s=3.0)
    r0 = gen.at(0.0)
    assert close(r0.pos_ned_m, (0, 0, -5)) and close(r0.vel_ned_m_s, (0, 0, 0)) and close(r0.acc_ned_m_s2, (0, 0, 0))
    assert r0.lap == 0 and not r0.done and r0.yaw_rad == 0.0
    refs = _run(gen, dt=0.05)
    v = np.array([r.vel_ned_m_s for r in refs])
    dv = np.linalg.norm(np.diff(v, axis=0), axis=1)
    assert dv.max() < 0.05 * 1.3  # |a| <= ~1.2 m/s^2: no velocity step anywhere
    speeds = np.linalg.norm(v, axis=1)
    assert speeds.max() == pytest.approx(3.0, abs=1e-9)
    assert gen.at(100.0).speed_m_s == pytest.approx(3.0)


def test_reference_velocity_and_acceleration_are_derivatives():
    t = make_track("runway")
    gen = ReferenceGenerator(t, speed_m_s=3.0)
    dt = 1e-3
    for tt in (1.0, 3.0, 30.0, 80.0, 100.0, 200.0, 240.0, gen.duration_s - 1.0):
        a, b, c = gen.at(tt - dt), gen.at(tt), gen.at(tt + dt)
        vel_fd = (np.array(c.pos_ned_m) - np.array(a.pos_ned_m)) / (2 * dt)
        acc_fd = (np.array(c.vel_ned_m_s) - np.array(a.vel_ned_m_s)) / (2 * dt)
        assert close(vel_fd, b.vel_ned_m_s, 1e-4)
        assert close(acc_fd, b.acc_ned_m_s2, 1e-3)
        assert b.yaw_rad == pytest.approx(math.atan2(b.vel_ned_m_s[1], b.vel_ned_m_s[0]), abs=1e-9)
    arc = gen.at(80.0)  # on the first arc at cruise: centripetal, towards centre
    assert arc.curvature_1_m == pytest.approx(0.02)
    assert np.linalg.norm(arc.acc_ned_m_s2) == pytest.approx(9.0 / 50.0)
    to_centre = np.array([200.0, 50.0]) - np.array(arc.pos_ned_m[:2])
    assert np.dot(to_centre, arc.acc_ned_m_s2[:2]) > 0.99 * np.linalg.norm(to_centre) * 0.18
    assert arc.yaw_rate_rad_s == pytest.approx(0.06)


def test_laps_are_counted_and_the_reference_stops_at_the_start():
    t = make_track("runway")
    gen = ReferenceGenerator(t, speed_m_s=5.0, laps=2)
    refs = _run(gen, dt=0.1)
    laps = [r.lap for r in refs]
    assert laps[0] == 0 and laps[-1] == 2 and sorted(laps) == laps and set(laps) == {0, 1, 2}
    first_one = next(r for r in refs if r.lap == 1)
    assert first_one.s_m == pytest.approx(t.length_m, abs=0.6)
    assert not any(r.done for r in refs if r.t_s < gen.duration_s)
    last = refs[-1]
    assert last.done and last.s_m == pytest.approx(2 * t.length_m)
    assert close(last.pos_ned_m, (0, 0, -5)) and close(last.vel_ned_m_s, (0, 0, 0))
    s = np.array([r.s_m for r in refs])
    assert np.all(np.diff(s) >= -1e-9)


def test_short_open_track_lowers_speed_and_finishes():
    line = make_track("line", length_m=4.0)
    gen = ReferenceGenerator(line, speed_m_s=3.0, laps=5, ramp_s=4.0)
    assert gen.laps == 1 and gen.speed_m_s == pytest.approx(1.0)
    end = gen.at(gen.duration_s + 0.1)
    assert end.done and close(end.pos_ned_m, (4, 0, -5)) and end.lap == 1


def test_hover_reference_holds_the_point_and_is_never_done():
    gen = ReferenceGenerator(make_track("hover", altitude_m=2.0))
    for tt in (0.0, 10.0, 1e4):
        r = gen.at(tt)
        assert close(r.pos_ned_m, (0, 0, -2)) and close(r.vel_ned_m_s, (0, 0, 0)) and not r.done


def test_reference_rejects_bad_parameters():
    t = make_track("runway")
    with pytest.raises(ValueError):
        ReferenceGenerator(t, speed_m_s=0.0)
    with pytest.raises(ValueError):
        ReferenceGenerator(t, laps=0)


def test_path_track_builder_is_public():
    t = PathTrack("L", closed=False).straight(10.0).arc(5.0, math.pi / 2, "left").straight(5.0)
    assert close(t.point(t.length_m)[0], (15, -10, -5))
