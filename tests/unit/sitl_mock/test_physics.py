"""The mock's physics, estimator and control cascade, stepped directly (pure: no event loop, no sockets).

Realism bands (what real SITLs measured for this project, /work/shared/research/mavlink-notes.md "Observed on
real SITLs"): a 2 m/s velocity step travels 5.5-8.5 m in 5 s; the runway lap with pos + vel feed-forward at
3 m/s gives ~0.1-0.5 m RMS cross-track, outward on the arcs, less with acceleration feed-forward.
"""

from __future__ import annotations

import dataclasses
import math
import os

import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from controllers.trajectory import ReferenceGenerator, make_track
from gcs.core.angles import wrap_pi
from sitl_mock import dynamics as dyn
from sitl_mock.control import Gains, Limits, Target, mix
from sitl_mock.sim import GRAVITY_M_S2, QuadParams, Simulator

NOISELESS = {"sensor_noise": 0.0, "estimator_delay_s": 0.0}  # the controller flies on the truth

NAN = math.nan


def hovering(alt_m: float = 10.0, settle_s: float = 3.0, **kw) -> Simulator:
    """Given a simulator hovering at `alt_m` above home, settled."""
    sim = Simulator(**kw)
    sim.reset((0.0, 0.0, -alt_m))
    sim.motors_armed = True
    sim.set_target(Target(pos_ned_m=(0.0, 0.0, -alt_m), yaw_rad=0.0))
    sim.step(round(settle_s / sim.dt_s))
    return sim


def fly(sim: Simulator, seconds: float) -> list[tuple]:
    """Step for `seconds`, returning the raw state after every physics step."""
    out = []
    for _ in range(round(seconds / sim.dt_s)):
        sim.step(1)
        out.append(sim.state_tuple)
    return out


# ---------------------------------------------------------------------------------------------- dynamics
def test_hover_thrust_equals_weight_within_2_percent():
    sim = hovering()
    thrust = sum(sim.motor_thrusts_n)
    weight = sim.params.mass_kg * GRAVITY_M_S2
    assert abs(thrust - weight) / weight < 0.02
    assert abs(sim.thrust_fraction - sim.params.hover_thrust_fraction) < 0.01
    assert 10.0 <= sim.current_a <= 15.0
    m, s = sim.measured(), sim.state()
    assert abs(m.pos_ned_m[2] + 10.0) < 0.1 and max(abs(v) for v in m.vel_ned_m_s) < 0.1  # on its estimate
    assert abs(s.pos_ned_m[2] + 10.0) < 0.3 and max(abs(v) for v in s.vel_ned_m_s) < 0.1  # truth: + its error


@pytest.mark.parametrize("physics_hz", [250, 500])
def test_free_fall_matches_gravity(physics_hz):
    sim = Simulator(physics_hz=physics_hz)
    sim.reset((0.0, 0.0, -100.0))
    sim.step(1)
    assert sim.state().acc_ned_m_s2[2] == pytest.approx(GRAVITY_M_S2, rel=0.02)
    sim.step(round(0.25 / sim.dt_s) - 1)  # before drag matters (v ~ 2.5 m/s)
    t = sim.t_s
    fallen = sim.state().pos_ned_m[2] + 100.0
    assert 2.0 * fallen / t**2 == pytest.approx(GRAVITY_M_S2, rel=0.02)
    assert sim.state().vel_ned_m_s[2] / t == pytest.approx(GRAVITY_M_S2, rel=0.02)


def test_motor_geometry_signs():
    """Left motors faster -> roll right (+p); front faster -> pitch up (+q); CCW pair faster -> +r."""
    p = QuadParams()
    step = dyn.make_step(p, 0.004)
    x0 = dyn.initial_state((0.0, 0.0, -50.0))
    base = math.sqrt(p.hover_thrust_fraction)
    hi, lo = base + 0.05, base - 0.05
    eff = (1.0, 1.0, 1.0, 1.0)
    cases = {  # motor order: 0 front-right CCW, 1 rear-left CCW, 2 front-left CW, 3 rear-right CW
        dyn.I_P: (lo, hi, hi, lo),
        dyn.I_Q: (hi, lo, hi, lo),
        dyn.I_R: (hi, hi, lo, lo),
    }
    for idx, u in cases.items():
        x = x0
        for _ in range(50):
            x = step(x, u, (0.0, 0.0, 0.0), eff)
        assert x[idx] > 0.05, idx
        others = [x[j] for j in (dyn.I_P, dyn.I_Q, dyn.I_R) if j != idx]
        assert max(abs(v) for v in others) < 1e-9


def test_motor_lag_first_order():
    p = QuadParams()
    dt = 0.002
    step = dyn.make_step(p, dt)
    x = dyn.initial_state((0.0, 0.0, -50.0))
    for _ in range(round(p.motor_tau_s / dt)):
        x = step(x, (1.0, 1.0, 1.0, 1.0), (0.0, 0.0, 0.0), (1.0,) * 4)
    assert x[dyn.I_W0] == pytest.approx(1.0 - math.exp(-1.0), abs=1e-6)  # 63 % after one time constant
    for _ in range(500):
        x = step(x, (5.0, 5.0, 5.0, 5.0), (0.0, 0.0, 0.0), (1.0,) * 4)  # saturates at 1
    assert x[dyn.I_W0] == pytest.approx(1.0)


def test_mixer_saturation_keeps_roll_pitch_and_bounds():
    p = QuadParams()
    d4, k4, tmax = 4 * p.arm_length_m / math.sqrt(2), 4 * p.k_drag_torque, p.max_thrust_per_motor_n
    u = mix(4 * tmax, 0.5, 0.0, 0.3, d4, k4, tmax, 1 / tmax, 0.1)  # full collective + roll + yaw
    assert all(0.0 <= v <= 1.0 + 1e-12 for v in u)
    t = [tmax * v * v for v in u]
    roll = p.arm_length_m / math.sqrt(2) * (-t[0] + t[1] + t[2] - t[3])
    assert roll == pytest.approx(0.5, rel=1e-6)  # roll torque delivered exactly


# ------------------------------------------------------------------------------------------- ground
def test_disarmed_vehicle_rests_on_ground():
    sim = Simulator()
    fly(sim, 3.0)
    s = sim.state()
    assert s.pos_ned_m == (0.0, 0.0, 0.0) and s.on_ground and sim.landed
    assert s.vel_ned_m_s == (0.0, 0.0, 0.0) and sum(s.motor_speeds) == 0.0
    assert sim.current_a < 1.0 and sim.thrust_fraction == 0.0


def test_drop_onto_ground_does_not_sink_or_bounce():
    sim = Simulator()
    sim.reset((0.0, 0.0, -3.0))
    zs = [x[dyn.I_PZ] for x in fly(sim, 3.0)]
    touch = next(i for i, z in enumerate(zs) if z >= 0.0)
    assert all(z == 0.0 for z in zs[touch:])  # no sinking, no rebound
    assert sim.state().vel_ned_m_s[2] == 0.0 and sim.on_ground


def test_landing_from_1m_ends_on_ground_without_bounce():
    sim = hovering(alt_m=1.0)
    assert not sim.landed
    sim.set_target(Target(pos_ned_m=(0.0, 0.0, NAN), vel_ned_m_s=(NAN, NAN, 0.7)))
    zs = [x[dyn.I_PZ] for x in fly(sim, 4.0)]
    touch = next(i for i, z in enumerate(zs) if z >= 0.0)
    assert min(zs[touch:]) > -0.05  # never back above 5 cm
    assert zs[-1] == pytest.approx(0.0, abs=1e-9)
    assert sim.landed and sim.on_ground
    assert sim.thrust_fraction < 0.5 * sim.params.hover_thrust_fraction  # spooled down once on the ground


def test_ground_friction_stops_sliding():
    p = QuadParams()
    step = dyn.make_step(p, 0.004)
    x = list(dyn.initial_state((0.0, 0.0, 0.0)))
    x[dyn.I_VX], x[dyn.I_VY] = 3.0, -2.0
    x = tuple(x)
    for _ in range(250):
        x = step(x, (0.0,) * 4, (0.0, 0.0, 0.0), (1.0,) * 4)
    assert math.hypot(x[dyn.I_VX], x[dyn.I_VY]) < 0.01
    assert 0.0 < x[dyn.I_PX] < 0.5 and x[dyn.I_PZ] == 0.0


def test_position_target_on_the_ground_touches_down():
    sim = hovering(alt_m=2.0)
    sim.set_target(Target(pos_ned_m=(0.0, 0.0, 0.0)))
    fly(sim, 8.0)
    assert sim.on_ground and sim.landed


def test_ground_friction_and_takeoff():
    sim = Simulator()
    sim.motors_armed = True
    sim.set_target(Target(pos_ned_m=(0.0, 0.0, 0.0), yaw_rad=0.0))  # "hold here" on the ground
    fly(sim, 2.0)
    assert sim.on_ground and sim.landed
    sim.set_target(Target(pos_ned_m=(0.0, 0.0, -5.0), yaw_rad=0.0))
    fly(sim, 6.0)
    s, m = sim.state(), sim.measured()
    assert not sim.on_ground and not sim.landed
    # PX4-like cascade: the vertical integrator winds up during the decelerating approach, the last ~0.1 m creep
    assert m.pos_ned_m[2] == pytest.approx(-5.0, abs=0.15)
    assert math.hypot(*m.pos_ned_m[:2]) < 0.1
    assert s.pos_ned_m[2] == pytest.approx(-5.0, abs=0.3)


# ------------------------------------------------------------------------------------------- control
def _step_response(axis: int, dist: float, physics_hz: int = 250, seconds: float = 15.0, **kw):
    """(rise time to 90 %, overshoot fraction, |mean estimated error| over the last 2 s, sim) of a step."""
    sim = hovering(physics_hz=physics_hz, **kw)
    p0 = sim.state().pos_ned_m
    tgt = list(p0)
    tgt[axis] += dist
    sim.set_target(Target(pos_ned_m=tuple(tgt), yaw_rad=0.0))
    frac, est = [], []
    for _ in range(round(seconds / sim.dt_s)):
        sim.step(1)
        frac.append((sim.state_tuple[axis] - p0[axis]) / dist)
        est.append(sim.measured().pos_ned_m[axis])
    rise_s = next(i for i, f in enumerate(frac) if f >= 0.9) * sim.dt_s
    overshoot = max(frac) - 1.0
    window = est[-round(2.0 / sim.dt_s) :]
    return rise_s, overshoot, abs(sum(window) / len(window) - tgt[axis]), sim


@pytest.mark.parametrize("physics_hz", [250, 500])
@pytest.mark.parametrize("axis,dist", [(0, 10.0), (2, -10.0)], ids=["north", "up"])
def test_10m_position_step(axis, dist, physics_hz):
    """Rise <= 4 s, overshoot <= 10 %; steady error (mean of the estimate over 13-15 s) <= 0.1 m.

    With PX4's weak velocity integrator (0.4) the last ~0.2 m creep in over ~5 s (it had been holding drag):
    at 10 s the error is still ~0.15-0.2 m, hence the later window.
    """
    rise_s, overshoot, steady_err_m, sim = _step_response(axis, dist, physics_hz)
    assert rise_s <= 4.0
    assert overshoot <= 0.10
    assert steady_err_m <= 0.1
    assert abs(sim.state().yaw_rad) < math.radians(1.0)


def test_yaw_step_90_deg():
    sim = hovering()
    sim.set_target(Target(pos_ned_m=(0.0, 0.0, -10.0), yaw_rad=math.radians(90.0)))
    fly(sim, 3.0)
    assert abs(math.degrees(wrap_pi(sim.state().yaw_rad - math.pi / 2))) < 2.0
    assert math.hypot(*sim.state().pos_ned_m[:2]) < 0.2


def test_yaw_takes_the_short_way_across_pi():
    sim = Simulator()
    sim.reset((0.0, 0.0, -10.0), yaw_rad=math.radians(170.0))
    sim.motors_armed = True
    sim.set_target(Target(pos_ned_m=(0.0, 0.0, -10.0), yaw_rad=math.radians(170.0)))
    fly(sim, 1.0)
    sim.set_target(Target(pos_ned_m=(0.0, 0.0, -10.0), yaw_rad=math.radians(-170.0)))
    rates = [x[dyn.I_R] for x in fly(sim, 2.0)]
    assert min(rates) > -0.05  # turned right (through 180), not left
    assert abs(math.degrees(wrap_pi(sim.state().yaw_rad - math.radians(-170.0)))) < 2.0


def test_yaw_rate_setpoint():
    sim = hovering()
    sim.set_target(Target(pos_ned_m=(0.0, 0.0, -10.0), yaw_rate_rad_s=0.5))
    fly(sim, 1.0)
    y0 = sim.state().yaw_rad
    fly(sim, 2.0)
    assert wrap_pi(sim.state().yaw_rad - y0) == pytest.approx(1.0, abs=0.05)
    sim.set_target(Target(pos_ned_m=(0.0, 0.0, -10.0), yaw_rate_rad_s=100.0))  # clamped by the limit
    fly(sim, 1.0)
    assert abs(sim.state().rates_frd_rad_s[2]) <= sim.limits.max_yaw_rate_rad_s * 1.05


@pytest.mark.parametrize("seed", [0, 1])
def test_velocity_step_2m_s_north(seed):
    """Real SITLs: PX4 5.7-7.3 m (vx ~1.6 m/s at 5 s, SIH's drag is heavier), ArduCopter 8.45 m; was 9.4 m."""
    sim = hovering(seed=seed)
    x0 = sim.state().pos_ned_m[0]
    sim.set_target(Target(pos_ned_m=(NAN, NAN, -10.0), vel_ned_m_s=(2.0, 0.0, NAN), yaw_rad=0.0))
    vs = [x[dyn.I_VX] for x in fly(sim, 5.0)]
    s = sim.state()
    assert 5.5 <= s.pos_ned_m[0] - x0 <= 8.5
    assert vs[round(0.5 / sim.dt_s)] < 1.5  # setpoint slewed at MPC_ACC_HOR, loop lag
    assert 1.6 <= s.vel_ned_m_s[0] <= 2.1  # drag taken up by the integrator only
    assert abs(s.pos_ned_m[2] + 10.0) < 0.3


def test_acceleration_only_axis_respects_velocity_limit():
    sim = hovering(limits=dataclasses.replace(Limits(), max_vel_xy_m_s=4.0))
    sim.set_target(Target(pos_ned_m=(NAN, NAN, -10.0), acc_ned_m_s2=(2.0, 0.0, NAN)))
    vs = [x[dyn.I_VX] for x in fly(sim, 6.0)]
    assert vs[round(1.0 / sim.dt_s)] > 1.0  # it accelerates...
    assert max(vs) < 4.0 * 1.1  # ...but not past the limit


def _runway_lap(speed_m_s: float, acc_ff: bool, **kw) -> tuple[float, float]:
    """(RMS cross-track m, mean outward error on the arcs m) of one runway lap: a moving Target at 20 Hz with
    the reference's position + velocity (+ acceleration) feed-forward; errors of the true position."""
    track = make_track("runway")
    ref = ReferenceGenerator(track, speed_m_s)
    r0 = ref.at(0.0)
    sim = Simulator(**kw)
    sim.reset(r0.pos_ned_m, r0.yaw_rad)
    sim.motors_armed = True
    sim.set_target(Target(pos_ned_m=r0.pos_ned_m, yaw_rad=r0.yaw_rad))
    sim.step(round(3.0 / sim.dt_s))
    per = round(0.05 / sim.dt_s)
    t, hint, errs, outward = 0.0, 0.0, [], []
    while True:
        r = ref.at(t)
        sim.set_target(
            Target(
                pos_ned_m=r.pos_ned_m,
                vel_ned_m_s=r.vel_ned_m_s,
                acc_ned_m_s2=r.acc_ned_m_s2 if acc_ff else (NAN, NAN, NAN),
                yaw_rad=r.yaw_rad,
            )
        )
        sim.step(per)
        t += per * sim.dt_s
        pr = track.project(sim.state().pos_ned_m, hint)
        hint = pr.s_m
        errs.append(pr.cross_track_m)
        if r.curvature_1_m != 0.0:  # + curvature = turning right; outward = left = - cross-track
            outward.append(-pr.cross_track_m if r.curvature_1_m > 0 else pr.cross_track_m)
        if r.done:
            break
    return math.sqrt(sum(e * e for e in errs) / len(errs)), sum(outward) / len(outward)


@pytest.mark.parametrize("speed_m_s,lo,hi", [(3.0, 0.08, 0.5), (5.0, 0.15, 0.9)])
def test_runway_lap_tracking_lags_outward_and_acc_feed_forward_helps(speed_m_s, lo, hi):
    """Real SITLs at 3 m/s: ArduCopter 0.114 m (noiseless), PX4 0.41-0.46 m, both outward on the arcs; the mock
    flew 0.02 m before it had an estimator and stopped compensating drag exactly."""
    rms, outward = _runway_lap(speed_m_s, acc_ff=False)
    rms_ff, outward_ff = _runway_lap(speed_m_s, acc_ff=True)
    assert lo <= rms <= hi
    assert outward > 0.05  # lags to the outside of the arcs
    assert rms_ff < 0.97 * rms and outward_ff < outward - 0.01  # the acceleration feed-forward helps
    assert outward_ff > 0.0  # the integrator still lags the drag vector turning with the path (as PX4's)


def test_runway_lap_noiseless_is_deterministic_and_lags_outward():
    rms, outward = _runway_lap(3.0, acc_ff=False, **NOISELESS)
    assert 0.05 <= rms <= 0.3 and outward > 0.05
    assert _runway_lap(3.0, acc_ff=False, **NOISELESS) == (rms, outward)


# ------------------------------------------------------------------------------------ disturbances
def test_wind_pushes_and_position_hold_rejects_it():
    sim = hovering()
    sim.set_wind((5.0, 0.0, 0.0), 0.0)
    xs = [x[dyn.I_PX] for x in fly(sim, 20.0)]
    assert max(xs) > 0.2  # blown downwind
    assert max(xs) < 1.5
    assert abs(xs[-1]) < 0.05  # integrators took the drag up
    assert sim.state().pitch_rad > math.radians(4.0)  # nose up: thrust tilted into the wind


def test_gusts_move_the_vehicle_but_hold_stays_close():
    sim = hovering(seed=3)
    sim.set_wind((2.0, 1.0, 0.0), 2.0)
    devs = [math.hypot(x[0], x[1]) for x in fly(sim, 30.0)]
    rms = math.sqrt(sum(d * d for d in devs) / len(devs))
    assert 0.02 < rms < 1.5
    assert max(devs) < 3.0


def test_motor_failure_changes_behaviour():
    healthy = hovering(alt_m=30.0)
    weak = hovering(alt_m=30.0)
    weak.fail_motor(0, 0.7)
    fly(healthy, 5.0)
    fly(weak, 5.0)
    hs, ws = healthy.state(), weak.state()
    assert ws.motor_speeds[0] > hs.motor_speeds[0] + 0.05  # the controller drives the weak motor harder
    assert math.dist(ws.pos_ned_m, (0.0, 0.0, -30.0)) < 1.0  # and still holds position
    dead = hovering(alt_m=30.0)
    dead.fail_motor(0, 0.0)
    fly(dead, 3.0)
    d = dead.state()
    assert d.pos_ned_m[2] > -25.0 or abs(d.rates_frd_rad_s[2]) > 3.0  # falls or spins: no longer hovering
    assert all(math.isfinite(v) for v in dead.state_tuple)
    with pytest.raises(ValueError):
        dead.fail_motor(4)


# --------------------------------------------------------------------------------------------- sensors
def test_controller_flies_on_an_estimate_that_lags_and_wanders():
    sim = hovering(seed=4)
    errs, lagged = [], []
    for _ in range(round(30.0 / sim.outer_dt_s)):
        sim.step(sim.outer_every)
        m, s = sim.measured(), sim.state()
        errs.append([a - b for a, b in zip(m.pos_ned_m, s.pos_ned_m)])
    e = np.array(errs)
    assert 0.01 < e[:, :2].std() < 0.2  # GPS-like: centimetres to a decimetre
    assert 0.01 < e[:, 2].std() < 0.3
    # slowly wandering, not white: neighbouring samples (20 ms apart) are strongly correlated
    assert np.corrcoef(e[:-1, 0], e[1:, 0])[0, 1] > 0.8
    # latency: during a velocity step the estimate trails the truth
    sim.set_target(Target(pos_ned_m=(NAN, NAN, -10.0), vel_ned_m_s=(2.0, 0.0, NAN)))
    for _ in range(round(3.0 / sim.outer_dt_s)):
        sim.step(sim.outer_every)
        lagged.append(sim.state().pos_ned_m[0] - sim.measured().pos_ned_m[0] + sim.estimator.pos_err_ned_m[0])
    assert 0.05 < np.mean(lagged[-50:]) < 0.3  # ~60 ms x 2 m/s behind


def test_measured_attitude_noise_and_reading_does_not_disturb():
    sim = hovering(att_noise_rad=0.01)
    truth = sim.state()
    samples = [sim.measured() for _ in range(2000)]
    yaw_err = np.array([wrap_pi(s.yaw_rad - truth.yaw_rad) for s in samples])
    assert yaw_err.std() == pytest.approx(0.01, rel=0.1)
    assert len({s.pos_ned_m for s in samples}) == 1  # the estimate changes only when it updates
    assert sim.state() == truth  # reading does not disturb the flight


def test_noiseless_option_flies_and_reports_the_truth():
    sim = hovering(**NOISELESS)
    for _ in range(7):
        sim.step(3)
        m, s = sim.measured(), sim.state()
        assert m.pos_ned_m == s.pos_ned_m and m.vel_ned_m_s == s.vel_ned_m_s
    assert max(abs(v) for v in sim.state().pos_ned_m[:2]) < 1e-3
    with pytest.raises(ValueError):
        Simulator(sensor_noise=-1.0)


# ----------------------------------------------------------------------------------------- determinism
def _gusty_flight(seed: int | None = None, rng=None) -> tuple:
    sim = Simulator(seed=seed or 0, rng=rng)
    sim.reset((0.0, 0.0, -10.0))
    sim.motors_armed = True
    sim.set_wind((1.0, 2.0, 0.0), 1.5)
    sim.set_target(Target(pos_ned_m=(5.0, -3.0, -12.0), yaw_rad=1.0))
    sim.step(1000)
    sim.measured()
    sim.step(500)
    return sim.state_tuple, sim.measured()


def test_same_seed_same_flight():
    assert _gusty_flight(7) == _gusty_flight(7)
    assert _gusty_flight(rng=np.random.default_rng(11)) == _gusty_flight(rng=np.random.default_rng(11))
    assert _gusty_flight(7)[0] != _gusty_flight(8)[0]


def test_telemetry_sampling_does_not_change_the_trajectory():
    a, b = hovering(seed=5), hovering(seed=5)
    for sim in (a, b):
        sim.set_wind((0.0, 0.0, 0.0), 2.0)
    for _ in range(100):
        a.step(10)
        b.step(10)
        b.measured()
    assert a.state_tuple == b.state_tuple


# ------------------------------------------------------------------------------------------ robustness
_num = st.one_of(st.just(NAN), st.floats(-50.0, 50.0), st.sampled_from([1e9, -1e9, math.inf, -math.inf]))
_vec = st.tuples(_num, _num, _num)
_target = st.builds(Target, _vec, _vec, _vec, _num, _num)


@settings(
    max_examples=int(os.environ.get("MOCK_PHYSICS_EXAMPLES", "40")),
    deadline=None,
    suppress_health_check=[HealthCheck.too_slow],
)
@given(
    targets=st.lists(st.tuples(st.one_of(st.none(), _target), st.integers(1, 1500)), min_size=1, max_size=6),
    physics_hz=st.sampled_from([250, 500, 1000]),
    start_alt=st.sampled_from([0.0, 5.0, 40.0]),
)
def test_random_setpoints_stay_finite_and_within_limits(targets, physics_hz, start_alt):
    lim = Limits()
    sim = Simulator(physics_hz=physics_hz, limits=lim)
    sim.reset((0.0, 0.0, -start_alt))
    sim.motors_armed = True
    controlled = True  # no None target so far (None = idle: tumbles)
    for target, n in targets:
        controlled = controlled and target is not None
        sim.set_target(target)
        sim.step(n)
        x = sim.state_tuple
        assert all(math.isfinite(v) for v in x)
        assert x[dyn.I_PZ] <= 0.0
        assert abs(math.hypot(x[dyn.I_QW], x[dyn.I_QX], x[dyn.I_QY], x[dyn.I_QZ]) - 1.0) < 1e-9
        assert math.hypot(x[dyn.I_VX], x[dyn.I_VY]) <= lim.max_vel_xy_m_s * 1.15 + 0.5
        assert -lim.max_vel_up_m_s * 1.2 - 0.5 <= x[dyn.I_VZ]
        s = sim.state()
        if controlled:
            assert x[dyn.I_VZ] <= lim.max_vel_down_m_s * 1.2 + 0.5
        if controlled and not sim.on_ground:
            tilt = math.acos(max(-1.0, min(1.0, math.cos(s.roll_rad) * math.cos(s.pitch_rad))))
            assert tilt < lim.max_tilt_rad + math.radians(15.0)
        assert all(0.0 <= w <= 1.0 for w in s.motor_speeds)
        assert math.isfinite(sim.current_a) and 0.0 <= sim.thrust_fraction <= 1.0


@settings(
    max_examples=int(os.environ.get("MOCK_PHYSICS_EXAMPLES", "25")),
    deadline=None,
    suppress_health_check=[HealthCheck.too_slow],
)
@given(
    target=_target,
    vel_xy=st.floats(0.0, 20.0),
    vel_up=st.floats(0.0, 6.0),
    vel_dn=st.floats(0.0, 4.0),
    tilt_deg=st.floats(0.0, 60.0),
    acc_xy=st.floats(0.0, 10.0),
    yaw_rate=st.floats(0.0, 10.0),
    wind=st.tuples(st.floats(-8, 8), st.floats(-8, 8), st.floats(-1, 1)),
    gust=st.floats(0.0, 3.0),
    failed=st.one_of(st.none(), st.tuples(st.integers(0, 3), st.floats(0.0, 1.0))),
    physics_hz=st.sampled_from([100, 250, 333, 500, 1000]),
    seed=st.integers(0, 2**32),
)
def test_any_limits_wind_and_failure_stay_finite(
    target, vel_xy, vel_up, vel_dn, tilt_deg, acc_xy, yaw_rate, wind, gust, failed, physics_hz, seed
):
    """Whatever the autopilot's parameters set the limits to (zeros included), nothing becomes NaN."""
    lim = Limits(
        max_vel_xy_m_s=vel_xy,
        max_vel_up_m_s=vel_up,
        max_vel_down_m_s=vel_dn,
        max_tilt_rad=math.radians(tilt_deg),
        max_acc_xy_m_s2=acc_xy,
        max_yaw_rate_rad_s=yaw_rate,
    )
    sim = Simulator(physics_hz=physics_hz, seed=seed)
    sim.reset((0.0, 0.0, -20.0))
    sim.motors_armed = True
    sim.set_target(Target(pos_ned_m=(0.0, 0.0, -20.0)))
    sim.step(physics_hz)
    sim.limits = lim
    sim.set_wind(wind, gust)
    if failed is not None:
        sim.fail_motor(*failed)
    sim.set_target(target)
    for _ in range(4):
        sim.step(physics_hz // 2)
        x = sim.state_tuple
        assert all(math.isfinite(v) for v in x) and x[dyn.I_PZ] <= 0.0
        m = sim.measured()
        assert all(math.isfinite(v) for v in (*m.pos_ned_m, *m.vel_ned_m_s, *m.quat_wxyz, m.yaw_rad))
        assert math.isfinite(sim.current_a) and math.isfinite(sim.thrust_fraction)


def test_bad_inputs_rejected():
    with pytest.raises(ValueError):
        Simulator(physics_hz=10)
    sim = Simulator()
    with pytest.raises(ValueError):
        sim.reset((0.0, NAN, 0.0))
    with pytest.raises(ValueError):
        sim.set_wind((1.0, 2.0), 0.0)
    with pytest.raises(ValueError):
        sim.set_wind((0.0, 0.0, 0.0), -1.0)
    with pytest.raises(TypeError):
        sim.set_target((1.0, 2.0, 3.0))  # type: ignore[arg-type]  # a tuple, not a Target: the point of the test


def test_setting_the_target_every_step_is_the_same_as_once():
    a, b = hovering(), hovering()
    a.set_target(Target(pos_ned_m=(3.0, -2.0, -11.0), yaw_rad=0.5))
    for _ in range(1000):
        b.set_target(Target(pos_ned_m=(3.0, -2.0, -11.0), yaw_rad=0.5))  # a new object each physics step
        b.step(1)
    a.step(1000)
    assert a.state_tuple == b.state_tuple
    assert a.t_s == b.t_s == pytest.approx((750 + 1000) * a.dt_s)


def test_gains_and_limits_are_settable():
    sim = hovering()
    sim.limits = dataclasses.replace(sim.limits, max_vel_xy_m_s=2.0)
    sim.gains = dataclasses.replace(Gains(), pos_p_xy=0.5)
    sim.set_target(Target(pos_ned_m=(100.0, 0.0, -10.0)))
    fly(sim, 8.0)
    assert sim.state().vel_ned_m_s[0] == pytest.approx(2.0, abs=0.1)
    assert sim.gains.pos_p_xy == 0.5


def test_state_is_built_once_per_step_and_follows_every_step_and_reset():
    """`state()` is shared between its readers within a physics step (the mode logic, several telemetry streams)
    and is never stale: every step and every reset gives the state of the new dynamics tuple."""
    sim = Simulator(seed=3)
    sim.motors_armed = True
    sim.set_target(Target(pos_ned_m=(0.0, 0.0, -2.0), yaw_rad=0.0))
    first = sim.state()
    assert sim.state() is first and sim.measured().t_s == first.t_s
    sim.step(0)
    assert sim.state() is first  # nothing moved
    for k in range(1, 40):
        sim.step(1)
        s = sim.state()
        x = sim.state_tuple
        assert s is not first and s.t_s == sim.t_s == k * sim.dt_s
        assert s.pos_ned_m == tuple(x[0:3]) and s.vel_ned_m_s == tuple(x[3:6]) and s.motor_speeds == tuple(x[13:17])
        assert sim.state() is s
        first = s
    assert first.motor_speeds != (0.0, 0.0, 0.0, 0.0)  # it did fly: the states differ from step to step
    sim.reset(pos_ned_m=(1.0, 2.0, -3.0))
    assert sim.state().pos_ned_m == (1.0, 2.0, -3.0) and sim.state().t_s == 0.0
