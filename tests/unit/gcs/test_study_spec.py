"""The study file (gcs.app.study_spec): one-line errors naming file:line, table, key and value; the expansion
into flights (grid, random, Latin hypercube; modes with their own parameters; trials on shared seeds) and
the flight ids a resume relies on; the results file (gcs.app.study_store) read back after a kill."""

from __future__ import annotations

import math
import subprocess
import sys
import textwrap
from pathlib import Path

import pytest

from gcs.app.cli import main
from gcs.app.study_spec import confusion_matrix, flight_id, loads_study, plan
from gcs.app.study_store import COLUMNS, RESULTS_FILE, ResultStore
from gcs.core.errors import UserError

BASE = """\
[study]
name = "t"
trials = 2

[operator]
accuracy = [0.7, 0.9]

[environment]
track = "line"

[environment.dims.line]
length_m = 20.0

[control]
modes = ["brain", "shared", "auto"]
"""


def _error(text: str) -> str:
    with pytest.raises(UserError) as info:
        loads_study(textwrap.dedent(text), source="s.toml")
    return str(info.value)


@pytest.mark.parametrize(
    "text, expected",
    [
        ("[operator]\naccuracy = 1.5\n", "s.toml:2: [operator] accuracy = 1.5: must be in (0, 1]"),
        ("[operator]\n\naccuracy = [0.7, 0]\n", "s.toml:3: [operator] accuracy = [0.7, 0]: must be in (0, 1]"),
        ("[operator]\nacuracy = 0.7\n", "s.toml:2: [operator] acuracy: unknown key (known: accuracy, period_s,"),
        ('[study]\nsampling = "sobol"\n', 's.toml:2: [study] sampling = "sobol": expected one of grid, random, lhs'),
        ("[study]\ntrials = 0\n", "s.toml:2: [study] trials = 0: must be >= 1"),
        ("[study]\ntrials = 2.5\n", "s.toml:2: [study] trials = 2.5: expected an integer"),
        ('[environment]\nspeed_m_s = "fast"\n', 's.toml:2: [environment] speed_m_s = "fast": expected a number'),
        (
            '[environment]\ngust_m_s = "gusty"\n',
            's.toml:2: [environment] gust_m_s = "gusty": expected a number or "auto"',
        ),
        ("[weather]\nwind = 1\n", "s.toml:1: [weather]: unknown table (known: study, operator, environment, control)"),
        (
            "[operator]\naccuracy = {min = 0.6, max = 0.9}\n",
            's.toml:2: [operator] accuracy = {min = 0.6, max = 0.9}: a range needs [study] sampling = "random"',
        ),
        (
            '[study]\nsampling = "lhs"\n[operator]\naccuracy = {min = 0.9, max = 0.6}\n',
            "s.toml:4: [operator] accuracy = {min = 0.9, max = 0.6}: a range needs min < max",
        ),
        ('[study]\nsampling = "lhs"\n', 's.toml:2: [study] sampling = "lhs": needs at least one {min, max} range'),
        (
            '[control]\nmodes = ["brain", "telepathy"]\n',
            's.toml:2: [control] modes = ["brain", "telepathy"]: expected one of brain',
        ),
        (
            '[control]\nmodes = ["shared"]\n[control.shared]\n"switching.threshold" = [1.0, -2]\n',
            "s.toml:4: [control.shared] switching.threshold = [1, -2]: must be > 0",
        ),
        (
            '[control]\nmodes = ["shared"]\n[control.shared.switching]\nthreshhold = 1.0\n',
            "s.toml:4: [control.shared] switching.threshhold = 1: unknown key",
        ),
        (
            '[control]\nmodes = ["brain"]\n[control.shared]\n"switching.threshold" = 1.0\n',
            "s.toml:3: [control.shared]: parameters for a mode not in [control] modes (brain)",
        ),
        (
            '[environment]\ntrack = "line"\n[environment.dims.line]\nlength_m = -5.0\n',
            "s.toml:4: [environment.dims.line] length_m = -5: must be > 0",
        ),
        (
            '[environment]\ntrack = "line"\n[environment.dims.runway]\nradius_m = 5.0\n',
            "s.toml:3: [environment.dims.runway]: dimensions for a track the study does not fly",
        ),
        ("[operator]\nperiod_s = 0.5\nlatency_s = 6.0\n", "s.toml:3: [operator] latency_s = 6: more than 10 decision"),
        ("[operator\naccuracy = 1\n", "s.toml: TOML syntax error"),
    ],
)
def test_a_bad_study_is_one_line_naming_file_line_key_and_value(text, expected):
    message = _error(text)
    assert message.startswith(expected), message
    assert "\n" not in message


def test_the_command_says_it_in_one_line_and_exits_2(tmp_path, capsys):
    study = tmp_path / "bad.toml"
    study.write_text("[operator]\naccuracy = 2\n")
    assert main(["study", "run", str(study), "--out", str(tmp_path / "out")]) == 2
    err = capsys.readouterr().err
    assert err == f"brainpilot study: error: {study}:2: [operator] accuracy = 2: must be in (0, 1]\n"
    assert main(["study", "run", str(tmp_path / "nope.toml"), "--out", str(tmp_path / "out")]) == 2
    assert main(["study", "run", str(study), "--out", str(tmp_path), "--executor", "spark"]) == 2
    err = capsys.readouterr().err
    assert "nope.toml: study file not found" in err and "--executor spark: expected local or dask:" in err
    assert not (tmp_path / "out").exists()  # nothing flown, nothing written


def test_grid_crosses_every_list_modes_pair_on_seeds_and_brainless_modes_fly_once():
    flights = plan(loads_study(BASE))
    # brain and shared: 2 accuracies x 2 trials each; auto: once per trial (no operator)
    assert [f.arm for f in flights].count("brain") == 4 and [f.arm for f in flights].count("auto") == 2
    assert len(flights) == 10 and len({f.flight_id for f in flights}) == 10
    assert {f.spec.seed for f in flights} == {0, 1} and all(f.spec.seed == f.spec.trial for f in flights)
    auto = [f for f in flights if f.arm == "auto"]
    assert all(math.isnan(f.spec.accuracy) and f.conditions["accuracy"] is None for f in auto)
    shared = [f for f in flights if f.arm == "shared"]
    assert {f.spec.accuracy for f in shared} == {0.7, 0.9} and all(
        f.spec.track_dims == {"length_m": 20.0} for f in shared
    )


def test_mode_parameters_are_their_own_arms_built_by_the_configs_validators():
    text = BASE + '\n[control.shared]\n"switching.threshold" = [0.8, 1.2]\nswitching.brain_dwell_s = 3.0\n'
    flights = plan(loads_study(text))
    arms = sorted({f.arm for f in flights})
    assert arms == [
        "auto",
        "brain",
        "shared[switching.threshold=0.8,switching.brain_dwell_s=3]",
        "shared[switching.threshold=1.2,switching.brain_dwell_s=3]",
    ]
    one = next(f for f in flights if f.arm.startswith("shared[switching.threshold=1.2"))
    assert one.spec.control_config.switching.threshold == 1.2
    assert one.spec.control_config.switching.brain_dwell_s == 3.0
    assert next(f for f in flights if f.arm == "brain").spec.control_config is None  # the defaults


def test_lhs_draws_the_samples_within_the_ranges_stratified_and_shared_by_modes():
    text = """\
    [study]
    sampling = "lhs"
    samples = 10
    trials = 1
    [operator]
    accuracy = {min = 0.6, max = 0.9}
    [environment]
    wind_m_s = [0.0, 2.0]
    [control]
    modes = ["brain", "shared"]
    [control.shared]
    "switching.threshold" = {min = 0.5, max = 1.5}
    """
    flights = plan(loads_study(textwrap.dedent(text)))
    assert len(flights) == 2 * 10 * 2  # winds x samples x modes
    acc = sorted({f.spec.accuracy for f in flights if f.arm == "brain" and f.conditions["wind_m_s"] == 0.0})
    assert len(acc) == 10 and all(0.6 <= a <= 0.9 for a in acc)
    assert sorted(int((a - 0.6) / 0.03) for a in acc) == list(range(10))  # one per stratum: a Latin hypercube
    thresholds = [f.spec.control_config.switching.threshold for f in flights if f.arm.startswith("shared")]
    assert len(set(thresholds)) == 10 and all(0.5 <= t <= 1.5 for t in thresholds)
    by_point = {}
    for f in flights:
        by_point.setdefault(f.point, set()).add(f.spec.accuracy)
    assert all(len(v) == 1 for v in by_point.values())  # brain and shared fly the same operator at each point
    again = plan(loads_study(textwrap.dedent(text)))
    assert [f.flight_id for f in again] == [f.flight_id for f in flights]  # the sampler is seeded


def test_random_sampling_is_seeded_by_sample_seed():
    text = '[study]\nsampling = "random"\nsamples = 4\ntrials = 1\n[operator]\nlatency_s = {min = 0.2, max = 0.8}\n'
    text += '[control]\nmodes = ["brain", "shared"]\n'
    a = {f.spec.latency_s for f in plan(loads_study(text))}
    b = {f.spec.latency_s for f in plan(loads_study(text.replace("trials = 1", "trials = 1\nsample_seed = 9")))}
    assert len(a) == 4 and a != b and all(0.2 <= x <= 0.8 for x in a | b)


def test_flight_ids_are_the_hash_of_what_is_flown_stable_across_processes():
    flights = plan(loads_study(BASE))
    code = (
        "from gcs.app.study_spec import loads_study, plan; import sys; "
        "print(' '.join(f.flight_id for f in plan(loads_study(sys.stdin.read()))))"
    )
    out = subprocess.run(
        [sys.executable, "-c", code], input=BASE, capture_output=True, text=True, check=True, timeout=60
    ).stdout.split()
    assert out == [f.flight_id for f in flights]
    # renaming the study or adding a mode changes no id; a different seed or wind does
    renamed = plan(loads_study(BASE.replace('name = "t"', 'name = "u"').replace('"auto"]', '"auto", "blend"]')))
    assert {f.flight_id for f in flights} <= {f.flight_id for f in renamed}
    windy = plan(loads_study(BASE.replace('track = "line"', 'track = "line"\nwind_m_s = 1.0')))
    assert not {f.flight_id for f in flights} & {f.flight_id for f in windy}
    spec = flights[0].spec
    assert flight_id(spec, {}) != flight_id(spec, {"switching.threshold": 1.0})


@pytest.mark.parametrize("pattern", ["mirror", "rest"])
def test_confusion_patterns_are_row_stochastic_with_the_accuracy_on_the_diagonal(pattern):
    m = confusion_matrix(pattern, 0.75)
    assert m is not None and all(math.isclose(sum(r), 1.0) for r in m)
    assert all(m[i][i] == 0.75 for i in range(len(m)))
    assert confusion_matrix("uniform", 0.75) is None
    if pattern == "mirror":
        assert m[1][2] == pytest.approx(0.25)  # left is read as right


def test_results_file_drops_a_row_cut_short_by_a_kill_and_refuses_another_layout(tmp_path):
    store = ResultStore(tmp_path).open()
    row = dict.fromkeys(COLUMNS)
    store.append({**row, "flight_id": "a", "rms_cross_track_m": 0.1 + 0.2, "completed": True, "error": ""})
    store.append({**row, "flight_id": "a", "rms_cross_track_m": 9.0})  # never twice
    store.close()
    path = tmp_path / RESULTS_FILE
    with open(path, "a") as f:
        f.write("b,shared,sha")  # the row being written when SIGKILL came
    again = ResultStore(tmp_path).open()
    assert list(again.done) == ["a"] and again.done["a"]["rms_cross_track_m"] == 0.1 + 0.2  # bit for bit
    assert again.done["a"]["completed"] is True and again.done["a"]["accuracy"] is None
    again.close()
    assert path.read_text().count("\n") == 2
    Path(path).write_text("flight_id,rms\nx,1\n")
    with pytest.raises(UserError, match="use a new --out directory"):
        ResultStore(tmp_path).open()


@pytest.mark.parametrize("name", ["accuracy_wind.toml", "arbiter_lhs.toml"])
def test_the_example_studies_load_and_plan_as_their_comments_say(name):
    from gcs.app.study_spec import load_study

    path = Path(__file__).resolve().parents[3] / "examples" / "studies" / name
    flights = plan(load_study(path))
    assert len(flights) == {"accuracy_wind.toml": 525, "arbiter_lhs.toml": 216}[name]
    assert len({f.flight_id for f in flights}) == len(flights)
