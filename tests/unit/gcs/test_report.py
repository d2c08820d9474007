"""Experiment reports: grouping, mean ± sd, and the files written."""

import csv
import json
import math

from gcs.app.report import format_table, group_rows, write_reports


def _run(control, acc, rms, trial, completed=True):
    return {
        "control": control,
        "accuracy": acc,
        "trial": trial,
        "completed": completed,
        "rms_cross_track_m": rms,
        "max_cross_track_m": 2 * rms,
        "rms_altitude_error_m": 0.1,
        "lap_time_s": 240.0,
        "bci_authority_fraction": 0.5,
        "switches_per_min": 3.0,
        "itr_bits_per_min": None if acc is None else 83.9,
        "path_ned_m": [(0, 0, -5), (1, 0, -5)],
        "cross_track_series": [(0.0, 0.1), (1.0, 0.2)],
        "reference_ned_m": [(0, 0, -5), (2, 0, -5)],
    }


def test_groups_by_mode_and_accuracy_with_mean_and_sd(tmp_path):
    runs = [
        _run("shared", 0.8, 0.4, 0),
        _run("shared", 0.8, 0.6, 1),
        _run("auto", None, 0.03, 0),
        _run("brain", 0.8, 1.0, 0, completed=False),
        _run("brain", 0.6, 2.0, 0),
    ]
    rows = group_rows(runs)
    keyed = {(r["control"], None if math.isnan(r["accuracy"]) else r["accuracy"]): r for r in rows}
    assert keyed[("shared", 0.8)]["n"] == 2
    assert abs(keyed[("shared", 0.8)]["rms_cross_track_m"] - 0.5) < 1e-12
    assert abs(keyed[("shared", 0.8)]["rms_cross_track_m_sd"] - math.sqrt(0.02)) < 1e-12
    assert keyed[("brain", 0.8)]["completed"] == 0.0
    # BCI modes first by accuracy, then the modes without a BCI
    assert [(r["control"], r["accuracy"]) for r in rows][:3] == [("brain", 0.6), ("brain", 0.8), ("shared", 0.8)]
    table = format_table(rows)
    assert "| shared | 0.80 | 2 | 100% | 0.500 ± 0.141" in table and "| auto | — | 1 |" in table
    # one run has no spread: the mean alone, never "± 0.000"; the ITR column says it is the decoder model's
    auto = next(line for line in table.splitlines() if line.startswith("| auto |"))
    assert "±" not in auto and "| 0.030 |" in auto
    assert "| ITR (model) [bit/min] |" in table.splitlines()[0]

    write_reports(runs, tmp_path)
    summary = json.loads((tmp_path / "summary.json").read_text())
    assert len(summary) == 5 and "path_ned_m" not in summary[0]  # series stay out of the summary
    with (tmp_path / "results.csv").open() as f:
        assert len(list(csv.DictReader(f))) == len(rows)
    assert (tmp_path / "paths_top.png").stat().st_size > 1000
    assert (tmp_path / "cross_track.png").stat().st_size > 1000
    assert "0.500 ± 0.141" in (tmp_path / "results.md").read_text()


def test_the_experiment_report_shades_who_had_control_along_the_path(tmp_path):
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    from gcs.app.report import authority_runs, plot_authority

    shared = _run("shared", 0.8, 0.4, 0)
    n = 10
    shared["path_ned_m"] = [(float(i), 0.0, -5.0) for i in range(n)]
    shared["cross_track_series"] = [(float(i), 0.1 * i) for i in range(n)]
    # the brain holds authority at points 2-3 and 6-8: two stretches
    holders = ["assistant"] * 2 + ["brain"] * 2 + ["assistant"] * 2 + ["brain"] * 3 + ["assistant"]
    shared["authority_series"] = [(1.0 if h == "brain" else 0.0, h) for h in holders]
    second_trial = {**shared, "trial": 1}
    auto = _run("auto", None, 0.03, 0)
    auto["authority_series"] = [(0.0, "assistant")] * 2  # never the brain: no panel
    runs = [auto, second_trial, shared]

    assert authority_runs(runs) == [shared]  # one panel per (control, accuracy), its first trial
    fig = plot_authority(runs)
    top, bottom = fig.axes[0], fig.axes[1]
    (scatter,) = top.collections
    assert list(scatter.get_array()) == [a for a, _ in shared["authority_series"]]  # coloured by α
    spans = sorted((round(p.get_x(), 6), round(p.get_x() + p.get_width(), 6)) for p in bottom.patches)
    assert spans == [(2.0, 4.0), (6.0, 9.0)]  # shaded where the brain was in command
    plt.close(fig)
    assert plot_authority([auto]) is None

    write_reports(runs, tmp_path)
    assert (tmp_path / "authority.png").stat().st_size > 1000
    summary = json.loads((tmp_path / "summary.json").read_text())
    assert all("authority_series" not in r for r in summary)
