"""The paper's experiment end to end on the bundled mock (one trial per mode; the full run is `brainpilot
experiment runway`): every output file, and the outcomes the controllers issue asks for."""

import json
import math

import pytest

from gcs.app.cli import main
from tests.support.contract import EXPERIMENT_FIELDS
from tests.support.procs import load_scaled

# one xdist worker runs the module (its tests share `calm`); six CPU-bound virtual-time flights (~25 s of CPU on
# two jobs), the limit only catches a hang, stretched on a loaded machine (load 10: over 120 s)
pytestmark = [pytest.mark.xdist_group("experiment"), pytest.mark.timeout(load_scaled(240.0))]


@pytest.fixture(scope="module")
def calm(tmp_path_factory):
    out = tmp_path_factory.mktemp("exp")
    code = main(["experiment", "runway", "--trials", "1", "--seed", "3", "--jobs", "2", "--out", str(out)])
    return code, out, {r["control"]: r for r in json.loads((out / "summary.json").read_text())}


def test_writes_every_report(calm):
    code, out, runs = calm
    assert code == 0
    assert set(runs) == {"brain", "shared", "blend", "auto", "fixed", "autopilot"}
    for name in ("results.md", "results.csv", "paths_top.png", "cross_track.png", "authority.png"):
        assert (out / name).stat().st_size > 100
    fields = EXPERIMENT_FIELDS
    for rec in runs.values():
        assert all(f in rec for f in fields), set(fields) - set(rec)


def test_outcomes_the_issue_asks_for(calm):
    _, _, runs = calm
    for mode in ("shared", "blend", "auto", "fixed", "autopilot"):
        assert runs[mode]["completed"], (mode, runs[mode]["exit_reason"], runs[mode]["vehicle_progress_m"])
    assert runs["shared"]["rms_cross_track_m"] <= 1.0 and runs["blend"]["rms_cross_track_m"] <= 1.0
    assert runs["auto"]["rms_cross_track_m"] <= 0.3
    assert runs["auto"]["rms_cross_track_m"] <= runs["fixed"]["rms_cross_track_m"] * 1.05  # fuzzy no worse
    assert runs["auto"]["rms_cross_track_m"] < runs["autopilot"]["rms_cross_track_m"]  # beats the baseline
    assert runs["brain"]["rms_cross_track_m"] > runs["shared"]["rms_cross_track_m"]
    shared = runs["shared"]
    assert shared["bci_commands_received"] > 100 and 0.0 < shared["bci_authority_fraction"] < 1.0
    assert shared["switches"] / (shared["duration_s"] / 2.0) <= 1.0  # at most one switch per 2 s
    assert shared["itr_bits_per_min"] == pytest.approx(83.9, abs=0.1)
    assert runs["auto"]["bci_commands_received"] == 0 and runs["auto"]["itr_bits_per_min"] is None


def test_wind_and_gusts_shared_blend_auto_still_complete(tmp_path):
    code = main(
        [
            "experiment",
            "runway",
            "--controls",
            "shared,blend,auto",
            "--trials",
            "1",
            "--wind",
            "0,3,0",
            "--gust",
            "1",
            "--jobs",
            "2",
            "--out",
            str(tmp_path),
        ]
    )
    runs = {r["control"]: r for r in json.loads((tmp_path / "summary.json").read_text())}
    assert code == 0
    for mode in ("shared", "blend", "auto"):
        assert runs[mode]["completed"], (mode, runs[mode]["exit_reason"])
        assert math.isfinite(runs[mode]["rms_cross_track_m"]) and runs[mode]["wind_ned_m_s"] == [0.0, 3.0, 0.0]


@pytest.mark.parametrize(
    "argv, flag",
    [
        (["--accuracy", "1.5"], "--accuracy"),
        (["--controls", "telepathy"], "--controls"),
        (["--wind", "1,2"], "--wind"),
        (["--trials", "0"], "--trials"),
    ],
)
def test_bad_flags_exit_2_naming_the_flag(argv, flag, tmp_path, capsys):
    with pytest.raises(SystemExit) as exc:
        code = main(["experiment", "runway", *argv, "--out", str(tmp_path)])
        raise SystemExit(code)
    assert exc.value.code == 2
    err = capsys.readouterr().err
    assert flag in err and "Traceback" not in err
