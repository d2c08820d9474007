"""The simulated BCI operator: pilot logic, decoder statistics, determinism, ITR, and the `sim` adapter."""

from __future__ import annotations

import asyncio
import math

import numpy as np
import pytest

from bci_adapters.base import AdapterContext
from bci_adapters.sim import SimOperatorAdapter
from bci_adapters.sim_operator import OperatorConfig, SimOperator, itr_bits_per_decision, itr_bits_per_min
from controllers.trajectory import make_track
from gcs.core import clock
from gcs.core.errors import UserError
from gcs.core.types import DEFAULT_VOCABULARY, Intent, VehicleState


def test_wolpaw_itr():
    # N = 6, P = 0.8: log2 6 + 0.8 log2 0.8 + 0.2 log2(0.2 / 5)
    b = math.log2(6) + 0.8 * math.log2(0.8) + 0.2 * math.log2(0.04)
    assert itr_bits_per_decision(6, 0.8) == pytest.approx(b)
    assert itr_bits_per_min(6, 0.8, 60) == pytest.approx(60 * b) and 83 < 60 * b < 85
    assert itr_bits_per_decision(6, 1.0) == pytest.approx(math.log2(6))
    assert itr_bits_per_decision(2, 0.5) == 0.0 and itr_bits_per_decision(6, 0.1) == 0.0
    assert OperatorConfig(accuracy=0.8, period_s=2.0).itr_bits_per_min == pytest.approx(30 * b)
    ps = np.linspace(1 / 6 + 1e-6, 1, 50)
    assert np.all(np.diff([itr_bits_per_decision(6, p) for p in ps]) > 0)


def test_pilot_picks_what_a_skilled_pilot_would():
    track = make_track("runway")
    op = SimOperator(OperatorConfig(accuracy=1.0))
    assert op.intended((50, 0, -5), (3, 0, 0), 0.0, track)[0] is Intent.FORWARD
    assert op.intended((50, 3, -5), (3, 0, 0), 0.0, track)[0] is Intent.LEFT  # right of the line
    assert op.intended((50, -3, -5), (3, 0, 0), 0.0, track)[0] is Intent.RIGHT
    assert op.intended((50, 0, -6), (3, 0, 0), 0.0, track)[0] is Intent.DOWN  # too high
    assert op.intended((50, 0, -4), (3, 0, 0), 0.0, track)[0] is Intent.UP
    assert op.intended((50, 0, -5), (3, 1.0, 0), 0.0, track)[0] is Intent.LEFT  # heading off to the right
    # entering the first (right) arc at cruise, a straight heading falls behind the look-ahead point
    assert op.intended((205, 0, -5), (3, 0, 0), 0.0, track)[0] is Intent.RIGHT
    # slow: heading from yaw
    assert op.intended((50, 0, -5), (0, 0, 0), 0.5, track)[0] is Intent.LEFT
    assert op.intended((0, 0, -5), (0, 0, 0), 0.0, None)[0] is Intent.HOVER
    hover = make_track("hover")
    assert op.intended((1, 0, -5), (0, 0, 0), 0.0, hover)[0] is Intent.HOVER
    assert op.intended((1, 0, -3), (0, 0, 0), 0.0, hover)[0] is Intent.UP


def test_decoder_accuracy_confusion_and_confidence():
    op = SimOperator(OperatorConfig(accuracy=0.8, seed=3))
    n = 4000
    decoded = [op.decode(k, Intent.FORWARD) for k in range(n)]
    correct = np.array([d[1] for d in decoded])
    assert abs(correct.mean() - 0.8) < 0.025
    wrong = [d[0] for d in decoded if not d[1]]
    counts = {i: wrong.count(i) for i in DEFAULT_VOCABULARY if i is not Intent.FORWARD}
    assert Intent.FORWARD not in wrong and len(counts) == 5
    assert max(counts.values()) - min(counts.values()) < 0.35 * np.mean(list(counts.values()))  # uniform
    conf = np.array([d[2] for d in decoded])
    assert np.all((conf > 0) & (conf < 1))
    c_ok, c_bad = conf[correct], conf[~correct]
    assert c_ok.mean() > c_bad.mean() + 0.1  # higher for correct decodes on average ...
    assert c_bad.max() > np.percentile(c_ok, 25)  # ... but overlapping
    for _, _, _c, probs in decoded[:50]:
        assert sum(p for _, p in probs) == pytest.approx(1.0) and len(probs) == 6
    # a given confusion matrix is honoured
    m = np.full((6, 6), 0.0)
    m[:, 1] = 1.0  # always decodes "left"
    op2 = SimOperator(OperatorConfig(confusion=tuple(map(tuple, m))))
    assert all(op2.decode(k, Intent.UP)[0] is Intent.LEFT for k in range(20))


def test_decisions_are_deterministic_per_seed_and_index():
    a = SimOperator(OperatorConfig(seed=5))
    b = SimOperator(OperatorConfig(seed=5))
    c = SimOperator(OperatorConfig(seed=6))
    seq_a = [a.decode(k, Intent.LEFT) for k in range(200)]
    seq_b = [b.decode(k, Intent.LEFT) for k in reversed(range(200))][::-1]  # order of calls is irrelevant
    assert seq_a == seq_b
    assert seq_a != [c.decode(k, Intent.LEFT) for k in range(200)]


def test_config_validation():
    for bad in (dict(accuracy=1.5), dict(period_s=0.0), dict(latency_s=-1.0)):
        with pytest.raises(ValueError):
            OperatorConfig(**bad)


# --- the adapter ------------------------------------------------------------------------------------------


def test_spec_parsing_and_one_line_errors():
    ctx = AdapterContext()
    ad = SimOperatorAdapter.from_spec("accuracy=0.7,period=0.5,latency=0.2,seed=4", ctx)
    assert (ad.config.accuracy, ad.config.period_s, ad.config.latency_s, ad.config.seed) == (0.7, 0.5, 0.2, 4)
    assert SimOperatorAdapter.from_spec("", ctx).config == OperatorConfig()
    for spec, msg in (
        ("accuracy=2", "accuracy"),
        ("period=x", "period"),
        ("bogus=1", "unknown field"),
        ("period=0", "period"),
    ):
        with pytest.raises(UserError, match=msg) as info:
            SimOperatorAdapter.from_spec(spec, ctx)
        assert "\n" not in str(info.value)


async def _collect(spec: str, n: int, state_fn, track):
    loop = asyncio.get_running_loop()
    ctx = AdapterContext(state=state_fn, track=track)
    out = []
    async with SimOperatorAdapter.from_spec(spec, ctx) as ad:
        t0 = loop.time()
        async for cmd in ad.commands():
            out.append((cmd.t_s - t0, cmd))
            if len(out) == n:
                break
        return out, ad


def test_adapter_emits_one_decoded_command_per_period_after_the_latency():
    track = make_track("runway")
    state = VehicleState(t_s=0.0, pos_ned_m=(50.0, 2.0, -5.0), vel_ned_m_s=(3.0, 0.0, 0.0))
    out, ad = clock.run(
        _collect("accuracy=0.8,period=1.0,latency=0.3,seed=1", 40, lambda: state, track), speedup=float("inf")
    )
    times = np.array([t for t, _ in out])
    assert np.allclose(times, np.arange(1, 41) * 1.0 + 0.3, atol=1e-6)
    assert all(c.source == "sim" and c.intent in DEFAULT_VOCABULARY and 0 < c.confidence < 1 for _, c in out)
    intended = {d.intended for d in ad.decisions}
    assert intended == {Intent.LEFT}  # 2 m right of the line: every decision is "left"
    assert 0.6 <= np.mean([c.intent is Intent.LEFT for _, c in out]) <= 0.95
    # deterministic: the same flight gives the same stream
    out2, _ = clock.run(
        _collect("accuracy=0.8,period=1.0,latency=0.3,seed=1", 40, lambda: state, track), speedup=float("inf")
    )
    assert [(c.intent, c.confidence) for _, c in out] == [(c.intent, c.confidence) for _, c in out2]


def test_adapter_with_latency_longer_than_the_period_and_no_vehicle_yet():
    track = make_track("runway")
    calls = {"n": 0}

    def state_fn():
        calls["n"] += 1
        return (
            None if calls["n"] <= 3 else VehicleState(t_s=0.0, pos_ned_m=(10.0, 0.0, -5.0), vel_ned_m_s=(3.0, 0.0, 0.0))
        )

    out, _ad = clock.run(_collect("period=0.5,latency=1.2,seed=2", 6, state_fn, track), speedup=float("inf"))
    times = np.array([t for t, _ in out])
    assert np.allclose(times, (np.arange(4, 10) * 0.5) + 1.2, atol=1e-6)  # no decisions without a vehicle
    assert np.all(np.diff(times) > 0)
