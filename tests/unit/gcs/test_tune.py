"""`gcs.app.tune`: the tune file's checks, overrides, the Pareto front, the chosen point and its config file."""

import csv
import math

import pytest

from controllers.shared import ControlConfig
from gcs.app.config import loads_config
from gcs.app.tune import DEFAULT_SPACE, Dim, control_toml, pareto, parse_tune, pick, tune, with_overrides
from gcs.core.errors import UserError


def test_defaults_and_a_full_file():
    spec = parse_tune("")
    assert spec.control == "shared" and spec.trials == 40 and spec.flights == 3
    assert {d.key for d in spec.space} == set(DEFAULT_SPACE["shared"])
    spec = parse_tune(
        """
[tune]
control = "blend"
trials = 5
flights = 2
seed = 7
[tune.flight]
accuracy = 0.7
wind_ned_m_s = [2, 0, 0]
track = "line"
[tune.space]
"blending.alpha_max" = [0.5, 1.0]
"blending.rise_per_s" = [0.1, 2.0, "log"]
"""
    )
    assert (spec.control, spec.trials, spec.flights, spec.seed) == ("blend", 5, 2, 7)
    assert spec.flight == {"accuracy": 0.7, "wind_ned_m_s": (2.0, 0.0, 0.0), "track": "line"}
    assert spec.space == (Dim("blending.alpha_max", 0.5, 1.0), Dim("blending.rise_per_s", 0.1, 2.0, True))


@pytest.mark.parametrize(
    ("text", "message"),
    [
        ('[tune]\ncontrol = "brain"', "[tune] control = 'brain': must be one of shared, blend"),
        ("[tune]\ntrials = 0", "[tune] trials = 0: must be a whole number >= 1"),
        ("[tune]\nflights = 1.5", "[tune] flights = 1.5: must be a whole number >= 1"),
        ("[tune]\nspeed = 3", "[tune] speed = 3: unknown key"),
        ("[tune.flight]\naccuracy = 1.5", "[tune.flight] accuracy = 1.5: must be in (0, 1]"),
        ("[tune.flight]\nwind_ned_m_s = [1, 2]", "[tune.flight] wind_ned_m_s = [1, 2]: must be three numbers"),
        ('[tune.flight]\nlaps = "two"', "[tune.flight] laps = 'two': must be a int"),
        ("[tune.flight]\nwind = 3", "[tune.flight] wind = 3: unknown key"),
        ('[tune.space]\n"switching.nope" = [0, 1]', "not a numeric [control] setting"),
        ('[tune.space]\n"switching.threshold" = [2, 1]', "needs low < high"),
        ('[tune.space]\n"switching.threshold" = [0, 1, "lin"]', 'must be [low, high] or [low, high, "log"]'),
        ('[tune.space]\n"switching.threshold" = [0, 1, "log"]', "low > 0 for log"),
        ("[tune.space]\n", "[tune.space] = {}: empty"),
        ("[control]\nx = 1", "unknown table [control]"),
        ("[tune\n", "TOML syntax error"),
    ],
)
def test_a_bad_tune_file_is_one_line_naming_the_key_and_value(text, message):
    with pytest.raises(UserError) as err:
        parse_tune(text, "t.toml")
    line = str(err.value)
    assert line.startswith("t.toml: ") and message in line and "\n" not in line


def test_overrides_reach_nested_settings_and_the_configs_own_checks_hold():
    cfg = with_overrides(ControlConfig(), {"switching.threshold": 1.4, "switching.score.cross_track_limit_m": 2.0})
    assert cfg.switching.threshold == 1.4 and cfg.switching.score.cross_track_limit_m == 2.0
    assert cfg.switching.release == ControlConfig().switching.release  # the rest untouched
    # a threshold below the default release is valid with a release below it: the checks see both at once
    low = with_overrides(ControlConfig(), {"switching.threshold": 0.3, "switching.release": 0.1})
    assert (low.switching.threshold, low.switching.release) == (0.3, 0.1)
    with pytest.raises(ValueError):  # release >= threshold
        with_overrides(ControlConfig(), {"switching.threshold": 0.3, "switching.release": 0.5})


def _row(trial, rms, brain, **kw):
    return {"trial": trial, "rms_cross_track_m": rms, "bci_authority_fraction": brain, "invalid": "", **kw}


def test_pareto_front_and_pick():
    rows = [
        _row(0, 0.30, 0.50),
        _row(1, 0.40, 0.75),
        _row(2, 0.45, 0.70),  # dominated by 1
        _row(3, 0.60, 0.90),
        _row(4, 0.35, 0.40),  # dominated by 0
        _row(5, math.nan, 0.0, invalid="release >= threshold"),
    ]
    front = pareto(rows)
    assert [r["trial"] for r in front] == [0, 1, 3]
    assert pick(front)["trial"] == 1  # the lowest error with the brain >= 70 %
    assert pick(front, brain_target=0.95)["trial"] == 3  # none meets it: the most brain-led
    assert pick([]) is None


def test_best_toml_is_a_control_section_the_config_loader_reads():
    text = control_toml({"switching.threshold": 1.25, "switching.score.cross_track_limit_m": 2.5})
    cfg = loads_config(text, "best.toml")
    assert cfg.control.switching.threshold == 1.25
    assert cfg.control.switching.score.cross_track_limit_m == 2.5


def test_the_search_is_seeded_flies_the_same_seeds_every_trial_and_skips_invalid_points():
    spec = parse_tune(
        """
[tune]
trials = 12
flights = 2
seed = 3
[tune.space]
"switching.threshold" = [0.3, 1.5]
"switching.release" = [0.1, 0.9]
"""
    )
    flown = []

    def fly(specs):  # a made-up response surface: error falls with the threshold, brain share rises with it
        flown.append([s.seed for s in specs])
        th = specs[0].control_config.switching.threshold
        return [
            {"completed": True, "rms_cross_track_m": 1.0 / th + 0.01 * s.seed, "bci_authority_fraction": th / 2.0}
            for s in specs
        ]

    rows = tune(spec, fly)
    again = tune(spec, fly)
    assert rows == again  # seeded: the same file gives the same trials
    assert len(rows) == 12 and all(seeds == [3, 4] for seeds in flown)
    invalid = [r for r in rows if r["invalid"]]
    assert all(r["switching.release"] >= r["switching.threshold"] for r in invalid)
    assert len(flown) == 2 * (12 - len(invalid))  # an invalid point is not flown


def test_the_example_tune_file_and_the_tuned_config_load():
    from pathlib import Path

    from gcs.app.config import load_config

    root = Path(__file__).resolve().parents[3]
    spec = parse_tune((root / "examples/studies/tune_shared.toml").read_text(), "tune_shared.toml")
    assert spec.control == "shared" and len(spec.space) == 6 and spec.flight["accuracy"] == 0.8
    tuned = load_config(root / "examples/configs/shared_tuned.toml").control.switching
    assert tuned.threshold < ControlConfig().switching.threshold and tuned.release < tuned.threshold


def test_the_predicted_tune_files_and_configs_load_and_match_their_tune_outputs():
    import json
    from pathlib import Path

    from gcs.app.config import load_config

    root = Path(__file__).resolve().parents[3]
    for name, acc in (("tune_predicted", 0.8), ("tune_predicted_wind", 0.7)):
        spec = parse_tune((root / f"examples/studies/{name}.toml").read_text(), name)
        assert spec.fixed == {"switching.judge": "predicted"} and spec.flight["accuracy"] == acc
    assert spec.flight["wind_ned_m_s"] == (2.0, 0.0, 0.0)
    for config, result, trial in (
        ("shared_predicted", "tune_predicted_08", None),
        ("shared_predicted_wind", "tune_predicted_wind_07", 2),
    ):
        sw = load_config(root / f"examples/configs/{config}.toml").control.switching
        assert sw.judge == "predicted"
        out = root / "docs/results" / result
        if trial is None:  # best.toml itself
            params = json.loads((out / "best.json").read_text())["params"]
        else:
            with open(out / "trials.csv") as fh:
                params = next(r for r in csv.DictReader(fh) if r["trial"] == str(trial))
        assert sw.horizon_s == float(params["switching.horizon_s"])
        assert sw.threshold == float(params["switching.threshold"])
        assert sw.handover_ramp_s == float(params["switching.handover_ramp_s"])


# ---- a joint tune: [[tune.conditions]] ------------------------------------------------------------------------

JOINT = """
[tune]
trials = 10
flights = 2
seed = 1
[tune.flight]
speed_m_s = 3.0
[[tune.conditions]]
name = "calm"
accuracy = 0.8
max_rms_m = 0.4
min_brain = 0.7
[[tune.conditions]]
name = "windy"
accuracy = 0.7
wind_ned_m_s = [2, 0, 0]
max_rms_m = 0.25
[tune.space]
"switching.threshold" = [0.6, 1.5]
"switching.assistant_dwell_s" = [0.5, 5.0]
"""


def test_joint_conditions_parse_on_top_of_tune_flight_and_every_trial_flies_each():
    from gcs.app.tune import Condition, trial_specs

    spec = parse_tune(JOINT)
    assert spec.conditions == (
        Condition("calm", {"accuracy": 0.8}, 0.4, 0.7),
        Condition("windy", {"accuracy": 0.7, "wind_ned_m_s": (2.0, 0.0, 0.0)}, 0.25, None),
    )
    specs = trial_specs(spec, ControlConfig(), spec.conditions[1])
    assert [(s.seed, s.accuracy, s.wind_ned_m_s, s.speed_m_s) for s in specs] == [
        (1, 0.7, (2.0, 0.0, 0.0), 3.0),
        (2, 0.7, (2.0, 0.0, 0.0), 3.0),
    ]
    assert parse_tune("").conditions == ()  # a tune file without conditions is what it was


@pytest.mark.parametrize(
    ("text", "message"),
    [
        ("[tune]\nconditions = 3", "[tune] conditions = 3: must be one or more [[tune.conditions]] tables"),
        ("[[tune.conditions]]\nwind = 3", "[[tune.conditions]] #1 wind = 3: unknown key"),
        ("[[tune.conditions]]\naccuracy = 0", "[[tune.conditions]] #1 accuracy = 0.0: must be in (0, 1]"),
        ("[[tune.conditions]]\nmax_rms_m = -1", "[[tune.conditions]] #1 max_rms_m = -1: must be a number >= 0"),
        ("[[tune.conditions]]\nmin_brain = 70", "[[tune.conditions]] #1 min_brain = 70.0: must be in [0, 1]"),
        ('[[tune.conditions]]\nname = "a b"', "[[tune.conditions]] #1 name = 'a b': must be a word"),
        ('[[tune.conditions]]\nname = "a"\n[[tune.conditions]]\nname = "a"', "#2 name = 'a': two conditions"),
    ],
)
def test_a_bad_condition_is_one_line_naming_it(text, message):
    with pytest.raises(UserError) as err:
        parse_tune(text, "t.toml")
    line = str(err.value)
    assert line.startswith("t.toml: ") and message in line and "\n" not in line


def _joint_fly(flown):
    def fly(specs):  # made up: a lower threshold lowers the error in both and the brain share in both
        flown.append([(s.accuracy, s.seed) for s in specs])
        th = specs[0].control_config.switching.threshold
        return [
            {
                "completed": True,
                "rms_cross_track_m": (0.2 if s.accuracy == 0.8 else 0.12) * th + 0.001 * s.seed,
                "bci_authority_fraction": 0.55 * th,
            }
            for s in specs
        ]

    return fly


def test_the_joint_search_is_seeded_paired_and_its_targets_pick_best_toml(tmp_path):
    import json

    from gcs.app.tune import joint_front, pick_joint, write_outputs

    spec = parse_tune(JOINT)
    flown: list = []
    rows = tune(spec, _joint_fly(flown))
    assert rows == tune(spec, _joint_fly([]))  # seeded
    assert len(rows) == 10 and all(f == [(0.8, 1), (0.8, 2), (0.7, 1), (0.7, 2)] for f in flown)
    for r in rows:
        th = r["switching.threshold"]
        assert r["calm.rms_cross_track_m"] == pytest.approx(0.2 * th + 0.0015)
        assert r["bci_authority_fraction"] == pytest.approx(0.55 * th)
        # feasible: calm RMS <= 0.4, calm brain >= 0.7 (th >= 1.27) and windy RMS <= 0.25 (th <= 2.07)
        assert (r["violation"] == 0) == (0.55 * th >= 0.7)
    best = pick_joint(rows)
    feasible = [r for r in rows if r["violation"] == 0]
    if feasible:  # the feasible trial with the lowest score: the smallest threshold that meets the brain target
        assert best["trial"] == min(feasible, key=lambda r: r["score"])["trial"]
        assert best["switching.threshold"] == min(r["switching.threshold"] for r in feasible)
    else:  # none: the least violating one
        assert best["violation"] == min(r["violation"] for r in rows)
    front = joint_front(spec, rows)  # one knob: error and brain share both rise with it, so all are on the front
    assert len(front) == len({r["switching.threshold"] for r in rows})
    record = write_outputs(spec, rows, tmp_path, "j.toml")
    assert record is not None and record["trial"] == best["trial"]
    for name in ("trials.csv", "pareto.csv", "pareto.png", "best.toml", "best.json"):
        assert (tmp_path / name).stat().st_size > 0, name
    cfg = loads_config((tmp_path / "best.toml").read_text(), "best.toml")
    assert cfg.control.switching.threshold == best["switching.threshold"]
    saved = json.loads((tmp_path / "best.json").read_text())
    assert set(saved["conditions"]) == {"calm", "windy"}
    # no gust set: the trials flew none, which is not what `--wind 2,0,0` alone implies
    windy = saved["conditions"]["windy"]["reproduce"]
    assert windy.endswith("--accuracy 0.7 --trials 2 --seed 1 --wind 2,0,0 --speed 3 --gust 0.0")
    with open(tmp_path / "trials.csv") as fh:
        head = next(csv.reader(fh))
    assert "calm.rms_cross_track_m" in head and "windy.bci_authority_fraction" in head and "violation" in head


def test_the_joint_example_tune_file_loads_and_fixes_the_predicted_point():
    from pathlib import Path

    from gcs.app.config import load_config

    root = Path(__file__).resolve().parents[3]
    spec = parse_tune((root / "examples/studies/tune_joint.toml").read_text(), "tune_joint.toml")
    assert [c.name for c in spec.conditions] == ["calm_08", "wind_07"]
    assert spec.fixed["switching.adapt"] == "reliability"
    pred = load_config(root / "examples/configs/shared_predicted.toml").control.switching
    assert spec.fixed["switching.threshold"] == pred.threshold and spec.fixed["switching.horizon_s"] == pred.horizon_s
    assert all(d.key.startswith("switching.reliability.") for d in spec.space)


def test_the_joint_config_is_the_joint_tunes_best_toml():
    import json
    from pathlib import Path

    from gcs.app.config import load_config

    root = Path(__file__).resolve().parents[3]
    out = root / "docs/results/tune_joint"
    best = json.loads((out / "best.json").read_text())
    assert best["feasible"] and set(best["conditions"]) == {"calm_08", "wind_07"}
    shipped = load_config(root / "examples/configs/shared_joint.toml").control
    assert shipped == load_config(out / "best.toml").control
    rel = shipped.switching.reliability
    for key, value in best["params"].items():
        assert getattr(rel, key.rpartition(".")[2]) == value, key
    assert shipped.switching.adapt == "reliability" and shipped.switching.judge == "predicted"
