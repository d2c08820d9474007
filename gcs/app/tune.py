"""`brainpilot study tune TUNE.toml --out DIR [--executor local|dask:ADDRESS]`: search the shared-control settings
with Optuna.

Owns: the tune file (`[tune]`: the mode, trials, flights per trial, seed; `[tune.flight]`: the conditions every
flight flies, `gcs.app.experiment.RunSpec` fields; `[tune.fixed]`: dotted `[control]` keys every trial sets, e.g.
`"switching.judge" = "predicted"`, written into best.toml too; `[tune.space]`: dotted `[control]` keys →
`[low, high]` or `[low, high, "log"]`), the multi-objective search (cross-track RMS down, brain authority up:
Optuna's TPE, seeded, so the same file gives the same trials), each trial's flights (the same seeds for every
trial: paired), and the outputs: `trials.csv`, `pareto.csv`, `pareto.png`, `best.toml` (a `[control]` section
`brainpilot fly --config` and `brainpilot experiment runway --config` read) and `best.json` (its figures and the
command that reproduces them).
With `[[tune.conditions]]` (each a `[tune.flight]`-like table on top of `[tune.flight]`, with a `name` and optional
targets `max_rms_m` / `min_brain`) one trial flies every condition (the same seeds in each): the objectives are
each condition's cross-track RMS (down) and the brain authority averaged over the conditions (up), the targets
are Optuna constraints, and best.toml is the feasible trial (every target met) with the lowest RMS relative to
its targets (none feasible: the one closest to feasible); the files get one column per condition and figure.
Must not: contain control code (a trial is a `ControlConfig` override, flown by `gcs.app.experiment`).
"""

from __future__ import annotations

import argparse
import csv
import json
import math
import tomllib
from collections.abc import Callable, Iterable, Mapping, Sequence
from dataclasses import dataclass, field, fields, replace
from pathlib import Path
from typing import Any, Literal

from gcs.core.errors import UserError
from gcs.core.extras import require

MODES = ("shared", "blend")
# what a trial may set: the arbiter's and the score's settings, and the assistant's fuzzy scalings
DEFAULT_SPACE: dict[str, dict[str, tuple[float, float]]] = {
    "shared": {
        "switching.threshold": (0.6, 1.5),  # <= hard_threshold (1.5)
        "switching.release": (0.1, 0.55),
        "switching.brain_dwell_s": (0.0, 4.0),
        "switching.assistant_dwell_s": (0.5, 6.0),
        "switching.score.cross_track_limit_m": (0.5, 3.0),
        "switching.score.along_track_limit_m": (5.0, 30.0),
    },
    "blend": {
        "blending.full_authority_score": (0.05, 0.6),
        "blending.zero_authority_score": (0.7, 2.0),
        "blending.alpha_max": (0.5, 1.0),
        "blending.rise_per_s": (0.1, 2.0),
        "blending.score.cross_track_limit_m": (0.5, 3.0),
    },
}
FLIGHT_KEYS = {  # [tune.flight] key → (RunSpec field, type)
    "accuracy": ("accuracy", float),
    "period_s": ("period_s", float),
    "latency_s": ("latency_s", float),
    "speed_m_s": ("speed_m_s", float),
    "track": ("track", str),
    "laps": ("laps", int),
    "autopilot": ("autopilot", str),
    "wind_ned_m_s": ("wind_ned_m_s", tuple),
    "gust_m_s": ("gust_m_s", float),
}
BRAIN_TARGET = 0.7  # best.toml: the lowest-error Pareto point with the brain in command at least this much
TARGET_KEYS = {"max_rms_m", "min_brain"}  # [[tune.conditions]]: the targets a condition may set


@dataclass(frozen=True)
class Dim:
    key: str  # dotted, under [control]
    low: float
    high: float
    log: bool = False


@dataclass(frozen=True)
class Condition:
    """One `[[tune.conditions]]` table: what its flights fly (RunSpec overrides on top of `[tune.flight]`) and
    its targets (None = none)."""

    name: str
    flight: dict[str, Any] = field(default_factory=dict)
    max_rms_m: float | None = None
    min_brain: float | None = None


@dataclass(frozen=True)
class TuneSpec:
    control: str = "shared"
    trials: int = 40
    flights: int = 3  # per trial, seeds seed .. seed + flights - 1
    seed: int = 0
    flight: dict[str, Any] = field(default_factory=dict)  # RunSpec overrides
    space: tuple[Dim, ...] = ()
    fixed: dict[str, Any] = field(default_factory=dict)  # dotted [control] keys every trial sets
    conditions: tuple[Condition, ...] = ()  # a joint tune: every trial flies each (empty: [tune.flight] alone)


def _err(source: str, where: str, value: Any, why: str) -> UserError:
    return UserError(f"{source}: {where} = {value!r}: {why}")


def parse_tune(text: str, source: str = "<tune>") -> TuneSpec:
    """The tune file; a UserError naming the file, the key and the value on the first problem."""
    try:
        data = tomllib.loads(text)
    except tomllib.TOMLDecodeError as exc:
        raise UserError(f"{source}: TOML syntax error: {exc}") from None
    extra = set(data) - {"tune"}
    if extra:
        raise UserError(f"{source}: unknown table [{sorted(extra)[0]}] (a tune file has [tune] only)")
    tune = data.get("tune", {})
    known = {"control", "trials", "flights", "seed", "flight", "space", "fixed", "conditions"}
    for key in tune:
        if key not in known:
            raise _err(source, f"[tune] {key}", tune[key], f"unknown key (known: {', '.join(sorted(known))})")
    control = tune.get("control", "shared")
    if control not in MODES:
        raise _err(source, "[tune] control", control, f"must be one of {', '.join(MODES)}")
    ints = {}
    for key, default, least in (("trials", 40, 1), ("flights", 3, 1), ("seed", 0, 0)):
        v = tune.get(key, default)
        if not isinstance(v, int) or isinstance(v, bool) or v < least:
            raise _err(source, f"[tune] {key}", v, f"must be a whole number >= {least}")
        ints[key] = v
    flight = _parse_flight(tune.get("flight", {}), "[tune.flight]", source)
    acc = flight.get("accuracy", 0.8)
    if not 0.0 < acc <= 1.0:
        raise _err(source, "[tune.flight] accuracy", acc, "must be in (0, 1]")
    flight["accuracy"] = acc
    conditions = _parse_conditions(tune.get("conditions"), source)
    space = _parse_space(tune.get("space"), control, source)
    fixed = dict(tune.get("fixed", {}))
    for key, value in fixed.items():
        if any(d.key == key for d in space):
            raise _err(source, f'[tune.fixed] "{key}"', value, "also in [tune.space]: fix it or search it, not both")
    if fixed:
        from controllers.shared import ControlConfig

        try:
            with_overrides(ControlConfig(), fixed)
        except ValueError as exc:
            raise UserError(f"{source}: [tune.fixed]: {exc}") from None
    return TuneSpec(control, ints["trials"], ints["flights"], ints["seed"], flight, space, fixed, conditions)


def _parse_flight(raw: Mapping[str, Any], where: str, source: str, also: Iterable[str] = ()) -> dict[str, Any]:
    """A `[tune.flight]`-like table as RunSpec overrides (the keys in `also` are left to the caller)."""
    flight: dict[str, Any] = {}
    also = set(also)
    for key, value in raw.items():
        if key in also:
            continue
        if key not in FLIGHT_KEYS:
            known = ", ".join(sorted(set(FLIGHT_KEYS) | also))
            raise _err(source, f"{where} {key}", value, f"unknown key (known: {known})")
        name, kind = FLIGHT_KEYS[key]
        if kind is tuple:
            ok = isinstance(value, list) and len(value) == 3 and all(_is_number(x) for x in value)
            if not ok:
                raise _err(source, f"{where} {key}", value, "must be three numbers [north, east, down] m/s")
            value = tuple(float(x) for x in value)
        elif kind is float:
            if not _is_number(value):
                raise _err(source, f"{where} {key}", value, "must be a finite number")
            value = float(value)
        elif not isinstance(value, kind) or isinstance(value, bool):
            raise _err(source, f"{where} {key}", value, f"must be a {kind.__name__}")
        flight[name] = value
    return flight


def _parse_conditions(raw: Any, source: str) -> tuple[Condition, ...]:
    if raw is None:
        return ()
    if not isinstance(raw, list) or not raw or not all(isinstance(c, dict) for c in raw):
        raise _err(source, "[tune] conditions", raw, "must be one or more [[tune.conditions]] tables")
    out: list[Condition] = []
    for i, table in enumerate(raw):
        where = f"[[tune.conditions]] #{i + 1}"
        name = table.get("name", f"c{i + 1}")
        if not isinstance(name, str) or not name.replace("_", "").isalnum():
            raise _err(source, f"{where} name", name, "must be a word (letters, digits, _)")
        if any(c.name == name for c in out):
            raise _err(source, f"{where} name", name, "two conditions with the same name")
        flight = _parse_flight(table, where, source, also={"name", *TARGET_KEYS})
        if "accuracy" in flight and not 0.0 < flight["accuracy"] <= 1.0:
            raise _err(source, f"{where} accuracy", flight["accuracy"], "must be in (0, 1]")
        targets: dict[str, float | None] = {}
        for key in sorted(TARGET_KEYS):
            v = table.get(key)
            if v is not None and not (_is_number(v) and v >= 0):
                raise _err(source, f"{where} {key}", v, "must be a number >= 0")
            targets[key] = None if v is None else float(v)
        if targets["min_brain"] is not None and targets["min_brain"] > 1:
            raise _err(source, f"{where} min_brain", targets["min_brain"], "must be in [0, 1] (a fraction)")
        out.append(Condition(name, flight, targets["max_rms_m"], targets["min_brain"]))
    return tuple(out)


def _is_number(v: Any) -> bool:
    return isinstance(v, int | float) and not isinstance(v, bool) and math.isfinite(v)


def _parse_space(raw: Mapping[str, Any] | None, control: str, source: str) -> tuple[Dim, ...]:
    from controllers.shared import ControlConfig

    if raw is None:
        return tuple(Dim(k, lo, hi) for k, (lo, hi) in DEFAULT_SPACE[control].items())
    dims = []
    for key, value in raw.items():
        where = f'[tune.space] "{key}"'
        current = _lookup(ControlConfig(), key)
        if not isinstance(current, float):
            raise _err(source, where, value, "not a numeric [control] setting (e.g. switching.threshold)")
        ok = (
            isinstance(value, list)
            and len(value) in (2, 3)
            and all(_is_number(x) for x in value[:2])
            and (len(value) == 2 or value[2] == "log")
        )
        if not ok:
            raise _err(source, where, value, 'must be [low, high] or [low, high, "log"]')
        lo, hi = float(value[0]), float(value[1])
        log = len(value) == 3
        if not lo < hi or (log and lo <= 0):
            raise _err(source, where, value, "needs low < high (and low > 0 for log)")
        dims.append(Dim(key, lo, hi, log))
    if not dims:
        raise _err(source, "[tune.space]", {}, "empty: name at least one setting")
    return tuple(dims)


def _lookup(obj: Any, dotted: str) -> Any:
    for part in dotted.split("."):
        if not hasattr(obj, "__dataclass_fields__") or part not in {f.name for f in fields(obj)}:
            return None
        obj = getattr(obj, part)
    return obj


def with_overrides(control: Any, overrides: Mapping[str, float]) -> Any:
    """`control` (a `ControlConfig`) with dotted `[control]` keys replaced, through the config's own
    `apply_overrides` (the same checks as a config file); ValueError naming the problem when they refuse it."""
    from gcs.app.config import Config, apply_overrides

    try:
        return apply_overrides(
            Config(control=control), {f"control.{k}": v for k, v in overrides.items()}, source="tune"
        ).control
    except UserError as exc:
        raise ValueError(str(exc)) from None


# ---- the search ---------------------------------------------------------------------------------------------


def trial_specs(spec: TuneSpec, control_config: Any, condition: Condition | None = None) -> list[Any]:
    """The flights of one trial (of one condition of a joint tune): the same seeds for every trial (the trials
    are paired) and every condition."""
    from gcs.app.experiment import RunSpec

    flight = {**spec.flight, **(condition.flight if condition is not None else {})}
    return [
        RunSpec(
            control=spec.control,
            trial=k,
            seed=spec.seed + k,
            keep_series=False,
            control_config=control_config,
            **flight,
        )
        for k in range(spec.flights)
    ]


def figures(runs: Iterable[Mapping[str, Any]]) -> dict[str, float]:
    """Mean cross-track RMS and brain authority of a trial's flights; an incomplete flight scores inf."""
    runs = list(runs)
    rms = [r["rms_cross_track_m"] if r.get("completed") else math.inf for r in runs]
    brain = [r.get("bci_authority_fraction") or 0.0 for r in runs]
    return {
        "rms_cross_track_m": sum(rms) / len(rms),
        "bci_authority_fraction": sum(brain) / len(brain),
        "completed": sum(1 for r in runs if r.get("completed")) / len(runs),
    }


def condition_figures(spec: TuneSpec, runs: Sequence[Mapping[str, Any]]) -> dict[str, float]:
    """A joint trial's figures: `NAME.rms_cross_track_m`, `NAME.bci_authority_fraction`, `NAME.completed` per
    condition (the runs in condition order, `spec.flights` each), `bci_authority_fraction` (the mean over the
    conditions), `violation` (the targets missed, each relative to its target; 0 = feasible) and `score` (the
    worst condition's RMS relative to its target, or the RMS where it has none)."""
    out: dict[str, float] = {}
    violation, score, brain = 0.0, 0.0, 0.0
    for i, c in enumerate(spec.conditions):
        fig = figures(runs[i * spec.flights : (i + 1) * spec.flights])
        rms, b = fig["rms_cross_track_m"], fig["bci_authority_fraction"]
        for key, value in fig.items():
            out[f"{c.name}.{key}"] = value
        brain += b / len(spec.conditions)
        if c.max_rms_m is not None:
            violation += max(0.0, rms - c.max_rms_m) / max(c.max_rms_m, 1e-9) if math.isfinite(rms) else 1e9
        if c.min_brain is not None:
            violation += max(0.0, c.min_brain - b) / max(c.min_brain, 1e-9)
        score = max(score, rms / c.max_rms_m if c.max_rms_m else rms)
    out["bci_authority_fraction"] = brain
    out["violation"] = violation
    out["score"] = score
    return out


def _constraint_values(spec: TuneSpec, fig: Mapping[str, float]) -> list[float]:
    """Optuna constraints (<= 0 = met): each condition's RMS over its target, its target over its brain share."""
    vals: list[float] = []
    for c in spec.conditions:
        rms, b = fig[f"{c.name}.rms_cross_track_m"], fig[f"{c.name}.bci_authority_fraction"]
        if c.max_rms_m is not None:
            vals.append(rms - c.max_rms_m if math.isfinite(rms) else 1e9)
        if c.min_brain is not None:
            vals.append(c.min_brain - b)
    return vals or [0.0]


def tune(
    spec: TuneSpec, fly: Callable[[list[Any]], list[dict[str, Any]]], on_trial: Callable[[int], object] | None = None
) -> list[dict[str, Any]]:
    """Run the search; `fly(specs)` flies a trial's RunSpecs (on any executor). Returns one row per trial."""
    import optuna

    optuna.logging.set_verbosity(optuna.logging.WARNING)
    if spec.conditions:
        return _tune_joint(spec, fly, on_trial)
    study = optuna.create_study(directions=["minimize", "maximize"], sampler=_sampler(spec))
    rows = []
    for n in range(spec.trials):
        trial, params, config = _ask(study, spec)
        if isinstance(config, str):
            rows.append({"trial": n, **params, "rms_cross_track_m": math.nan, "invalid": config})
            continue
        fig = figures(fly(trial_specs(spec, config)))
        rms = fig["rms_cross_track_m"]
        study.tell(trial, [rms if math.isfinite(rms) else 1e9, fig["bci_authority_fraction"]])
        rows.append({"trial": n, **params, **fig, "invalid": ""})
        if on_trial is not None:
            on_trial(n)
    return rows


def _sampler(spec: TuneSpec) -> Any:
    """Multi-objective TPE: better than NSGA-II's random first generation on a budget of tens of trials."""
    import optuna

    return optuna.samplers.TPESampler(seed=spec.seed, multivariate=True, n_startup_trials=max(2, spec.trials // 4))


def _ask(study: Any, spec: TuneSpec) -> tuple[Any, dict[str, float], Any]:
    """The next trial, its point in the space, and its config; an invalid point (e.g. release >= threshold) is
    told to the study as pruned and comes back as the reason (a str) instead of a config, not a crash."""
    import optuna

    from controllers.shared import ControlConfig

    trial = study.ask()
    params = {d.key: trial.suggest_float(d.key, d.low, d.high, log=d.log) for d in spec.space}
    try:
        return trial, params, with_overrides(ControlConfig(), {**spec.fixed, **params})
    except ValueError as exc:
        study.tell(trial, state=optuna.trial.TrialState.PRUNED)
        return trial, params, str(exc)


def _tune_joint(
    spec: TuneSpec, fly: Callable[[list[Any]], list[dict[str, Any]]], on_trial: Callable[[int], object] | None
) -> list[dict[str, Any]]:
    """The joint tune: each trial flies every condition (in one `fly` call, so they share the executor)."""
    import optuna

    # the targets are the trials' constraints (Trial.set_constraint): TPE prefers the feasible trials
    down: list[Literal["minimize", "maximize"]] = ["minimize"] * len(spec.conditions)
    study = optuna.create_study(directions=[*down, "maximize"], sampler=_sampler(spec))
    rows = []
    for n in range(spec.trials):
        trial, params, config = _ask(study, spec)
        if isinstance(config, str):
            rows.append({"trial": n, **params, "score": math.nan, "invalid": config})
            continue
        specs = [s for c in spec.conditions for s in trial_specs(spec, config, c)]
        fig = condition_figures(spec, fly(specs))
        for k, value in enumerate(_constraint_values(spec, fig)):
            trial.set_constraint(f"target{k}", value)
        values = [fig[f"{c.name}.rms_cross_track_m"] for c in spec.conditions]
        values = [v if math.isfinite(v) else 1e9 for v in values]
        study.tell(trial, [*values, fig["bci_authority_fraction"]])
        rows.append({"trial": n, **params, **fig, "invalid": ""})
        if on_trial is not None:
            on_trial(n)
    return rows


def joint_front(spec: TuneSpec, rows: list[dict[str, Any]]) -> list[dict[str, Any]]:
    """The joint tune's non-dominated rows (each condition's RMS lower, the mean brain authority higher), by score."""
    keys = [f"{c.name}.rms_cross_track_m" for c in spec.conditions]
    ok = [r for r in rows if not r.get("invalid") and all(math.isfinite(r[k]) for k in keys)]

    def vec(r: Mapping[str, Any]) -> list[float]:
        return [r[k] for k in keys] + [-r["bci_authority_fraction"]]

    def dominates(a: list[float], b: list[float]) -> bool:
        return all(x <= y for x, y in zip(a, b)) and any(x < y for x, y in zip(a, b))

    front = [r for r in ok if not any(dominates(vec(o), vec(r)) for o in ok)]
    return sorted(front, key=lambda r: (r["score"], r["trial"]))


def pick_joint(rows: list[dict[str, Any]]) -> dict[str, Any] | None:
    """The feasible row (every target met) with the lowest score; none feasible: the least violating one."""
    ok = [r for r in rows if not r.get("invalid") and math.isfinite(r["score"])]
    if not ok:
        return None
    return min(ok, key=lambda r: (r["violation"] > 0, r["violation"], r["score"], r["trial"]))


def pareto(rows: list[dict[str, Any]]) -> list[dict[str, Any]]:
    """The non-dominated rows (lower RMS, higher brain authority), by RMS."""
    ok = [r for r in rows if not r.get("invalid") and math.isfinite(r["rms_cross_track_m"])]
    front = [
        r
        for r in ok
        if not any(
            o["rms_cross_track_m"] <= r["rms_cross_track_m"]
            and o["bci_authority_fraction"] >= r["bci_authority_fraction"]
            and (
                o["rms_cross_track_m"] < r["rms_cross_track_m"]
                or o["bci_authority_fraction"] > r["bci_authority_fraction"]
            )
            for o in ok
        )
    ]
    return sorted(front, key=lambda r: r["rms_cross_track_m"])


def pick(front: list[dict[str, Any]], brain_target: float = BRAIN_TARGET) -> dict[str, Any] | None:
    """The lowest-error point with the brain in command >= `brain_target`; else the most brain-led one."""
    if not front:
        return None
    meets = [r for r in front if r["bci_authority_fraction"] >= brain_target]
    if meets:
        return min(meets, key=lambda r: r["rms_cross_track_m"])
    return max(front, key=lambda r: r["bci_authority_fraction"])


def control_toml(params: Mapping[str, float], fixed: Mapping[str, Any] | None = None) -> str:
    """A `[control]` config section with the dotted settings (the file `--config` reads): the searched
    `params` as floats, the `fixed` ones as given."""
    import tomlkit

    doc = tomlkit.document()
    doc.add(tomlkit.comment("written by `brainpilot study tune`: the chosen Pareto point's [control] settings"))
    control = tomlkit.table()
    values: dict[str, Any] = {**(fixed or {}), **{k: float(v) for k, v in params.items()}}
    for dotted, value in sorted(values.items()):
        *parents, key = dotted.split(".")
        table = control
        for part in parents:
            if part not in table:
                table.add(part, tomlkit.table())
            table = table[part]
        table.add(key, value)  # floats in full precision: flying it again gives the trial's figures to the bit
    doc.add("control", control)
    return tomlkit.dumps(doc)


def reproduce_command(spec: TuneSpec, best_toml: Path, flight: Mapping[str, Any]) -> str | None:
    """The `experiment runway` command that flies these flights again (None: a track or laps it cannot fly)."""
    fl = flight
    wind = fl.get("wind_ned_m_s", (0.0, 0.0, 0.0))
    argv = [
        "brainpilot experiment runway",
        f"--config {best_toml}",
        f"--controls {spec.control}",
        f"--accuracy {fl['accuracy']:g}",
        f"--trials {spec.flights}",
        f"--seed {spec.seed}",
        f"--wind {','.join(f'{w:g}' for w in wind)}",
    ]
    for key, flag in (("period_s", "--period"), ("latency_s", "--latency"), ("speed_m_s", "--speed")):
        if key in fl:
            argv.append(f"{flag} {fl[key]:g}")
    from sitl_mock.dynamics import default_gust_m_s

    gust = fl.get("gust_m_s", 0.0)  # what the trials flew (RunSpec's default: none)
    if gust != default_gust_m_s(wind):  # not what `--wind` alone implies
        argv.append(f"--gust {gust!r}")  # full precision: the same flights
    return " ".join(argv) if fl.get("track", "runway") == "runway" and fl.get("laps", 1) == 1 else None


def write_joint_outputs(spec: TuneSpec, rows: list[dict[str, Any]], out: Path, source: str) -> dict[str, Any] | None:
    """A joint tune's trials.csv, pareto.csv (the non-dominated trials), pareto.png, best.toml and best.json."""
    out.mkdir(parents=True, exist_ok=True)
    keys = [d.key for d in spec.space]
    per = [
        f"{c.name}.{f}" for c in spec.conditions for f in ("rms_cross_track_m", "bci_authority_fraction", "completed")
    ]
    cols = ["trial", *keys, *per, "bci_authority_fraction", "violation", "score", "invalid"]
    front = joint_front(spec, rows)
    for name, table in (("trials.csv", rows), ("pareto.csv", front)):
        with open(out / name, "w", newline="") as fh:
            w = csv.DictWriter(fh, fieldnames=cols, extrasaction="ignore")
            w.writeheader()
            w.writerows(table)
    best = pick_joint(rows)
    _plot_joint(rows, best, out / "pareto.png", spec)
    if best is None:
        return None
    params = {k: best[k] for k in keys}
    (out / "best.toml").write_text(control_toml(params, spec.fixed))
    conditions = {}
    for c in spec.conditions:
        flight = {**spec.flight, **c.flight}
        conditions[c.name] = {
            "rms_cross_track_m": best[f"{c.name}.rms_cross_track_m"],
            "bci_authority_fraction": best[f"{c.name}.bci_authority_fraction"],
            "completed": best[f"{c.name}.completed"],
            "max_rms_m": c.max_rms_m,
            "min_brain": c.min_brain,
            "reproduce": reproduce_command(spec, out / "best.toml", flight),
        }
    record = {
        "tune_file": source,
        "control": spec.control,
        "params": params,
        "fixed": spec.fixed,
        "conditions": conditions,
        "feasible": best["violation"] == 0,
        "violation": best["violation"],
        "trial": best["trial"],
        "front_size": len(front),
        "feasible_trials": sum(1 for r in rows if not r.get("invalid") and r["violation"] == 0),
    }
    (out / "best.json").write_text(json.dumps(record, indent=2) + "\n")
    return record


def write_outputs(spec: TuneSpec, rows: list[dict[str, Any]], out: Path, source: str) -> dict[str, Any] | None:
    if spec.conditions:
        return write_joint_outputs(spec, rows, out, source)
    out.mkdir(parents=True, exist_ok=True)
    keys = [d.key for d in spec.space]
    cols = ["trial", *keys, "rms_cross_track_m", "bci_authority_fraction", "completed", "invalid"]
    front = pareto(rows)
    for name, table in (("trials.csv", rows), ("pareto.csv", front)):
        with open(out / name, "w", newline="") as fh:
            w = csv.DictWriter(fh, fieldnames=cols, extrasaction="ignore")
            w.writeheader()
            w.writerows(table)
    best = pick(front)
    _plot(rows, front, best, out / "pareto.png", spec)
    if best is None:
        return None
    params = {k: best[k] for k in keys}
    (out / "best.toml").write_text(control_toml(params, spec.fixed))
    reproduce = reproduce_command(spec, out / "best.toml", spec.flight)
    record = {
        "tune_file": source,
        "control": spec.control,
        "params": params,
        "fixed": spec.fixed,
        "rms_cross_track_m": best["rms_cross_track_m"],
        "bci_authority_fraction": best["bci_authority_fraction"],
        "trial": best["trial"],
        "front_size": len(front),
        "reproduce": reproduce,
    }
    (out / "best.json").write_text(json.dumps(record, indent=2) + "\n")
    return record


def _plot(rows: list[dict[str, Any]], front: list[dict[str, Any]], best: Any, path: Path, spec: TuneSpec) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    ok = [r for r in rows if not r.get("invalid") and math.isfinite(r["rms_cross_track_m"])]
    fig, ax = plt.subplots(figsize=(6, 4.5))
    ax.scatter(
        [r["bci_authority_fraction"] for r in ok], [r["rms_cross_track_m"] for r in ok], s=14, c="0.7", label="trials"
    )
    ax.plot(
        [r["bci_authority_fraction"] for r in front],
        [r["rms_cross_track_m"] for r in front],
        "o-",
        color="tab:blue",
        label="Pareto front",
    )
    if best is not None:
        ax.plot(
            [best["bci_authority_fraction"]],
            [best["rms_cross_track_m"]],
            "*",
            ms=16,
            color="tab:red",
            label="best.toml",
        )
    ax.set_xlabel("brain authority (fraction of the track)")
    ax.set_ylabel("cross-track RMS [m]")
    ax.set_title(f"study tune: {spec.control}, accuracy {spec.flight.get('accuracy', 0.8):g}, {len(ok)} trials")
    ax.grid(alpha=0.3)
    ax.legend()
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)


def _plot_joint(rows: list[dict[str, Any]], best: Any, path: Path, spec: TuneSpec) -> None:
    """One panel per condition: each trial's RMS over its brain authority there, the feasible trials (every
    condition's targets met) marked, the targets dashed, best.toml starred."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    n = len(spec.conditions)
    fig, axes = plt.subplots(1, n, figsize=(5.2 * n, 4.5), squeeze=False)
    for ax, c in zip(axes[0], spec.conditions):
        rk, bk = f"{c.name}.rms_cross_track_m", f"{c.name}.bci_authority_fraction"
        ok = [r for r in rows if not r.get("invalid") and math.isfinite(r[rk])]
        feas = [r for r in ok if r["violation"] == 0]
        ax.scatter([r[bk] for r in ok], [r[rk] for r in ok], s=14, c="0.7", label="trials")
        ax.scatter([r[bk] for r in feas], [r[rk] for r in feas], s=22, c="tab:blue", label="every target met")
        if c.max_rms_m is not None:
            ax.axhline(c.max_rms_m, ls="--", c="tab:green", lw=1, label=f"RMS <= {c.max_rms_m:g} m")
        if c.min_brain is not None:
            ax.axvline(c.min_brain, ls=":", c="tab:green", lw=1, label=f"brain >= {c.min_brain:.0%}")
        if best is not None and math.isfinite(best.get(rk, math.nan)):
            ax.plot([best[bk]], [best[rk]], "*", ms=16, color="tab:red", label="best.toml")
        fl = {**spec.flight, **c.flight}
        wind = math.hypot(*fl.get("wind_ned_m_s", (0.0, 0.0, 0.0)))
        ax.set_title(f"{c.name}: accuracy {fl.get('accuracy', 0.8):g}, wind {wind:g} m/s, {len(ok)} trials")
        ax.set_xlabel("brain authority (fraction of the track)")
        ax.set_ylabel("cross-track RMS [m]")
        ax.grid(alpha=0.3)
        ax.legend(fontsize=8)
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)


# ---- command line -------------------------------------------------------------------------------------------


def configure(parser: argparse.ArgumentParser) -> None:
    parser.add_argument(
        "file", type=Path, metavar="TUNE.toml", help="the tune file ([tune], [tune.flight], [tune.space])"
    )
    parser.add_argument("--out", type=Path, default=Path("tune_out"), help="output directory (default tune_out)")
    parser.add_argument("--trials", type=int, default=None, help="override [tune] trials")
    parser.add_argument("--jobs", type=int, default=None, help="worker processes (default: up to 2)")


def fly_on(executor: str, jobs: int) -> Callable[[list[Any]], list[dict[str, Any]]]:
    """`fly(specs)` on a `study run` executor (`local` processes or `dask:ADDRESS`): the rows in spec order."""
    from gcs.app import study_exec

    def fly(specs: list[Any]) -> list[dict[str, Any]]:
        tasks = [study_exec.FlightTask(str(i), s) for i, s in enumerate(specs)]
        rows = {row["flight_id"]: row for row in study_exec.execute(tasks, executor, jobs)}
        return [rows[t.flight_id] for t in tasks]

    return fly


def run(args: argparse.Namespace) -> int:
    import os
    import time

    from gcs.app import study_exec

    executor = study_exec.parse_executor(getattr(args, "executor", "local"))
    require("optuna", "study tune")
    require("matplotlib", "study tune (pareto.png)")
    path: Path = args.file
    try:
        text = path.read_text()
    except OSError as exc:
        raise UserError(f"{path}: cannot read the tune file ({exc.strerror})") from None
    spec = parse_tune(text, str(path))
    if args.trials is not None:
        if args.trials < 1:
            raise UserError(f"--trials: must be >= 1, got {args.trials}")
        spec = replace(spec, trials=args.trials)
    jobs = args.jobs or min(2, os.cpu_count() or 1)
    study_exec.check_executor(executor)
    wall = time.perf_counter()

    def progress(n: int) -> None:
        print(f"tune: trial {n + 1}/{spec.trials} ({time.perf_counter() - wall:.0f} s)", flush=True)

    rows = tune(spec, fly_on(executor, jobs), on_trial=progress)
    best = write_outputs(spec, rows, args.out, str(path))
    if best is None:
        print(f"no valid trial: see {args.out}/trials.csv")
        return 1
    if spec.conditions:
        figs = ", ".join(
            f"{name} {c['rms_cross_track_m']:.3f} m / brain {c['bci_authority_fraction']:.0%}"
            for name, c in best["conditions"].items()
        )
        met = "every target met" if best["feasible"] else f"targets missed (violation {best['violation']:.3f})"
        print(f"best.toml: {figs}: {met} (trial {best['trial']}, {best['feasible_trials']} feasible); in {args.out}/")
        for name, c in best["conditions"].items():
            if c["reproduce"]:
                print(f"reproduce {name}: {c['reproduce']}")
        return 0
    print(
        f"best.toml: cross-track RMS {best['rms_cross_track_m']:.3f} m, brain {best['bci_authority_fraction']:.0%}"
        f" (trial {best['trial']}, {best['front_size']} on the Pareto front); results in {args.out}/"
    )
    if best["reproduce"]:
        print(f"reproduce: {best['reproduce']}")
    return 0
