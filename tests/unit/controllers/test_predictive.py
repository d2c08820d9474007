"""The predicting switching arbiter (switching.judge = predicted), its hand-over ramp and `BrainPilot.preview`:
pure, dt-injected; the paper's rule is what it was when the options are off."""

from __future__ import annotations

import math
from dataclasses import replace

import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from controllers.arbiter import FlightStatus, SwitchingArbiter, SwitchingConfig, SwitchJudge, blend
from controllers.intents import PREVIEW_STEP_S, BrainPilot, BrainPilotState
from controllers.shared import ControlConfig, ControlLaw
from controllers.trajectory import ReferenceGenerator, make_track
from gcs.core.types import AuthorityHolder, BciCommand, Intent
from tests.support.strategies import outputs_within_limits, samples

DT = 0.05
PRED = SwitchingConfig(judge=SwitchJudge.PREDICTED, brain_dwell_s=0.0, assistant_dwell_s=0.0)


def good(**kw) -> FlightStatus:
    base = dict(speed_m_s=3.0, fence_margin_m=200.0, bci_confidence=0.8, bci_age_s=0.2)
    base.update(kw)
    return FlightStatus(**base)


# --- BrainPilot.preview --------------------------------------------------------------------------------------


def test_preview_of_a_straight_cruise_is_speed_times_horizon():
    pilot = BrainPilot()
    s = BrainPilotState(heading_rad=0.0, speed_m_s=3.0, intent=Intent.FORWARD, command_age_s=0.0)
    pv = pilot.preview(s, (0.0, 0.0, -5.0), (3.0, 0.0, 0.0), horizon_s=2.0, response_tau_s=0.0)
    assert pv.pos_ned_m == pytest.approx((6.0, 0.0, -5.0))
    assert pilot.preview(s, (1.0, 2.0, -5.0), (3.0, 0.0, 0.0), horizon_s=0.0).pos_ned_m == (1.0, 2.0, -5.0)


def test_preview_runs_out_the_command_s_hold_then_flies_idle():
    pilot = BrainPilot()  # right turns at 10 deg/s for a 1 s hold, then forward
    s = BrainPilotState(heading_rad=0.0, speed_m_s=3.0, intent=Intent.RIGHT, command_age_s=0.5)
    pv = pilot.preview(s, (0.0, 0.0, -5.0), (3.0, 0.0, 0.0), horizon_s=3.0, response_tau_s=0.0)
    # 0.5 s of the hold left: 5 deg, to within one preview step (0.25 s at 10 deg/s)
    assert math.radians(5.0) <= pv.heading_rad <= math.radians(7.5) + 1e-9
    assert pv.pos_ned_m[1] > 0.5  # it went right (east, heading north)
    up = replace(s, intent=Intent.UP, command_age_s=0.0)
    climbed = pilot.preview(up, (0.0, 0.0, -5.0), (3.0, 0.0, 0.0), 2.0, 0.0).pos_ned_m[2] + 5.0
    assert -0.5 - 0.5 * PREVIEW_STEP_S - 1e-9 <= climbed <= -0.5  # 1 s at 0.5 m/s up, to within one step


def test_preview_lags_the_vehicle_s_velocity_behind_the_command():
    pilot = BrainPilot()
    s = BrainPilotState(heading_rad=math.pi / 2, speed_m_s=3.0, intent=Intent.FORWARD, command_age_s=0.0)
    fast = pilot.preview(s, (0.0, 0.0, 0.0), (3.0, 0.0, 0.0), 1.0, response_tau_s=0.0)
    slow = pilot.preview(s, (0.0, 0.0, 0.0), (3.0, 0.0, 0.0), 1.0, response_tau_s=1.0)
    # without lag only the first step's trapezoid still sees the old velocity
    assert fast.pos_ned_m[0] == pytest.approx(1.5 * PREVIEW_STEP_S) and fast.pos_ned_m[1] == pytest.approx(
        3.0 * (1.0 - 0.5 * PREVIEW_STEP_S)
    )
    assert slow.pos_ned_m[0] > 1.0 and slow.pos_ned_m[1] < 2.0  # still carried north by the old velocity
    assert slow.vel_ned_m_s[1] == pytest.approx(3.0 * (1 - math.exp(-1.0)), rel=1e-9)  # the lag, per step exact
    with pytest.raises(ValueError):
        pilot.preview(s, (0.0, 0.0, 0.0), (0.0, 0.0, 0.0), -1.0)


# --- the arbiter ---------------------------------------------------------------------------------------------


def test_the_brain_loses_authority_when_its_prediction_leaves_the_corridor():
    arb = SwitchingArbiter(PRED)
    s = replace(arb.initial_state(), holder=AuthorityHolder.BRAIN, alpha=1.0)
    now, ahead = good(cross_track_m=0.3), good(cross_track_m=1.2)
    _, a1 = arb.step(s, now, DT, predicted=ahead)
    assert a1.holder == "assistant" and a1.extra["switched"] and a1.extra["on_prediction"]
    assert a1.score == pytest.approx(0.3) and a1.extra["predicted_score"] == pytest.approx(1.2)
    # the paper's rule on the same status keeps the brain
    paper = SwitchingArbiter(replace(PRED, judge=SwitchJudge.CURRENT))
    assert paper.step(s, now, DT, predicted=ahead)[1].holder == "brain"


def test_the_brain_gets_it_back_when_its_command_leads_back_but_not_from_outside_the_threshold():
    arb = SwitchingArbiter(PRED)
    s = arb.initial_state()  # the assistant holds
    _, a1 = arb.step(s, good(cross_track_m=0.6), DT, predicted=good(cross_track_m=0.1))
    assert a1.holder == "brain" and a1.extra["on_prediction"]  # 0.6 > release: the current rule would wait
    _, a2 = arb.step(s, good(cross_track_m=1.1), DT, predicted=good(cross_track_m=0.0))
    assert a2.holder == "assistant"  # still off the corridor now: no hand-back, whatever the prediction
    _, a3 = arb.step(s, good(cross_track_m=0.2), DT, predicted=good(cross_track_m=0.2))
    assert a3.holder == "brain" and not a3.extra["on_prediction"]  # the current status agrees


def test_hard_threshold_and_stream_problems_still_act_on_the_current_status_at_once():
    arb = SwitchingArbiter(replace(PRED, brain_dwell_s=5.0, handover_ramp_s=2.0))
    s = replace(arb.initial_state(), holder=AuthorityHolder.BRAIN, alpha=1.0)
    _, a = arb.step(s, good(cross_track_m=1.6), DT, predicted=good())
    assert a.holder == "assistant" and a.alpha == 0.0 and not a.extra["on_prediction"]
    _, b = arb.step(s, good(bci_age_s=math.inf), DT, predicted=good())
    assert b.holder == "assistant" and b.alpha == 0.0
    _, c = arb.step(s, good(cross_track_m=0.3), DT, predicted=good(cross_track_m=1.2))
    assert c.holder == "brain"  # the brain's dwell holds off a soft, predicted hand-over


def test_handover_ramp_moves_alpha_linearly_over_its_time():
    ramp = 0.5
    arb = SwitchingArbiter(SwitchingConfig(brain_dwell_s=0.0, assistant_dwell_s=0.0, handover_ramp_s=ramp))
    s = arb.initial_state()
    alphas = []
    for _ in range(15):
        s, a = arb.step(s, good(), DT)
        alphas.append(a.alpha)
    assert a.holder == "brain" and s.switches == 1
    assert alphas[:10] == pytest.approx([DT / ramp * (k + 1) for k in range(10)])
    assert alphas[10:] == [1.0] * 5
    s, a = arb.step(s, good(cross_track_m=1.1), DT)  # a soft hand-over: ramps down
    assert a.holder == "assistant" and a.alpha == pytest.approx(1.0 - DT / ramp)


@settings(max_examples=100, deadline=None)
@given(
    st.lists(
        st.tuples(
            st.floats(-3, 3), st.floats(-2, 2), st.sampled_from([0.1, 0.5, math.inf]), st.floats(0, 1), st.floats(-3, 3)
        ),
        min_size=1,
        max_size=60,
    )
)
def test_paper_rule_is_unchanged_when_the_prediction_is_the_current_status(seq):
    """judge = predicted with the prediction equal to now, or judge = current given any prediction: the same
    decisions as the paper's rule (the options off are the rule as it was)."""
    paper, pred = SwitchingArbiter(), SwitchingArbiter(SwitchingConfig(judge=SwitchJudge.PREDICTED))
    sp = sq = sr = paper.initial_state()
    for xt, alt, age, conf, other in seq:
        st_ = good(cross_track_m=xt, altitude_error_m=alt, bci_age_s=age, bci_confidence=conf)
        sp, ap = paper.step(sp, st_, DT)
        sq, aq = pred.step(sq, st_, DT, predicted=st_)
        sr, ar = paper.step(sr, st_, DT, predicted=replace(st_, cross_track_m=other))
        assert (ap.holder, ap.alpha, ap.reason) == (aq.holder, aq.alpha, aq.reason.replace(" in 1.5 s", ""))
        assert (ap.holder, ap.alpha, ap.reason, ap.extra) == (ar.holder, ar.alpha, ar.reason, ar.extra)


def test_bad_options_are_rejected():
    with pytest.raises(ValueError, match="horizon_s"):
        SwitchingConfig(horizon_s=-1.0)
    with pytest.raises(ValueError, match="handover_ramp_s"):
        SwitchingConfig(handover_ramp_s=-0.1)


# --- the control law -----------------------------------------------------------------------------------------

TRACK = make_track("runway")
GEN = ReferenceGenerator(TRACK, speed_m_s=3.0)


def _law(**switching) -> ControlLaw:
    return ControlLaw("shared", ControlConfig(switching=SwitchingConfig(**switching)), TRACK)


def test_predicted_status_sees_where_a_turn_command_leads():
    law = _law(judge=SwitchJudge.PREDICTED, horizon_s=2.0, response_tau_s=0.0)
    s = law.initial_state()
    ref = GEN.at(10.0)  # on the first straight, heading north
    s = replace(s, brain=replace(s.brain, heading_rad=ref.yaw_rad, speed_m_s=3.0))
    status, s_m = law.status(s, ref, ref.pos_ned_m, ref.vel_ned_m_s, None)
    assert status.cross_track_m == pytest.approx(0.0, abs=1e-6)
    bci = BciCommand(10.0, Intent.RIGHT, 0.9, "t")
    ahead = law.predicted_status(s, status, ref, ref.pos_ned_m, ref.vel_ned_m_s, bci, DT, s_m)
    # 1 s of a 10 deg/s right turn, then 1 s straight: about 3 m * (sin 5 deg + sin 10 deg) to the right
    assert ahead.cross_track_m == pytest.approx(3.0 * (math.sin(math.radians(5)) + math.sin(math.radians(10))), rel=0.1)
    assert ahead.heading_error_rad == pytest.approx(math.radians(10.0), abs=math.radians(1.0))
    fwd = law.predicted_status(
        s, status, ref, ref.pos_ned_m, ref.vel_ned_m_s, replace(bci, intent=Intent.FORWARD), DT, s_m
    )
    assert abs(fwd.cross_track_m) < 0.01


def test_shared_with_a_ramp_mixes_the_two_commands_while_alpha_moves():
    law = _law(handover_ramp_s=1.0, assistant_dwell_s=0.0)
    s = law.initial_state()
    mixed = 0
    for i in range(60):
        ref = GEN.at(i * DT)
        bci = BciCommand(i // 20, Intent.LEFT, 0.9, "t")
        before = s
        s, out = law.step(s, ref, ref.pos_ned_m, ref.vel_ned_m_s, ref.yaw_rad, bci, DT)
        a = out.authority.alpha
        if 0.0 < a < 1.0:
            mixed += 1
            assert out.authority.holder == "brain"
            b = out.diagnostics["brain"]
            b_vel = (b["speed_m_s"] * math.cos(b["heading_rad"]), b["speed_m_s"] * math.sin(b["heading_rad"]), 0.0)
            a_vel = law.assistant.step(before.assistant, ref, ref.pos_ned_m, ref.vel_ned_m_s, DT)[1].vel_ned_m_s
            assert out.vel_ned_m_s == pytest.approx(blend(a, b_vel, a_vel), abs=1e-9)
    assert mixed == 19 and s.arbiter.alpha == 1.0  # 1 s of ramp at 20 Hz (0 < alpha < 1 on 19 ticks)


@settings(max_examples=100, deadline=None)
@given(
    st.floats(0, 3),
    st.floats(0, 2),
    samples,
)
def test_predicted_shared_output_stays_within_the_limits_and_alpha_in_0_1(horizon, ramp, ticks):
    law = _law(judge=SwitchJudge.PREDICTED, horizon_s=horizon, handover_ramp_s=ramp)
    for out in outputs_within_limits(law, ticks, GEN, DT):
        assert math.isfinite(out.authority.extra["predicted_score"])
