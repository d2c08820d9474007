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
Must not: contain control code (a trial is a `ControlConfig` override, flown by `gcs.app.experiment`).
"""

from __future__ import annotations

import argparse
import csv
import json
import math
import tomllib
from collections.abc import Callable, Iterable, Mapping
from dataclasses import dataclass, field, fields, replace
from pathlib import Path
from typing import Any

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


@dataclass(frozen=True)
class Dim:
    key: str  # dotted, under [control]
    low: float
    high: float
    log: bool = False


@dataclass(frozen=True)
class TuneSpec:
    control: str = "shared"
    trials: int = 40
    flights: int = 3  # per trial, seeds seed .. seed + flights - 1
    seed: int = 0
    flight: dict[str, Any] = field(default_factory=dict)  # RunSpec overrides
    space: tuple[Dim, ...] = ()
    fixed: dict[str, Any] = field(default_factory=dict)  # dotted [control] keys every trial sets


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
    known = {"control", "trials", "flights", "seed", "flight", "space", "fixed"}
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
    flight: dict[str, Any] = {}
    for key, value in tune.get("flight", {}).items():
        if key not in FLIGHT_KEYS:
            raise _err(source, f"[tune.flight] {key}", value, f"unknown key (known: {', '.join(sorted(FLIGHT_KEYS))})")
        name, kind = FLIGHT_KEYS[key]
        if kind is tuple:
            ok = isinstance(value, list) and len(value) == 3 and all(_is_number(x) for x in value)
            if not ok:
                raise _err(source, f"[tune.flight] {key}", value, "must be three numbers [north, east, down] m/s")
            value = tuple(float(x) for x in value)
        elif kind is float:
            if not _is_number(value):
                raise _err(source, f"[tune.flight] {key}", value, "must be a finite number")
            value = float(value)
        elif not isinstance(value, kind) or isinstance(value, bool):
            raise _err(source, f"[tune.flight] {key}", value, f"must be a {kind.__name__}")
        flight[name] = value
    acc = flight.get("accuracy", 0.8)
    if not 0.0 < acc <= 1.0:
        raise _err(source, "[tune.flight] accuracy", acc, "must be in (0, 1]")
    flight["accuracy"] = acc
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
    return TuneSpec(control, ints["trials"], ints["flights"], ints["seed"], flight, space, fixed)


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


def trial_specs(spec: TuneSpec, control_config: Any) -> list[Any]:
    """The flights of one trial: the same seeds for every trial (the trials are paired)."""
    from gcs.app.experiment import RunSpec

    return [
        RunSpec(
            control=spec.control,
            trial=k,
            seed=spec.seed + k,
            keep_series=False,
            control_config=control_config,
            **spec.flight,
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


def tune(
    spec: TuneSpec, fly: Callable[[list[Any]], list[dict[str, Any]]], on_trial: Callable[[int], object] | None = None
) -> list[dict[str, Any]]:
    """Run the search; `fly(specs)` flies a trial's RunSpecs (on any executor). Returns one row per trial."""
    import optuna

    from controllers.shared import ControlConfig

    optuna.logging.set_verbosity(optuna.logging.WARNING)
    # multi-objective TPE: better than NSGA-II's random first generation on a budget of tens of trials
    sampler = optuna.samplers.TPESampler(seed=spec.seed, multivariate=True, n_startup_trials=max(2, spec.trials // 4))
    study = optuna.create_study(directions=["minimize", "maximize"], sampler=sampler)
    rows = []
    for n in range(spec.trials):
        trial = study.ask()
        params = {d.key: trial.suggest_float(d.key, d.low, d.high, log=d.log) for d in spec.space}
        try:
            config = with_overrides(ControlConfig(), {**spec.fixed, **params})
        except ValueError as exc:  # e.g. release >= threshold: an invalid point, not a crash
            study.tell(trial, state=optuna.trial.TrialState.PRUNED)
            rows.append({"trial": n, **params, "rms_cross_track_m": math.nan, "invalid": str(exc)})
            continue
        fig = figures(fly(trial_specs(spec, config)))
        rms = fig["rms_cross_track_m"]
        study.tell(trial, [rms if math.isfinite(rms) else 1e9, fig["bci_authority_fraction"]])
        rows.append({"trial": n, **params, **fig, "invalid": ""})
        if on_trial is not None:
            on_trial(n)
    return rows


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


def write_outputs(spec: TuneSpec, rows: list[dict[str, Any]], out: Path, source: str) -> dict[str, Any] | None:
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
    fl = spec.flight
    wind = fl.get("wind_ned_m_s", (0.0, 0.0, 0.0))
    argv = [
        "brainpilot experiment runway",
        f"--config {out / 'best.toml'}",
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
    record = {
        "tune_file": source,
        "control": spec.control,
        "params": params,
        "fixed": spec.fixed,
        "rms_cross_track_m": best["rms_cross_track_m"],
        "bci_authority_fraction": best["bci_authority_fraction"],
        "trial": best["trial"],
        "front_size": len(front),
        "reproduce": " ".join(argv) if fl.get("track", "runway") == "runway" and fl.get("laps", 1) == 1 else None,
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
    print(
        f"best.toml: cross-track RMS {best['rms_cross_track_m']:.3f} m, brain {best['bci_authority_fraction']:.0%}"
        f" (trial {best['trial']}, {best['front_size']} on the Pareto front); results in {args.out}/"
    )
    if best["reproduce"]:
        print(f"reproduce: {best['reproduce']}")
    return 0
