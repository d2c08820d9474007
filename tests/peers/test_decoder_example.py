"""examples/decoder/mi_decoder.py end to end: synthetic EEG → CSP + LDA → probabilities on LSL → `brainpilot fly
--control shared` against `brainpilot sim`, all in other processes on loopback (15 s on the track at 4x).

It flies (exit 0, completed), the accuracy it prints is the k-fold cross-validated one (recomputed here with
scikit-learn from the example's calibration data: not the resubstitution score, which is higher), brainpilot
accepted commands, every accepted one was seen on its `--lsl-out` event stream and traced back to a decision,
and the accuracy and ITR it reports follow from those decisions.
"""

from __future__ import annotations

import json
import math
import re
import subprocess
import sys
import uuid
from pathlib import Path

import pytest

from tests.support.procs import finish

pytestmark = pytest.mark.needs("lsl", "mne", "sklearn")

EXAMPLE = Path(__file__).resolve().parents[2] / "examples" / "decoder" / "mi_decoder.py"
SEED = 7
TRIALS = 40
TRACK_S = 15.0  # the flight's track time (session seconds)


def _example_module(monkeypatch):
    """The example script as a module (its dataclasses need it in sys.modules while it loads), for this test."""
    import importlib.util

    spec = importlib.util.spec_from_file_location("mi_decoder", EXAMPLE)
    assert spec is not None and spec.loader is not None
    module = importlib.util.module_from_spec(spec)
    monkeypatch.setitem(sys.modules, "mi_decoder", module)
    spec.loader.exec_module(module)
    return module


def test_decoder_example_flies_from_its_cross_validated_decoder(tmp_path, processes, monkeypatch):
    out_json = tmp_path / "figures.json"
    proc = processes.popen(
        [
            sys.executable,
            str(EXAMPLE),
            "--duration",
            f"{TRACK_S:g}",
            "--speedup",
            "4",
            "--seed",
            str(SEED),
            "--trials",
            str(TRIALS),
            "--stream",
            f"mi-test-{uuid.uuid4().hex[:8]}",
            "--json",
            str(out_json),
        ],
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        text=True,
    )
    out, err = finish(proc, timeout=90)
    assert proc.returncode == 0, (out, err[-3000:])
    figures = json.loads(out_json.read_text())

    # it flew: brainpilot's own outcome line and the summary
    assert "brainpilot fly: completed runway" in out, out
    assert figures["flight_completed"] and figures["exit_code"] == 0

    # the printed accuracy is the cross-validated one, above chance
    m = re.search(r"cross-validated accuracy \((\d+)-fold\) ([0-9.]+) ± ([0-9.]+) \(chance ([0-9.]+)\)", out)
    assert m, out
    folds, acc, std, chance = int(m[1]), float(m[2]), float(m[3]), float(m[4])
    assert folds == 5 and chance == pytest.approx(0.25)
    assert acc > chance + 0.2 and std > 0, out
    from sklearn.model_selection import StratifiedKFold, cross_val_score

    ex = _example_module(monkeypatch)
    x, y = ex.calibrate(SEED, TRIALS)
    assert len(y) == 4 * TRIALS
    scores = cross_val_score(ex.make_decoder(), x, y, cv=StratifiedKFold(n_splits=5, shuffle=True, random_state=SEED))
    assert acc == pytest.approx(scores.mean(), abs=5e-4) and std == pytest.approx(scores.std(), abs=5e-4)
    resubstitution = ex.make_decoder().fit(x, y).score(x, y)
    assert resubstitution > acc + 0.01  # what a dishonest example would print

    # brainpilot accepted commands; each one seen on its event stream and traced to the decision it came from
    # the decoder published at its 2 Hz decision rate through the track (more with takeoff; a loaded machine's
    # publisher, paced by the wall clock, may fall a little behind, so the track alone at 80 % is the floor)
    assert figures["commands_published"] >= 0.8 * 2.0 * TRACK_S, figures
    assert figures["commands_received"] > 0
    assert 0 < figures["commands_accepted"] <= figures["commands_received"] <= figures["commands_published"]
    assert figures["accepted_seen_on_lsl"] == figures["commands_accepted"], figures
    assert figures["accepted_matched"] == figures["accepted_seen_on_lsl"], figures
    assert re.search(rf"commands accepted by brainpilot: {figures['commands_accepted']} of ", out), out

    # the reported accuracy and ITR follow from the accepted commands (measured, not the CV figure)
    p, n = figures["accepted_accuracy"], 4
    assert chance < p <= 1.0
    bits = math.log2(n) + p * math.log2(p) + ((1 - p) * math.log2((1 - p) / (n - 1)) if p < 1 else 0.0)
    assert figures["bits_per_command"] == pytest.approx(bits)
    assert 30 < figures["accepted_per_min"] <= 125  # at most the 2 Hz decision rate
    assert figures["itr_bits_per_min"] == pytest.approx(bits * figures["accepted_per_min"])
    assert re.search(r"ITR \(Wolpaw, N=4\) [0-9.]+ bits/command, [0-9.]+ bits/min", out), out
    print(out)


def test_wolpaw_bits_at_the_edges(monkeypatch):
    ex = _example_module(monkeypatch)
    assert ex.wolpaw_bits(1.0, 4) == pytest.approx(2.0)
    assert ex.wolpaw_bits(0.25, 4) == 0.0 and ex.wolpaw_bits(0.1, 4) == 0.0
    assert ex.wolpaw_bits(0.9, 2) == pytest.approx(1 + 0.9 * math.log2(0.9) + 0.1 * math.log2(0.1))
