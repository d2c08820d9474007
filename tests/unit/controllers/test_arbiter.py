"""Shared-control arbiters and the ControlLaw: bounds, bad streams, dwell/hysteresis, limits, hand-over."""

from __future__ import annotations

import math

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from controllers.arbiter import (
    BlendArbiter,
    BlendConfig,
    FlightStatus,
    ScoreConfig,
    SwitchingArbiter,
    SwitchingConfig,
    blend,
    score_status,
    stream_problem,
)
from controllers.shared import MODES, ControlConfig, ControlLaw
from controllers.trajectory import ReferenceGenerator, make_track
from gcs.core.types import Authority, BciCommand, Intent
from tests.support.strategies import outputs_within_limits, samples

DT = 0.05

statuses = st.builds(
    FlightStatus,
    cross_track_m=st.floats(-5, 5),
    altitude_error_m=st.floats(-3, 3),
    along_track_m=st.floats(-30, 30),
    speed_m_s=st.floats(0, 10),
    heading_error_rad=st.floats(-3.2, 3.2),
    fence_margin_m=st.one_of(st.floats(-5, 100), st.just(math.inf)),
    bci_confidence=st.floats(0, 1),
    bci_age_s=st.one_of(st.floats(0, 5), st.just(math.inf)),
)


def good(**kw) -> FlightStatus:
    base = dict(
        cross_track_m=0.0,
        altitude_error_m=0.0,
        along_track_m=0.0,
        speed_m_s=3.0,
        fence_margin_m=200.0,
        bci_confidence=0.8,
        bci_age_s=0.2,
    )
    base.update(kw)
    return FlightStatus(**base)


def run_switching(seq, arb=None):
    arb = arb or SwitchingArbiter()
    s = arb.initial_state()
    auths = []
    for status in seq:
        s, a = arb.step(s, status, DT)
        auths.append(a)
    return s, auths


def test_score_is_the_worst_component():
    c = ScoreConfig()
    score, worst, _comp = score_status(good(cross_track_m=-0.75), c)
    assert worst == "cross_track" and score == pytest.approx(0.5)
    score, worst, _ = score_status(good(fence_margin_m=5.0), c)
    assert worst == "fence" and score == pytest.approx(0.75)
    assert score_status(good(speed_m_s=3.0), c)[2]["speed"] == 0.0
    assert stream_problem(good(), c) == ""
    assert stream_problem(good(bci_age_s=math.inf), c) == "no BCI command"
    assert stream_problem(good(bci_age_s=9.0), c) == "BCI stale"
    assert stream_problem(good(bci_confidence=0.0), c) == "BCI confidence low"


def test_switching_hands_over_with_hysteresis_and_dwell():
    _s, auths = run_switching([good()] * 100)  # 5 s of good flight: the brain takes over
    assert auths[0].holder == "assistant" and auths[-1].holder == "brain"
    assert sum(a.extra["switched"] for a in auths) == 1 and isinstance(auths[-1], Authority)
    # score between release and threshold: nobody switches
    lim = SwitchingConfig().score.cross_track_limit_m
    mid = [good(cross_track_m=0.9 * lim)] * 200
    _, a2 = run_switching([good()] * 100 + mid)
    assert all(a.holder == "brain" for a in a2[100:])
    # deviation beyond the threshold: the assistant takes over, and keeps it until below release
    seq = [good()] * 200 + [good(cross_track_m=1.1 * lim)] * 10 + [good(cross_track_m=0.6 * lim)] * 200 + [good()] * 100
    _, a3 = run_switching(seq)
    holders = [a.holder for a in a3]
    assert holders[199] == "brain" and holders[200] == "assistant"
    assert all(h == "assistant" for h in holders[200:410])
    assert holders[-1] == "brain"
    back = next(i for i in range(410, len(holders)) if holders[i] == "brain")
    assert (back - 200) * DT >= SwitchingConfig().assistant_dwell_s - 1e-9


def test_brain_dwell_delays_a_soft_handover_but_not_a_hard_one():
    cfg = SwitchingConfig()
    s, _ = run_switching([good()] * 81)  # brain took over at 4 s (tick 80)
    assert s.holder == "brain" and s.since_switch_s < cfg.brain_dwell_s
    arb = SwitchingArbiter(cfg)
    lim = cfg.score.cross_track_limit_m
    _s_soft, a = arb.step(s, good(cross_track_m=1.2 * lim), DT)  # score 1.2: soft, dwell not over
    assert a.holder == "brain"
    _s_hard, a = arb.step(s, good(cross_track_m=1.7 * lim), DT)  # score 1.7: hard
    assert a.holder == "assistant" and a.extra["switched"]
    _, a = arb.step(s, good(bci_confidence=0.0), DT)
    assert a.holder == "assistant" and "confidence" in a.reason


@settings(max_examples=300, deadline=None)
@given(st.lists(statuses, min_size=1, max_size=400))
def test_switching_properties(seq):
    s, auths = run_switching(seq)
    c = ScoreConfig()
    for status, a in zip(seq, auths):
        assert a.alpha in (0.0, 1.0) and a.holder in ("brain", "assistant")
        if stream_problem(status, c):  # zero confidence, stale or absent: assistant
            assert a.holder == "assistant" and a.alpha == 0.0
    duration = len(seq) * DT
    assert s.switches <= duration / 2.0 + 1  # never more than one switch per 2 s on average


@settings(max_examples=200, deadline=None)
@given(st.lists(statuses, min_size=1, max_size=300))
def test_blend_properties(seq):
    arb = BlendArbiter()
    s = arb.initial_state()
    prev = 0.0
    for status in seq:
        s, a = arb.step(s, status, DT)
        assert 0.0 <= a.alpha <= BlendConfig().alpha_max + 1e-12 and a.holder == "blend"
        assert a.alpha - prev <= BlendConfig().rise_per_s * DT + 1e-12
        if stream_problem(status, ScoreConfig()):
            assert a.alpha == 0.0
        prev = a.alpha
    assert s.switches == 0


def test_blend_alpha_falls_with_the_score_and_rises_with_confidence():
    arb = BlendArbiter()

    def settle(status):
        s = arb.initial_state()
        for _ in range(200):
            s, a = arb.step(s, status, DT)
        return a.alpha

    assert settle(good(cross_track_m=0.1)) == pytest.approx(BlendConfig().alpha_max * math.sqrt((0.8 - 0.3) / 0.7))
    assert settle(good(cross_track_m=1.2)) < settle(good(cross_track_m=0.6)) < settle(good(cross_track_m=0.1))
    assert settle(good(cross_track_m=2.0)) == 0.0
    assert settle(good(bci_confidence=0.5)) < settle(good(bci_confidence=0.95))


@given(st.floats(-1, 2), st.tuples(*[st.floats(-5, 5)] * 3), st.tuples(*[st.floats(-5, 5)] * 3))
def test_blend_mixes_within_the_hull(alpha, b, a):
    out = blend(alpha, b, a)
    for o, x, y in zip(out, b, a):
        assert min(x, y) - 1e-9 <= o <= max(x, y) + 1e-9
    assert blend(0.0, b, a) == pytest.approx(a) and blend(1.0, b, a) == pytest.approx(b)


# --- the control law --------------------------------------------------------------------------------------

TRACK = make_track("runway")
GEN = ReferenceGenerator(TRACK, speed_m_s=3.0)


@settings(max_examples=150, deadline=None)
@given(
    st.sampled_from(MODES),
    samples,
)
def test_control_law_output_never_exceeds_the_limits(mode, ticks):
    law = ControlLaw(mode, ControlConfig(), TRACK)
    for out in outputs_within_limits(law, ticks, GEN, DT):
        if mode in ("auto", "fixed", "autopilot"):
            assert out.authority.alpha == 0.0


@pytest.mark.parametrize("mode", ["shared", "blend"])
def test_no_command_or_zero_confidence_means_full_assistant(mode):
    for conf in (None, 0.0):
        law = ControlLaw(mode, ControlConfig(), TRACK)
        s = law.initial_state()
        for i in range(400):
            bci = None if conf is None else BciCommand(i * 0.5, Intent.LEFT, conf, "test")
            ref = GEN.at(i * DT)
            s, out = law.step(s, ref, ref.pos_ned_m, ref.vel_ned_m_s, ref.yaw_rad, bci, DT)
            assert out.authority.alpha == 0.0
        assert s.arbiter.switches == 0


def test_shared_gives_the_brain_authority_and_takes_it_back_when_the_stream_stops():
    law = ControlLaw("shared", ControlConfig(), TRACK)
    s = law.initial_state()
    alphas = []
    for i in range(600):
        t = i * DT
        ref = GEN.at(t)
        bci = BciCommand(math.floor(t), Intent.FORWARD, 0.9, "test") if t < 15 else None
        s, out = law.step(s, ref, ref.pos_ned_m, ref.vel_ned_m_s, ref.yaw_rad, bci, DT)
        alphas.append(out.authority.alpha)
    alphas = np.array(alphas)
    assert alphas[150:290].min() == 1.0  # brain flies from ~4 s
    stale = ScoreConfig().stale_s
    assert alphas[int((15 + stale + 0.2) / DT) :].max() == 0.0  # stale stream: the assistant, at once


def test_hand_over_to_the_assistant_is_bumpless():
    law = ControlLaw("shared", ControlConfig(), TRACK)
    s = law.initial_state()
    ref = None
    for i in range(120):  # brain flying straight, 6 s
        ref = GEN.at(i * DT)
        s, out = law.step(
            s, ref, ref.pos_ned_m, ref.vel_ned_m_s, 0.0, BciCommand(i // 20, Intent.FORWARD, 0.9, "t"), DT
        )
    assert out.authority.holder == "brain"
    applied = out.vel_ned_m_s
    ref = GEN.at(120 * DT)
    off = (ref.pos_ned_m[0], ref.pos_ned_m[1] + 2.5, ref.pos_ned_m[2])  # suddenly 2.5 m right: hard hand-over
    _s2, out2 = law.step(s, ref, off, applied, 0.0, BciCommand(6, Intent.FORWARD, 0.9, "t"), DT)
    assert out2.authority.holder == "assistant" and out2.authority.extra["switched"]
    assert np.linalg.norm(np.subtract(out2.vel_ned_m_s, applied)) < 0.2
    # without reseeding, the PID's own command would have jumped
    raw = law.assistant.step(s.assistant, ref, off, applied, DT)[1].vel_ned_m_s
    assert np.linalg.norm(np.subtract(raw, applied)) > 1.0


def test_bad_mode_is_rejected():
    with pytest.raises(ValueError, match="unknown control mode"):
        ControlLaw("telepathy")
