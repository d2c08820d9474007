"""Closed-loop checks of the control modes on a fast pure vehicle model (for tuning and regression).

The vehicle: a point mass behind a PX4-like velocity loop (P 1.8, I 0.4 on velocity error, acceleration
feed-forward added, attitude lag 0.12 s, 5 m/s^2 tilt limit, linear drag 0.15 /s towards the wind), and the
autopilot's own position loop (P 0.95, velocity feed-forward) for the `autopilot` baseline. Not the real
figures (those come from the bundled mock in the experiment); these guard the controllers' behaviour.
"""

from __future__ import annotations

import math

import numpy as np
import pytest

from bci_adapters.sim_operator import OperatorConfig, SimOperator
from controllers.shared import ControlConfig, ControlLaw
from controllers.trajectory import ReferenceGenerator, make_track
from gcs.core.types import BciCommand
from sitl_mock import sim as sim_mod

pytestmark = pytest.mark.xdist_group("closed_loop")  # one xdist worker: the tests share the module fixture


class PointMassVehicle:
    """Pure-Python floats (this runs ~10^5 times per flight)."""

    def __init__(
        self,
        wind=(0.0, 0.0, 0.0),
        gust_m_s: float = 0.0,
        rng: np.random.Generator | None = None,
        vel_p: float = 1.8,
        vel_i: float = 0.4,
        pos_p: float = 0.95,
        tau_acc_s: float = 0.12,
        a_max: float = 5.0,
        drag: float = 0.15,
    ) -> None:
        self.vel_p, self.vel_i, self.pos_p, self.tau, self.a_max, self.drag = (
            vel_p,
            vel_i,
            pos_p,
            tau_acc_s,
            a_max,
            drag,
        )
        self.wind = list(wind)
        self.gust_m_s = gust_m_s
        self.rng = rng or np.random.default_rng(0)
        self.pos = [0.0, 0.0, -5.0]
        self.vel = [0.0, 0.0, 0.0]
        self.acc = [0.0, 0.0, 0.0]
        self.vint = [0.0, 0.0, 0.0]
        self.gust = [0.0, 0.0, 0.0]

    def step(self, dt, pos_sp=None, vel_sp=None, acc_ff=None):
        a_cmd = [0.0, 0.0, 0.0]
        noise = self.rng.normal(size=3) if self.gust_m_s > 0 else None
        for k in range(3):
            v_sp = vel_sp[k] if vel_sp is not None else 0.0
            if pos_sp is not None:
                v_sp += self.pos_p * (pos_sp[k] - self.pos[k])
            err = v_sp - self.vel[k]
            self.vint[k] = min(3.0, max(-3.0, self.vint[k] + err * dt))
            a_cmd[k] = self.vel_p * err + self.vel_i * self.vint[k] + (acc_ff[k] if acc_ff is not None else 0.0)
        h = math.hypot(a_cmd[0], a_cmd[1])
        if h > self.a_max:
            a_cmd[0] *= self.a_max / h
            a_cmd[1] *= self.a_max / h
        for k in range(3):
            self.acc[k] += (a_cmd[k] - self.acc[k]) * dt / self.tau
            if noise is not None:
                self.gust[k] += -self.gust[k] * dt / 2.0 + self.gust_m_s * math.sqrt(dt) * noise[k]
            air = self.vel[k] - (self.wind[k] + self.gust[k])
            self.vel[k] += (self.acc[k] - self.drag * air) * dt
            self.pos[k] += self.vel[k] * dt


def fly(
    mode: str,
    accuracy: float = 0.8,
    seed: int = 0,
    speed: float = 3.0,
    laps: int = 1,
    dt: float = 0.05,
    substeps: int = 2,
    wind=(0.0, 0.0, 0.0),
    gust: float = 0.0,
    period: float = 1.0,
    latency: float = 0.3,
    fresh_s: float = 1.0,
    config: ControlConfig = ControlConfig(),
    track_name: str = "runway",
) -> dict:
    track = make_track(track_name)
    gen = ReferenceGenerator(track, speed_m_s=speed, laps=laps)
    law = ControlLaw(mode, config, track)
    st = law.initial_state()
    veh = PointMassVehicle(wind=wind, gust_m_s=gust, rng=np.random.default_rng(seed + 1000))
    op = SimOperator(OperatorConfig(accuracy=accuracy, period_s=period, latency_s=latency, seed=seed))
    pending: list[tuple[float, BciCommand]] = []
    latest: BciCommand | None = None
    hint = None
    next_decision = period
    k = 0
    total = track.length_m * laps
    t = 0.0
    xt, alt, holders, vel_out = [], [], [], []
    progress_hint = 0.0
    completed = False
    t_max = gen.duration_s + 60.0
    while t < t_max:
        # operator decisions (observed now, delivered after the latency)
        while t >= next_decision - 1e-9:
            d = op.decide(k, tuple(veh.pos), tuple(veh.vel), 0.0, track, hint_s_m=hint)
            hint = d.s_m
            pending.append(
                (next_decision + latency, BciCommand(next_decision + latency, d.decoded, d.confidence, "sim"))
            )
            k += 1
            next_decision += period
        while pending and pending[0][0] <= t + 1e-9:
            latest = pending.pop(0)[1]
        fresh = latest if latest is not None and t - latest.t_s <= fresh_s else None
        ref = gen.at(t)
        st, out = law.step(st, ref, tuple(veh.pos), tuple(veh.vel), 0.0, fresh, dt)
        holders.append(out.authority.alpha)
        vel_out.append(out.vel_ned_m_s)
        for _ in range(substeps):
            veh.step(dt / substeps, out.pos_ned_m, out.vel_ned_m_s, out.acc_ned_m_s2)
        t += dt
        pr = track.project(tuple(veh.pos), hint_s_m=progress_hint)
        progress_hint = pr.s_m
        xt.append(pr.cross_track_m)
        alt.append(pr.altitude_error_m)
        if ref.done and pr.s_m >= total - 2.0:
            completed = True
            break
        if abs(pr.cross_track_m) > 60:
            break
    xt_a = np.array(xt)
    return {
        "mode": mode,
        "completed": completed,
        "rms_cross_track_m": float(np.sqrt(np.mean(xt_a**2))),
        "max_cross_track_m": float(np.abs(xt_a).max()),
        "rms_altitude_error_m": float(np.sqrt(np.mean(np.square(alt)))),
        "switches": int(st.arbiter.switches),
        "duration_s": t,
        "bci_authority_fraction": float(np.mean(holders)),
        "commands": k,
        "max_speed_out": float(np.max(np.linalg.norm(np.array(vel_out)[:, :2], axis=1))),
    }


@pytest.fixture(scope="module")
def results():
    out = {}
    for mode in ("autopilot", "auto", "fixed", "shared", "blend", "brain"):
        out[mode] = [fly(mode, seed=0)]
    return out


def _mean(rs, key):
    return float(np.mean([r[key] for r in rs]))


def test_auto_tracks_the_runway_within_0_3_m_and_beats_the_autopilot_baseline(results):
    auto = results["auto"][0]
    assert auto["completed"]
    assert auto["rms_cross_track_m"] <= 0.3
    assert auto["rms_cross_track_m"] < results["autopilot"][0]["rms_cross_track_m"]


def test_fuzzy_is_no_worse_than_fixed_gains(results):
    assert results["fixed"][0]["completed"]
    assert results["auto"][0]["rms_cross_track_m"] <= results["fixed"][0]["rms_cross_track_m"] * 1.02


def test_shared_and_blend_complete_within_1_m_and_beat_brain_only(results):
    for mode in ("shared", "blend"):
        assert all(r["completed"] for r in results[mode]), mode
        assert _mean(results[mode], "rms_cross_track_m") <= 1.0, mode
        assert _mean(results[mode], "rms_cross_track_m") < _mean(results["brain"], "rms_cross_track_m"), mode


def test_shared_gives_the_brain_real_authority_without_chattering(results):
    for r in results["shared"]:
        assert 0.2 < r["bci_authority_fraction"] < 1.0
        assert r["switches"] >= 2
        assert r["switches"] <= r["duration_s"] / 2.0  # at most one switch per 2 s on average


def test_output_horizontal_speed_never_exceeds_max_speed_xy(results):
    for rs in results.values():
        for r in rs:
            assert r["max_speed_out"] <= ControlConfig().max_speed_xy_m_s + 1e-9


def test_auto_shared_and_blend_complete_within_1_5_m_in_wind_and_gusts():
    for mode in ("auto", "shared", "blend"):
        r = fly(mode, wind=(0.0, 3.0, 0.0), gust=1.0, seed=3)
        assert r["completed"], r
        assert r["rms_cross_track_m"] < 1.5, r


# --- on the bundled mock's dynamics (sitl_mock.sim: rigid body + PX4-like cascade) ------------------------


def fly_mock(mode: str, seed: int = 0, wind=(0.0, 0.0, 0.0), gust: float = 0.0, hz: int = 25) -> dict:
    """A short runway (60 m straights, 25 m arcs) on `sitl_mock.sim.Simulator`, vel+acc targets at `hz`."""
    nan = float("nan")
    sim = sim_mod.Simulator(seed=seed)
    sim.motors_armed = True
    sim.set_wind(wind, gust)
    sim.set_target(sim_mod.Target(pos_ned_m=(0.0, 0.0, -5.0), yaw_rad=0.0))
    sim.step(int(6.0 / sim.dt_s))  # take off and settle
    track = make_track("runway", straight_m=60.0, radius_m=25.0)
    gen = ReferenceGenerator(track, speed_m_s=3.0)
    law = ControlLaw(mode, ControlConfig(), track)
    st = law.initial_state()
    dt = 1.0 / hz
    n = round(dt / sim.dt_s)
    assert abs(n * sim.dt_s - dt) < 1e-9  # control period a whole number of physics steps
    xt, hint, t = [], 0.0, 0.0
    while t < gen.duration_s:
        m = sim.measured()
        st, out = law.step(st, gen.at(t), m.pos_ned_m, m.vel_ned_m_s, m.yaw_rad, None, dt)

        def f(v):
            return v if v is not None else (nan, nan, nan)

        sim.set_target(
            sim_mod.Target(
                pos_ned_m=f(out.pos_ned_m),
                vel_ned_m_s=f(out.vel_ned_m_s),
                acc_ned_m_s2=f(out.acc_ned_m_s2),
                yaw_rad=nan if out.yaw_rad is None else out.yaw_rad,
            )
        )
        sim.step(n)
        t += dt
        pr = track.project(sim.state().pos_ned_m, hint_s_m=hint)
        hint = pr.s_m
        xt.append(pr.cross_track_m)
    return {"rms_cross_track_m": float(np.sqrt(np.mean(np.square(xt)))), "progress_m": hint, "length_m": track.length_m}


def test_on_the_mock_auto_beats_the_autopilot_baseline_and_fuzzy_beats_fixed_in_wind():
    calm = {m: fly_mock(m) for m in ("autopilot", "auto")}
    assert calm["auto"]["progress_m"] == pytest.approx(calm["auto"]["length_m"], abs=1.0)
    assert calm["auto"]["rms_cross_track_m"] < calm["autopilot"]["rms_cross_track_m"]
    windy = {m: fly_mock(m, wind=(0.0, 3.0, 0.0), gust=1.0, seed=1) for m in ("auto", "fixed")}
    assert windy["auto"]["rms_cross_track_m"] <= windy["fixed"]["rms_cross_track_m"] * 1.02
    assert windy["auto"]["rms_cross_track_m"] < 0.3
