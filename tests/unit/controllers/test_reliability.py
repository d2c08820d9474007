"""The operator-reliability adaptation of the switching arbiter (switching.adapt = reliability): the estimator
(pure, per command, dt-injected), the factors it gives the arbiter, and the arbiter and control law using them;
off, the arbiter is what it was."""

from __future__ import annotations

import math
from dataclasses import replace

import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from controllers.arbiter import FlightStatus, SwitchAdapt, SwitchingArbiter, SwitchingConfig, SwitchJudge
from controllers.reliability import Evidence, Judgement, OperatorReliability, ReliabilityConfig, disagrees, leads_out
from controllers.shared import ControlConfig, ControlLaw
from controllers.trajectory import ReferenceGenerator, make_track
from gcs.core.types import AuthorityHolder, BciCommand, Intent
from tests.support.strategies import outputs_within_limits, samples

DT = 0.05


def _j(t: float, predicted: float, current: float = 0.2, threshold: float = 1.0) -> Judgement:
    return Judgement(t, predicted, current, threshold)


def test_a_command_leads_out_only_past_the_threshold_and_further_than_now():
    assert leads_out(_j(0, 1.2, current=0.3))
    assert not leads_out(_j(0, 0.9, current=0.3))  # below the threshold
    assert not leads_out(_j(0, 1.2, current=1.4))  # past it, but leading back in
    assert leads_out(_j(0, math.nan))  # an unknown prediction counts against the command


def test_a_command_agrees_when_it_leads_within_the_margin_of_the_best_one():
    j = Judgement(0.0, 0.45, 0.2, 1.0, best_score=0.3)
    assert not disagrees(j, 0.2) and disagrees(j, 0.1)
    assert not leads_out(j)  # on the other evidence: below the threshold, so not bad
    assert disagrees(Judgement(0.0, 0.3, 0.2, 1.0), 0.1)  # no best known: counts against it
    rel = OperatorReliability(ReliabilityConfig(memory=2.0, evidence=Evidence.AGREES, margin=0.1))
    assert rel.step(rel.initial_state(), DT, j).estimate == pytest.approx(0.5)


def test_each_new_command_moves_the_estimate_a_memory_th_of_the_way_and_counts_once():
    rel = OperatorReliability(ReliabilityConfig(memory=4.0))
    s = rel.initial_state()
    assert s.estimate == 1.0 and rel.adaptation(s) == 0.0
    s = rel.step(s, DT, _j(1.0, 1.5))  # bad
    assert s.estimate == pytest.approx(0.75) and (s.commands, s.bad) == (1, 1)
    s = rel.step(s, DT, _j(1.0, 1.5))  # the same command handed over again: no change
    s = rel.step(s, DT, None)
    assert s.estimate == pytest.approx(0.75) and s.commands == 1 and s.t_s == pytest.approx(3 * DT)
    s = rel.step(s, DT, _j(2.0, 0.1))  # good
    assert s.estimate == pytest.approx(0.75 + 0.25 * 0.25) and (s.commands, s.bad) == (2, 1)
    with pytest.raises(ValueError):
        rel.step(s, -1.0, None)


def test_adaptation_is_linear_between_reliable_and_unreliable_and_scales_follow_it():
    cfg = ReliabilityConfig(reliable=0.9, unreliable=0.7, threshold_scale=0.6, dwell_scale=3.0, brain_dwell_scale=0.2)
    rel = OperatorReliability(cfg)
    base = rel.initial_state()
    for est, u in ((1.0, 0.0), (0.9, 0.0), (0.8, 0.5), (0.7, 1.0), (0.2, 1.0)):
        s = replace(base, estimate=est)
        assert rel.adaptation(s) == pytest.approx(u)
        th, dwell, brain_dwell = rel.scales(s)
        assert th == pytest.approx(1.0 - 0.4 * u) and dwell == pytest.approx(1.0 + 2.0 * u)
        assert brain_dwell == pytest.approx(1.0 - 0.8 * u)


@pytest.mark.parametrize(
    "kw",
    [
        {"memory": 0.5},
        {"reliable": 0.6, "unreliable": 0.7},
        {"reliable": 1.1},
        {"threshold_scale": 0.0},
        {"threshold_scale": 1.2},
        {"dwell_scale": 0.9},
        {"margin": -0.1},
        {"brain_dwell_scale": 1.5},
    ],
)
def test_bad_settings_are_rejected(kw):
    with pytest.raises(ValueError):
        ReliabilityConfig(**kw)


@settings(max_examples=100, deadline=None)
@given(st.lists(st.tuples(st.floats(0, 3), st.floats(0, 3)), min_size=1, max_size=80), st.floats(1, 100))
def test_estimate_and_adaptation_stay_in_0_1(seq, memory):
    rel = OperatorReliability(ReliabilityConfig(memory=memory))
    s = rel.initial_state()
    for k, (pred, cur) in enumerate(seq):
        s = rel.step(s, DT, _j(float(k), pred, cur))
        assert 0.0 <= s.estimate <= 1.0 and 0.0 <= rel.adaptation(s) <= 1.0
        th, dwell, brain_dwell = rel.scales(s)
        assert 0.0 < th <= 1.0 and dwell >= 1.0 and 0.0 <= brain_dwell <= 1.0


# --- the arbiter with the factors ------------------------------------------------------------------------------


def good(**kw) -> FlightStatus:
    base = dict(speed_m_s=3.0, fence_margin_m=200.0, bci_confidence=0.8, bci_age_s=0.2)
    base.update(kw)
    return FlightStatus(**base)


def test_scaled_threshold_hands_over_earlier_and_scaled_dwell_holds_the_assistant_longer():
    arb = SwitchingArbiter(SwitchingConfig(brain_dwell_s=0.0, assistant_dwell_s=1.0))
    brain = replace(arb.initial_state(), holder=AuthorityHolder.BRAIN, alpha=1.0)
    st_ = good(cross_track_m=0.8)  # score 0.8 < threshold 1.0
    assert arb.step(brain, st_, DT)[1].holder == "brain"
    assert arb.step(brain, st_, DT, scales=(1.0, 1.0, 1.0))[1].holder == "brain"
    assert arb.step(brain, st_, DT, scales=(0.75, 1.0, 1.0))[1].holder == "assistant"  # threshold 0.75
    held = replace(arb.initial_state(), since_switch_s=1.5)  # the assistant, 1.5 s after its take-over
    assert arb.step(held, good(), DT)[1].holder == "brain"
    assert arb.step(held, good(), DT, scales=(1.0, 2.0, 1.0))[1].holder == "assistant"  # dwell 2 s
    soft = good(cross_track_m=1.2)  # past the threshold, below the hard one: the brain's dwell holds it off
    dwelt = SwitchingArbiter(SwitchingConfig(brain_dwell_s=2.0))
    assert dwelt.step(brain, soft, DT)[1].holder == "brain"
    assert dwelt.step(brain, soft, DT, scales=(1.0, 1.0, 0.0))[1].holder == "assistant"  # no brain dwell
    # the release scales with the threshold: 0.3 is below 0.35 but not below 0.35 * 0.75
    assert arb.step(held, good(cross_track_m=0.3), DT)[1].holder == "brain"
    assert arb.step(held, good(cross_track_m=0.3), DT, scales=(0.75, 1.0, 1.0))[1].holder == "assistant"


@settings(max_examples=100, deadline=None)
@given(st.lists(st.tuples(st.floats(-3, 3), st.sampled_from([0.1, math.inf]), st.floats(0, 1)), max_size=60))
def test_unit_scales_are_the_arbiter_as_configured(seq):
    arb = SwitchingArbiter(SwitchingConfig(judge=SwitchJudge.PREDICTED))
    a = b = arb.initial_state()
    for xt, age, conf in seq:
        st_ = good(cross_track_m=xt, bci_age_s=age, bci_confidence=conf)
        a, x = arb.step(a, st_, DT, predicted=st_)
        b, y = arb.step(b, st_, DT, predicted=st_, scales=(1.0, 1.0, 1.0))
        assert (x.holder, x.alpha, x.reason, x.extra) == (y.holder, y.alpha, y.reason, y.extra)


# --- the control law --------------------------------------------------------------------------------------------

TRACK = make_track("runway")
GEN = ReferenceGenerator(TRACK, speed_m_s=3.0)


def _law(**switching) -> ControlLaw:
    return ControlLaw("shared", ControlConfig(switching=SwitchingConfig(**switching)), TRACK)


def _fly(law: ControlLaw, intents: list[Intent]):
    """The vehicle on the reference, one command per second (20 ticks), each intent in turn."""
    s = law.initial_state()
    outs = []
    for i in range(20 * len(intents)):
        ref = GEN.at(10.0 + i * DT)
        bci = BciCommand(float(i // 20), intents[i // 20], 0.9, "t")
        s, out = law.step(s, ref, ref.pos_ned_m, ref.vel_ned_m_s, ref.yaw_rad, bci, DT)
        outs.append(out)
    return s, outs


def test_the_law_judges_each_new_command_and_adapts_to_an_operator_whose_commands_lead_out():
    rel = ReliabilityConfig(memory=5.0, reliable=0.9, unreliable=0.5, threshold_scale=0.5, dwell_scale=3.0)
    kw = dict(horizon_s=2.0, response_tau_s=0.0, adapt=SwitchAdapt.RELIABILITY, reliability=rel)
    law = _law(**kw, score=replace(SwitchingConfig().score, cross_track_limit_m=0.5))
    s, outs = _fly(law, [Intent.FORWARD] * 4)  # commands that keep the vehicle on the track
    assert s.reliability.commands == 4 and s.reliability.bad == 0 and s.reliability.estimate == 1.0
    assert outs[-1].authority.extra["adaptation"] == 0.0
    s, outs = _fly(law, [Intent.RIGHT, Intent.LEFT] * 3)  # turns that lead ~0.8 m off in 2 s
    assert s.reliability.commands == 6 and s.reliability.bad >= 3
    assert s.reliability.estimate < 0.9 and outs[-1].authority.extra["adaptation"] > 0.0
    assert outs[-1].authority.extra["reliability"] == s.reliability.estimate
    # agreeing with the best command: a climb on the straight does no harm yet (0.5 m off the altitude in 2 s,
    # below the threshold), but it is not what the best command (forward) would do; forward agrees
    agree = _law(**{**kw, "reliability": replace(rel, evidence=Evidence.AGREES, margin=0.05)})
    s, _ = _fly(agree, [Intent.FORWARD, Intent.UP, Intent.FORWARD, Intent.UP])
    assert (s.reliability.commands, s.reliability.bad) == (4, 2)
    s, _ = _fly(law, [Intent.FORWARD, Intent.UP, Intent.FORWARD, Intent.UP])
    assert (s.reliability.commands, s.reliability.bad) == (4, 0)  # leads_out: none leads out
    # off (the default): nothing judged, nothing in the authority
    off, outs = _fly(_law(horizon_s=2.0, response_tau_s=0.0), [Intent.RIGHT, Intent.LEFT] * 3)
    assert off.reliability.commands == 0 and "adaptation" not in outs[-1].authority.extra


@settings(max_examples=60, deadline=None)
@given(samples)
def test_adapting_law_stays_within_the_limits_with_the_estimate_in_0_1(ticks):
    law = _law(judge=SwitchJudge.PREDICTED, adapt=SwitchAdapt.RELIABILITY, handover_ramp_s=1.0)
    for out in outputs_within_limits(law, ticks, GEN, DT):
        assert 0.0 <= out.authority.extra["reliability"] <= 1.0
