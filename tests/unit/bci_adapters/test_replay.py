"""Replay format: strict loading (the malformed corpus), pacing on the session clock, record → replay."""

from __future__ import annotations

import asyncio
import subprocess
import sys
from pathlib import Path

import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from bci_adapters.registry import open_adapter
from bci_adapters.replay import ReplayAdapter, ReplayWriter, load, loads
from gcs.core.clock import ScaledTimeLoop, run
from gcs.core.errors import UserError
from gcs.core.types import BciCommand, Intent

ROOT = Path(__file__).resolve().parents[3]
BAD = ROOT / "tests" / "data" / "replay_bad"
SQUARE = ROOT / "docs" / "examples" / "replay_square.csv"
DEMO = ROOT / "docs" / "examples" / "replay_demo.jsonl"

# every malformed file -> (line, field) its one-line error must name
EXPECTED = {
    "bad_columns.csv": (2, "columns"),
    "bad_format.jsonl": (1, "format"),
    "bad_header.csv": (1, "header"),
    "bad_utf8.csv": (4, "encoding"),
    "binary_junk.csv": (4, "encoding"),
    "confidence_not_number.csv": (3, "confidence"),
    "confidence_out_of_range.csv": (3, "confidence"),
    "duplicate_column_header.csv": (4, "header"),
    "duplicate_header.csv": (4, "header"),
    "duplicate_header.jsonl": (3, "header"),
    "empty.csv": (1, "header"),
    "header_only.csv": (3, "t_s"),
    "header_only.jsonl": (2, "t_s"),
    "missing_field.jsonl": (2, "confidence"),
    "missing_header.csv": (1, "header"),
    "nan_confidence.csv": (3, "confidence"),
    "nan_confidence.jsonl": (2, "confidence"),
    "negative_time.csv": (3, "t_s"),
    "nonmonotonic_time.csv": (5, "t_s"),
    "nonmonotonic_time.jsonl": (3, "t_s"),
    "nonnumeric_time.csv": (4, "t_s"),
    "nonnumeric_time.jsonl": (2, "t_s"),
    "not_an_object.jsonl": (2, "record"),
    "png_junk.csv": (3, "encoding"),
    "probabilities_partial.csv": (3, "p_left"),
    "probabilities_sum.csv": (3, "probabilities"),
    "probabilities_sum.jsonl": (2, "probabilities"),
    "probabilities_unknown_class.csv": (3, "p_jump"),
    "probabilities_unknown_class.jsonl": (2, "probabilities.jump"),
    "random_bytes.jsonl": (1, "encoding"),
    "too_many_columns.csv": (3, "columns"),
    "truncated_line.csv": (4, "confidence"),
    "truncated_line.jsonl": (3, "json"),
    "unknown_field.jsonl": (2, "speed"),
    "unknown_label.csv": (4, "label"),
    "unknown_label.jsonl": (2, "label"),
    "wrong_version.csv": (1, "version"),
    "wrong_version.jsonl": (1, "version"),
}


def test_corpus_is_complete():
    files = sorted(p.name for p in BAD.iterdir())
    assert len(files) >= 15
    assert files == sorted(EXPECTED)


@pytest.mark.parametrize("name", sorted(EXPECTED))
def test_malformed_file_fails_with_one_line_naming_line_and_field(name):
    path = str(BAD / name)
    line, field = EXPECTED[name]
    with pytest.raises(UserError) as info:
        load(path)
    msg = str(info.value)
    assert msg.startswith(f"{path}:{line}: field '{field}': expected ")
    assert "\n" not in msg and len(msg) < 300
    with pytest.raises(UserError):  # the adapter spec validates the same way
        open_adapter(f"replay:{path}")


def test_validate_entry_point_exit_2_without_traceback():
    for name in ("nan_confidence.csv", "truncated_line.jsonl", "binary_junk.csv"):
        proc = subprocess.run(
            [sys.executable, "-m", "bci_adapters.replay", str(BAD / name)],
            capture_output=True,
            text=True,
            cwd=ROOT,
            timeout=30,
        )
        assert proc.returncode == 2, proc.stderr
        assert "Traceback" not in proc.stderr and len(proc.stderr.strip().splitlines()) == 1
        line, field = EXPECTED[name]
        assert f"{name}:{line}: field '{field}'" in proc.stderr


def test_examples_are_valid():
    sq, demo = load(SQUARE), load(DEMO)
    assert (
        sq.kind == "csv" and len(sq.entries) > 20 and {e.intent for e in sq.entries} >= {Intent.FORWARD, Intent.RIGHT}
    )
    assert demo.kind == "jsonl" and all(e.probabilities for e in demo.entries)


def test_loads_accepts_crlf_comments_bom_and_optional_columns():
    text = (
        "\ufeff# brainpilot-bci-replay v1\r\n# a comment\r\nt_s,label,confidence,p_left,p_rest,source\r\n"
        "0,Left-Hand,0.7,0.7,0.3,lsl\r\n\r\n0.5,rest,0.6,0.4,0.6,\r\n"
    )
    rf = loads(text, "x.csv")
    assert [(e.t_s, e.intent, e.probabilities, e.source) for e in rf.entries] == [
        (0.0, Intent.LEFT, (("left", 0.7), ("rest", 0.3)), "lsl"),
        (0.5, Intent.HOVER, (("left", 0.4), ("rest", 0.6)), None),
    ]


def _play(path, spec_extra="", n=None, speedup=float("inf")):
    async def main():
        adapter = open_adapter(f"replay:{path}{spec_extra}")
        loop = asyncio.get_running_loop()
        t0 = loop.time()
        out = []
        async with adapter:
            async for cmd in adapter.commands():
                out.append((cmd.t_s - t0, cmd))
                assert cmd.t_s == pytest.approx(loop.time())
                if n is not None and len(out) >= n:
                    break
        return out

    return run(main(), speedup)


@pytest.mark.parametrize("path", [SQUARE, DEMO])
def test_plays_with_recorded_pacing_on_virtual_time(path):
    entries = load(path).entries
    out = _play(path)
    assert len(out) == len(entries)
    for (dt, cmd), e in zip(out, entries):
        assert dt == pytest.approx(e.t_s, abs=1e-9)
        assert (cmd.intent, cmd.confidence, cmd.probabilities, cmd.raw_timestamp) == (
            e.intent,
            e.confidence,
            e.probabilities,
            e.t_s,
        )
        assert cmd.source == "replay"


def test_speed_and_loop():
    entries = load(DEMO).entries
    fast = _play(DEMO, ",speed=4")
    assert [dt for dt, _ in fast] == pytest.approx([e.t_s / 4 for e in entries])
    looped = _play(DEMO, ",loop", n=2 * len(entries))
    period = ReplayAdapter(load(DEMO)).period_s()
    assert period == pytest.approx(entries[-1].t_s + 0.25)
    second = [dt for dt, _ in looped[len(entries) :]]
    assert second == pytest.approx([period + e.t_s for e in entries])
    assert [c.intent for _, c in looped[len(entries) :]] == [e.intent for e in entries]


def test_pacing_on_a_scaled_loop():
    text = "# brainpilot-bci-replay v1\nt_s,label,confidence\n0,left,1\n0.5,right,1\n1.0,up,1\n"

    async def main(path):
        adapter = open_adapter(f"replay:{path}")
        # clock_offset_s is the session time the playback started at
        return [(c.t_s - c.clock_offset_s, c.intent) async for c in adapter.commands()]

    import tempfile

    with tempfile.NamedTemporaryFile("w", suffix=".csv", delete=False) as f:
        f.write(text)
    try:
        with asyncio.Runner(loop_factory=lambda: ScaledTimeLoop(5.0)) as runner:
            out = runner.run(main(f.name))
    finally:
        Path(f.name).unlink()
    assert [i for _, i in out] == [Intent.LEFT, Intent.RIGHT, Intent.UP]
    # paced in session seconds (1 s of file = 0.2 s of wall here): never early, and not late by more
    # than scheduling jitter on a shared machine (0.5 session s = 0.1 s of wall)
    for (dt, _), want in zip(out, [0.0, 0.5, 1.0]):
        assert want - 0.01 <= dt <= want + 0.5


@pytest.mark.parametrize(
    "spec, msg",
    [
        ("replay:", "replay:PATH"),
        ("replay:/nonexistent/x.csv", "cannot read"),
        ("replay:tests,speed=1", "directory"),
        (f"replay:{SQUARE},speed=0", "speed"),
        (f"replay:{SQUARE},speed=fast", "speed"),
        (f"replay:{SQUARE},rate=2", "rate"),
    ],
)
def test_bad_specs(spec, msg, monkeypatch):
    monkeypatch.chdir(ROOT)
    with pytest.raises(UserError, match=msg):
        open_adapter(spec)


async def _live_source(items):
    """A stand-in live adapter: commands at irregular times, with custom labels and probabilities."""
    loop = asyncio.get_running_loop()
    for dt, label, intent, conf, probs in items:
        await asyncio.sleep(dt)
        yield BciCommand(
            t_s=loop.time(),
            intent=intent,
            confidence=conf,
            source="lsl",
            label=label,
            probabilities=probs,
            raw_timestamp=1234.5 + loop.time(),
            clock_offset_s=-0.002,
        )


def _record_then_replay(tmp_path, suffix, items):
    path = tmp_path / f"session{suffix}"

    async def record():
        loop = asyncio.get_running_loop()
        await asyncio.sleep(3.0)  # recording starts with the session, not the first command
        with ReplayWriter(path, t0_s=loop.time() - 3.0) as writer:
            return [(c.t_s, c) async for c in writer.tap(_live_source(items))]

    async def replay_it():
        loop = asyncio.get_running_loop()
        t0 = loop.time()
        return [(c.t_s - t0, c) async for c in open_adapter(f"replay:{path}").commands()]

    live = run(record(), float("inf"))
    played = run(replay_it(), float("inf"))
    return live, played, path


@pytest.mark.parametrize("suffix", [".csv", ".jsonl"])
def test_record_then_replay_reproduces_the_command_sequence(tmp_path, suffix):
    probs = (("left", 0.6), ("right", 0.3), ("rest", 0.1))
    items = [
        (0.25, "mi_left", Intent.LEFT, 0.6, probs),
        (0.1, "mi_left", Intent.LEFT, 0.61, probs),
        (0.7, "rest", Intent.HOVER, 0.1 + 0.2, (("left", 0.2), ("right", 0.5), ("rest", 0.3))),
        (0.0, "769", Intent.RIGHT, 1 / 3, (("left", 1 / 3), ("right", 1 / 3), ("rest", 1 / 3))),
    ]
    live, played, path = _record_then_replay(tmp_path, suffix, items)
    assert len(played) == len(live) == 4
    t_live = [c.t_s for _, c in live]
    for (_t_rel, cmd), lv in zip(played, live):
        assert (cmd.intent, cmd.confidence, cmd.probabilities) == (lv[1].intent, lv[1].confidence, lv[1].probabilities)
    assert [t for t, _ in played] == pytest.approx([t - t_live[0] + 3.25 for t in t_live], abs=1e-9)
    rec = load(path)
    assert [e.source for e in rec.entries] == ["lsl"] * 4 and rec.entries[0].clock_offset_s == -0.002


commands_st = st.lists(
    st.tuples(st.floats(0, 2.0), st.sampled_from(list(Intent)), st.floats(0, 1), st.booleans()), min_size=1, max_size=25
)


@settings(max_examples=40, deadline=None)
@given(commands_st, st.sampled_from([".csv", ".jsonl"]))
def test_round_trip_property(tmp_path_factory, cmds, suffix):
    tmp = tmp_path_factory.mktemp("rt")
    items = []
    for dt, intent, conf, with_probs in cmds:
        # the second class: "rest" (a synonym of hover, never an Intent's own name): class names must be labels
        probs = ((intent.value, conf), ("rest", 1.0 - conf)) if with_probs else None
        items.append((dt, intent.value, intent, conf, probs))
    if suffix == ".csv":  # CSV keeps the first command's probability columns
        first = items[0][4]
        items = [
            (
                dt,
                lab,
                i,
                c,
                p if (p is not None and first is not None and [k for k, _ in p] == [k for k, _ in first]) else None,
            )
            for dt, lab, i, c, p in items
        ]
    live, played, _ = _record_then_replay(tmp, suffix, items)
    assert [(c.intent, c.confidence, c.probabilities) for _, c in played] == [
        (c.intent, c.confidence, c.probabilities) for _, c in live
    ]
    t0 = live[0][1].t_s
    assert [t for t, _ in played] == pytest.approx([c.t_s - t0 + 3.0 + items[0][0] for _, c in live], abs=1e-6)


def test_writer_rejects_unknown_suffix_and_unwritable_path(tmp_path):
    with pytest.raises(UserError, match=r"\.csv or \.jsonl"):
        ReplayWriter(tmp_path / "x.txt")
    with pytest.raises(UserError, match="cannot write"):
        ReplayWriter(tmp_path / "missing_dir" / "x.csv").open()


def test_empty_recording_is_well_formed_but_rejected_on_replay(tmp_path):
    path = tmp_path / "empty.csv"
    with ReplayWriter(path):
        pass
    with pytest.raises(UserError, match="at least one command"):
        load(path)


def test_fly_rejects_bad_replay_before_connecting():
    """`brainpilot fly ... --bci replay:BAD` must stop with exit 2 and FILE:LINE before any link opens."""
    bad = BAD / "nan_confidence.csv"
    proc = subprocess.run(
        [
            sys.executable,
            "-m",
            "gcs",
            "fly",
            "--connect",
            "udpin:127.0.0.1:1",
            "--control",
            "shared",
            "--bci",
            f"replay:{bad}",
        ],
        capture_output=True,
        text=True,
        cwd=ROOT,
        timeout=60,
    )
    assert proc.returncode == 2
    assert "Traceback" not in proc.stderr and f"{bad}:3: field 'confidence'" in proc.stderr
