"""XDF replay (`--bci xdf:FILE`): a lab's LabRecorder file, written here by a minimal writer that follows the
XDF specification (tests/support/xdf_writer.py; pyxdf reads it): the decoder's stream chosen, decoded and
validated as strictly as the replay format, with its original timing; malformed files are one line each."""

from __future__ import annotations

import math

import pytest

from bci_adapters.registry import open_adapter
from bci_adapters.replay import load, main
from gcs.core.errors import UserError
from gcs.core.types import Intent
from tests.support.xdf_writer import XdfStream, write_xdf

pytestmark = pytest.mark.needs("xdf")

T0 = 4711.25  # LSL clock at the start of the recording


def markers(labels: list[str], period: float = 0.5, name: str = "decoderMarkers") -> XdfStream:
    return XdfStream(
        name,
        "Markers",
        "string",
        ["marker"],
        source_id="dec-1",
        samples=[(T0 + i * period, [lab]) for i, lab in enumerate(labels)],
    )


def probs(rows: list[list[float]], classes=("left", "right", "forward")) -> XdfStream:
    return XdfStream(
        "decoderProbs",
        "Probabilities",
        "float32",
        list(classes),
        nominal_srate=2.0,
        samples=[(T0 + 0.2 + i * 0.5, r) for i, r in enumerate(rows)],
    )


def eeg(n: int = 100) -> XdfStream:
    return XdfStream(
        "EEG",
        "EEG",
        "float32",
        ["C3", "Cz", "C4"],
        nominal_srate=250.0,
        samples=[(T0 + i / 250, [0.1 * math.sin(i), 0.0, 0.2]) for i in range(n)],
    )


def test_marker_stream_with_its_original_timing_beside_eeg(tmp_path):
    path = write_xdf(tmp_path / "s.xdf", [eeg(), markers(["left", "left:0.7", "forward", "hover", "right"])])
    adapter = open_adapter(f"xdf:{path}")  # the only decoder-like stream: the EEG is not one
    entries = adapter.replay.entries
    assert [e.intent for e in entries] == [Intent.LEFT, Intent.LEFT, Intent.FORWARD, Intent.HOVER, Intent.RIGHT]
    assert [e.t_s for e in entries] == [0.0, 0.5, 1.0, 1.5, 2.0]
    assert entries[1].confidence == pytest.approx(0.7)
    assert adapter.name == "xdf"


def test_probability_stream_argmax_and_probabilities(tmp_path):
    path = write_xdf(tmp_path / "p.xdf", [probs([[0.7, 0.2, 0.1], [0.1, 0.1, 0.8]]), markers(["left"])])
    adapter = open_adapter(f"xdf:{path},stream=decoderProbs,speed=2")
    first, second = adapter.replay.entries
    assert first.intent is Intent.LEFT and first.confidence == pytest.approx(0.7, abs=1e-6)
    assert dict(first.probabilities)["right"] == pytest.approx(0.2, abs=1e-6)
    assert second.intent is Intent.FORWARD and second.t_s == pytest.approx(0.5)
    assert adapter.speed == 2.0


def test_convert_writes_the_replay_format_that_reads_back_identically(tmp_path, capsys):
    path = write_xdf(tmp_path / "c.xdf", [markers(["forward", "right:0.8", "hover"]), eeg(10)])
    out = tmp_path / "c.jsonl"
    assert main(["convert", str(path), "--out", str(out)]) == 0
    back = load(out).entries
    direct = open_adapter(f"xdf:{path}").replay.entries
    assert [(e.t_s, e.intent, e.confidence) for e in back] == [(e.t_s, e.intent, e.confidence) for e in direct]
    assert "3 commands" in capsys.readouterr().out


def _bad(tmp_path, name: str, streams=None, raw: bytes | None = None):
    path = tmp_path / name
    if raw is not None:
        path.write_bytes(raw)
    else:
        write_xdf(path, streams)
    return path


@pytest.mark.parametrize(
    "case,spec_extra,needle",
    [
        ("not_xdf", "", "not an XDF file"),
        ("truncated", "", "not a readable XDF file"),
        ("eeg_only", "", "no stream a decoder could have written"),
        ("two_decoders", "", "several decoder-like streams"),
        ("unknown_name", ",stream=nope", "no stream named 'nope'"),
        ("bad_label", "", "sample 2: label"),
        ("bad_confidence", "", "sample 1: confidence must be in [0, 1]"),
        ("prob_sum", ",stream=decoderProbs", "sample 1: probabilities must sum to 1"),
        ("eeg_by_name", ",stream=EEG", "not a marker or probability stream"),
        ("bad_option", ",colour=red", "colour"),
    ],
)
def test_malformed_xdf_inputs_are_one_line_errors(tmp_path, case, spec_extra, needle):
    good = write_xdf(tmp_path / "good.xdf", [markers(["left", "right"]), eeg(20)]).read_bytes()
    path = {
        "not_xdf": lambda: _bad(tmp_path, "a.xdf", raw=b"PK\x03\x04 zip, not xdf"),
        "truncated": lambda: _bad(tmp_path, "b.xdf", raw=good[: len(good) // 3] + b"\xff\xff\xff"),
        "eeg_only": lambda: _bad(tmp_path, "c.xdf", [eeg()]),
        "two_decoders": lambda: _bad(tmp_path, "d.xdf", [markers(["left"]), probs([[0.5, 0.25, 0.25]])]),
        "unknown_name": lambda: _bad(tmp_path, "e.xdf", [markers(["left"])]),
        "bad_label": lambda: _bad(tmp_path, "f.xdf", [markers(["left", "jump"])]),
        "bad_confidence": lambda: _bad(tmp_path, "g.xdf", [markers(["left:1.5"])]),
        "prob_sum": lambda: _bad(tmp_path, "h.xdf", [probs([[0.9, 0.9, 0.9]])]),
        "eeg_by_name": lambda: _bad(tmp_path, "i.xdf", [eeg(), markers(["left"])]),
        "bad_option": lambda: _bad(tmp_path, "j.xdf", [markers(["left"])]),
    }[case]()
    with pytest.raises(UserError) as exc:
        open_adapter(f"xdf:{path}{spec_extra}")
    msg = str(exc.value)
    assert needle in msg and "\n" not in msg, msg
    assert case == "bad_option" or str(path) in msg


def test_a_missing_file_and_no_file_are_one_line_errors(tmp_path):
    with pytest.raises(UserError, match="cannot read"):
        open_adapter(f"xdf:{tmp_path / 'none.xdf'}")
    with pytest.raises(UserError, match=r"expected xdf:FILE"):
        open_adapter("xdf:")
    assert main(["convert", str(tmp_path / "none.xdf")]) == 2
