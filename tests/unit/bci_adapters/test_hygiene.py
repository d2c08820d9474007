"""CommandFilter: staleness, confidence gate, dwell, refractory, unknown labels, and the log of reasons."""

from __future__ import annotations

import math

import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from bci_adapters.hygiene import CommandFilter, CommandLog
from bci_adapters.labels import map_code, map_label, parse_class_list, parse_code_map
from gcs.core.types import DEFAULT_VOCABULARY, BciCommand, Intent


def cmd(t, intent=Intent.LEFT, conf=0.9, source="test", label=""):
    return BciCommand(t_s=t, intent=intent, confidence=conf, source=source, label=label or intent.value)


def test_stale_command_counts_as_no_command():
    f = CommandFilter()  # default max age 1 s
    assert f.current(0.0) is None
    assert f.push(cmd(10.0), 10.0)
    assert f.current(10.5).intent is Intent.LEFT
    assert f.current(11.0) is not None
    assert f.current(11.001) is None
    assert f.current(12.0) is None
    assert f.log.count("stale", "max_age") == 1  # the transition is logged once
    assert f.push(cmd(12.0, Intent.RIGHT), 12.0) and f.current(12.2).intent is Intent.RIGHT


def test_old_on_arrival_and_future_stamps_dropped():
    f = CommandFilter(max_age_s=0.5)
    assert not f.push(cmd(1.0), 1.6)
    assert not f.push(cmd(3.0), 2.0)
    assert f.current(2.0) is None
    assert f.counters() == {"received": 2, "dropped.stale_on_arrival": 1, "dropped.future_timestamp": 1}


def test_confidence_gate():
    f = CommandFilter(min_confidence=0.7)
    assert not f.push(cmd(0.0, conf=0.69))
    assert f.current(0.0) is None
    assert f.push(cmd(0.1, conf=0.7))
    assert f.log.count("gated", "low_confidence") == 1


def test_malformed_and_unknown_labels_rejected_and_counted():
    f = CommandFilter()
    assert not f.push(cmd(0.0, conf=math.nan))
    assert not f.push(cmd(0.0, conf=1.5))
    assert not f.push(cmd(0.0, Intent.LAND))  # not in the default vocabulary
    assert not f.push_label(0.0, "backflip", 0.9, "lsl")
    assert f.push_label(0.1, "Left-Hand", 0.9, "lsl") and f.current(0.1).intent is Intent.LEFT
    c = f.counters()
    assert c["dropped.malformed"] == 2 and c["dropped.unknown_label"] == 2 and c["accepted"] == 1
    assert c["received"] == 5
    unknown = [e for e in f.log.entries if e.reason == "unknown_label"]
    assert [e.label for e in unknown] == ["land", "backflip"]


def test_dwell_needs_k_consistent_decisions():
    f = CommandFilter(dwell=3)
    assert not f.push(cmd(0.0, Intent.LEFT))
    assert not f.push(cmd(0.1, Intent.LEFT))
    assert f.current(0.1) is None
    assert f.push(cmd(0.2, Intent.LEFT))
    assert f.current(0.2).intent is Intent.LEFT
    # a different decision interrupts the streak; the current command stays
    assert not f.push(cmd(0.3, Intent.RIGHT))
    assert not f.push(cmd(0.4, Intent.FORWARD))
    assert not f.push(cmd(0.5, Intent.RIGHT))
    assert f.current(0.5).intent is Intent.LEFT
    assert f.push(cmd(0.6, Intent.LEFT))  # repeats of the current intent refresh it
    assert not f.push(cmd(0.7, Intent.RIGHT)) and not f.push(cmd(0.8, Intent.RIGHT))
    assert f.push(cmd(0.9, Intent.RIGHT)) and f.current(0.9).intent is Intent.RIGHT
    assert f.log.count("gated", "dwell") == 7


def test_refractory_blocks_changes_but_not_repeats():
    f = CommandFilter(refractory_s=1.0)
    assert f.push(cmd(0.0, Intent.LEFT))
    assert not f.push(cmd(0.5, Intent.RIGHT))
    assert f.push(cmd(0.6, Intent.LEFT))  # repeat refreshes
    assert f.current(1.5).intent is Intent.LEFT
    assert f.push(cmd(1.0, Intent.RIGHT), 1.0)
    assert f.log.count("gated", "refractory") == 1


def test_shared_log_between_adapter_and_filter():
    shared = CommandLog()
    f = CommandFilter(log=shared)
    shared.record(0.0, "dropped", "malformed", source="lsl")  # as an adapter would
    f.push(cmd(0.0))
    assert shared.summary() == {"dropped.malformed": 1, "received": 1, "accepted": 1}


def test_parameter_validation():
    for kw in ({"max_age_s": 0}, {"min_confidence": 1.5}, {"dwell": 0}, {"refractory_s": -1}):
        with pytest.raises(ValueError):
            CommandFilter(**kw)


def test_labels_tables():
    assert map_label(" Rest ") is Intent.HOVER and map_label("turn-left") is Intent.YAW_LEFT
    assert map_label("OVTK_GDF_Left") is Intent.LEFT and map_label("") is None and map_label("jump") is None
    assert map_code(0x301) is Intent.LEFT and map_code(2) is Intent.LEFT and map_code(42) is None
    assert parse_code_map("1:left+0x302:right") == {1: Intent.LEFT, 770: Intent.RIGHT}
    assert parse_class_list("left+right+rest") == ("left", "right", "rest")
    for bad in ("1=left", "x:left", "1:jump", ""):
        with pytest.raises(ValueError):
            parse_code_map(bad)
    with pytest.raises(ValueError):
        parse_class_list("left+left")


events = st.lists(
    st.tuples(
        st.floats(0.0, 0.8),
        st.sampled_from(list(Intent)),
        st.one_of(st.floats(0, 1), st.just(math.nan), st.floats(1.01, 5)),
    ),
    max_size=60,
)


@settings(max_examples=200, deadline=None)
@given(events, st.floats(0.1, 2.0), st.floats(0, 1), st.integers(1, 4), st.floats(0, 1.5), st.floats(0, 0.5))
def test_invariants(evs, max_age, min_conf, dwell, refractory, lag):
    f = CommandFilter(max_age_s=max_age, min_confidence=min_conf, dwell=dwell, refractory_s=refractory)
    t = 0.0
    for dt, intent, conf in evs:
        t += dt
        now = t + lag
        accepted = f.push(cmd(t, intent, conf), now)
        valid = math.isfinite(conf) and 0 <= conf <= 1 and intent in DEFAULT_VOCABULARY and lag <= max_age
        if accepted:
            assert valid and conf >= min_conf
        cur = f.current(now)
        if cur is not None:
            assert now - cur.t_s <= max_age
            assert cur.confidence >= min_conf and cur.intent in DEFAULT_VOCABULARY
    c = f.counters()
    assert c.get("received", 0) == len(evs)
    decided = sum(n for k, n in c.items() if k.split(".")[0] in ("accepted", "dropped", "gated"))
    assert decided == len(evs)
    assert f.current(t + lag + max_age + 1e-6 + 1.0) is None


@settings(max_examples=200, deadline=None)
@given(st.lists(st.sampled_from(DEFAULT_VOCABULARY[:3]), max_size=40), st.integers(1, 4))
def test_dwell_matches_a_reference_model(intents, dwell):
    """A new intent becomes current exactly when the last `dwell` decisions all named it."""
    f = CommandFilter(dwell=dwell, max_age_s=1e6)
    current, history = None, []
    for k, intent in enumerate(intents):
        history.append(intent)
        if intent == current:
            expect = True
        elif len(history) >= dwell and all(i == intent for i in history[-dwell:]):
            current, expect = intent, True
        else:
            expect = False
        assert f.push(cmd(float(k), intent), float(k)) is expect
        got = f.current(float(k))
        assert (got.intent if got else None) == current
