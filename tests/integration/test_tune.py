"""`brainpilot study tune` end to end on short flights: the outputs, and best.toml flown again reproduces the
figures best.json reports (same seeds, same settings, deterministic flights)."""

import csv
import json

import pytest

from gcs.app import experiment, tune
from gcs.app.config import load_config
from gcs.core.errors import UserError

TUNE = """
[tune]
control = "shared"
trials = 2
flights = 1
seed = 5
[tune.flight]
accuracy = 0.8
track = "line"
speed_m_s = 5.0
[tune.space]
"switching.threshold" = [0.6, 1.5]
"switching.brain_dwell_s" = [0.0, 3.0]
"""


@pytest.mark.needs("optuna")
def test_tune_writes_the_front_and_a_config_that_flies_its_figures_again(tmp_path):
    src = tmp_path / "t.toml"
    src.write_text(TUNE)
    out = tmp_path / "out"
    from gcs.app.cli import main

    assert main(["study", "tune", str(src), "--out", str(out), "--jobs", "1"]) == 0
    for name in ("trials.csv", "pareto.csv", "pareto.png", "best.toml", "best.json"):
        assert (out / name).stat().st_size > 0, name
    with open(out / "trials.csv") as fh:
        rows = list(csv.DictReader(fh))
    assert len(rows) == 2 and all(float(r["rms_cross_track_m"]) > 0 for r in rows if not r["invalid"])
    best = json.loads((out / "best.json").read_text())
    assert best["reproduce"] is None  # a line track: `experiment runway` cannot fly it; the test flies it here
    # fly the chosen config again: the same figures
    spec = tune.parse_tune(TUNE)
    control = load_config(out / "best.toml").control
    assert control.switching.threshold == pytest.approx(best["params"]["switching.threshold"], abs=1e-6)
    again = tune.figures(experiment.run_matrix(tune.trial_specs(spec, control), 1))
    assert again["rms_cross_track_m"] == pytest.approx(best["rms_cross_track_m"], rel=1e-12)
    assert again["bci_authority_fraction"] == pytest.approx(best["bci_authority_fraction"], rel=1e-12)


def test_experiment_flies_the_control_section_of_a_config_file(tmp_path, monkeypatch):
    cfg = tmp_path / "best.toml"
    cfg.write_text(tune.control_toml({"switching.threshold": 1.2, "switching.release": 0.2}))
    seen = []

    def fake_matrix(specs, jobs, on_done=None):
        seen.extend(specs)
        return []

    monkeypatch.setattr(experiment, "run_matrix", fake_matrix)
    monkeypatch.setattr("gcs.app.report.write_reports", lambda runs, out, notes="": [])
    monkeypatch.setattr("gcs.app.report.format_table", lambda rows: "")
    from gcs.app.cli import main

    main(
        ["experiment", "runway", "--controls", "shared", "--trials", "1", "--config", str(cfg), "--out", str(tmp_path)]
    )
    assert seen and all(s.control_config.switching.threshold == 1.2 for s in seen)
    assert all(s.control_config.switching.release == 0.2 for s in seen)


def test_tune_fixed_settings_go_into_every_trial_and_into_best_toml(tmp_path):
    text = TUNE + '[tune.fixed]\n"switching.judge" = "predicted"\n"switching.handover_ramp_s" = 0.5\n'
    spec = tune.parse_tune(text)
    assert spec.fixed == {"switching.judge": "predicted", "switching.handover_ramp_s": 0.5}
    cfg = tmp_path / "best.toml"
    cfg.write_text(tune.control_toml({"switching.threshold": 1.2}, spec.fixed))
    control = load_config(cfg).control
    assert control.switching.judge == "predicted" and control.switching.handover_ramp_s == 0.5
    assert control.switching.threshold == 1.2
    with pytest.raises(UserError, match="judge"):
        tune.parse_tune(TUNE + '[tune.fixed]\n"switching.judge" = "psychic"\n')
    with pytest.raises(UserError, match="also in"):
        tune.parse_tune(TUNE + '[tune.fixed]\n"switching.threshold" = 1.0\n')


@pytest.mark.needs("matplotlib")
def test_best_json_reproduce_flies_the_gusts_the_trials_flew(tmp_path):
    row = {"trial": 0, "switching.threshold": 1.0, "rms_cross_track_m": 0.3, "bci_authority_fraction": 0.8}
    wind = (2.0, 0.0, 0.0)
    for gust, flag in ((2.0 / 3.0, None), (None, "--gust 0.0"), (0.25, "--gust 0.25")):
        flight = {"accuracy": 0.7, "track": "runway", "wind_ned_m_s": wind} | (
            {} if gust is None else {"gust_m_s": gust}
        )
        spec = tune.TuneSpec(flight=flight, space=(tune.Dim("switching.threshold", 0.6, 1.5),))
        best = tune.write_outputs(spec, [dict(row, completed=1.0, invalid="")], tmp_path / str(gust), "t.toml")
        assert best is not None and "--wind 2,0,0" in best["reproduce"]
        assert (flag in best["reproduce"]) if flag else ("--gust" not in best["reproduce"])
