"""What a study file is, and the flights it stands for: the TOML schema of `brainpilot study run STUDY.toml`.

Owns: the study tree (`SECTIONS`: every table and key with its type, default, rule and doc line), loading a
study file with one-line errors that name the file, line, table, key and value
(`study.toml:7: [operator] accuracy = 1.5: must be in (0, 1]`; unknown tables and keys are errors), and the
expansion of a valid study into its flights (`plan`): lists are grid axes, `{min, max}` ranges are sampled
(`[study] sampling = "random"` or `"lhs"`, scipy.stats.qmc's Latin hypercube), each mode crossed with its own
parameters (`[control.MODE]`, keys of the `[control]` config table, checked by the config's own validators),
times the trials (trial k flies seed + k, the same seeds for every mode, so modes are paired on them). Each
flight carries a stable id, the hash of what it flies (`flight_id`), so a study resumes by id.
Must not: fly, read clocks, or import scipy before a sampled study needs it.
"""

from __future__ import annotations

import hashlib
import inspect
import itertools
import json
import math
import re
import tomllib
from collections.abc import Callable, Mapping
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from gcs.app.experiment import ALL_CONTROLS, BCI_CONTROLS, RunSpec
from gcs.core.errors import UserError

SAMPLINGS = ("grid", "random", "lhs")
CONFUSIONS = ("uniform", "mirror", "rest")
STUDY_TRACKS = ("runway", "line", "square")  # closed or open tracks with a length (hover has none to fly)
TRACK_DIMS: dict[str, tuple[str, ...]] = {
    "runway": ("straight_m", "radius_m", "turn"),
    "line": ("length_m",),
    "square": ("side_m", "corner_radius_m", "turn"),
}


@dataclass(frozen=True)
class Key:
    """One key of the study file: its type, default, doc line, rule, and whether it may be swept (a list of
    values, or a `{min, max}` range when sampling)."""

    kind: type  # float | int | str
    default: Any
    doc: str
    sweep: bool = True
    choices: tuple[str, ...] | None = None
    check: Callable[[Any], str | None] | None = None  # value -> the reason it is wrong, or None
    words: tuple[str, ...] = ()  # a float key that also takes these words (gust_m_s = "auto")


def _between(lo: float, hi: float, lo_open: bool = False) -> Callable[[Any], str | None]:
    def check(v: Any) -> str | None:
        ok = (lo < v if lo_open else lo <= v) and v <= hi
        return None if ok else f"must be in {'(' if lo_open else '['}{lo:g}, {hi:g}]"

    return check


def _at_least(lo: float, open_: bool = False) -> Callable[[Any], str | None]:
    def check(v: Any) -> str | None:
        ok = v > lo if open_ else v >= lo
        return None if ok else f"must be {'>' if open_ else '>='} {lo:g}"

    return check


SECTIONS: dict[str, dict[str, Key]] = {
    "study": {
        "name": Key(str, "study", "a name for the reports", sweep=False),
        "trials": Key(
            int, 3, "trials per cell: trial k flies seed + k (the same seeds for every mode)", False, check=_at_least(1)
        ),
        "seed": Key(int, 0, "the first trial's seed", sweep=False),
        "sampling": Key(
            str,
            "grid",
            "grid (lists only) | random | lhs (Latin hypercube over the {min, max} ranges)",
            sweep=False,
            choices=SAMPLINGS,
        ),
        "samples": Key(
            int,
            16,
            "random / lhs: points drawn over the ranges (each crossed with the lists)",
            False,
            check=_at_least(1),
        ),
        "sample_seed": Key(int, 0, "random / lhs: the sampler's seed", sweep=False),
    },
    "operator": {
        "accuracy": Key(float, 0.8, "the simulated decoder's accuracy", check=_between(0.0, 1.0, lo_open=True)),
        "period_s": Key(float, 1.0, "decision period, s", check=_between(0.1, 10.0)),
        "latency_s": Key(float, 0.3, "decoder latency, s (at most 10 periods)", check=_between(0.0, 10.0)),
        "confusion": Key(
            str,
            "uniform",
            "where the wrong decodes go: uniform (any other class) | mirror (left<->right, "
            "up<->down, forward<->hover) | rest (hover; hover's own errors uniform)",
            choices=CONFUSIONS,
        ),
    },
    "environment": {
        "track": Key(
            str, "runway", "runway | line | square (dimensions in [environment.dims.TRACK])", choices=STUDY_TRACKS
        ),
        "speed_m_s": Key(float, 3.0, "cruise speed, m/s", check=_between(0.5, 8.0)),
        "altitude_m": Key(float, 5.0, "track altitude, m", check=_between(1.0, 100.0)),
        "laps": Key(int, 1, "laps per flight", check=_at_least(1)),
        "wind_m_s": Key(float, 0.0, "steady wind speed, m/s", check=_between(0.0, 15.0)),
        "wind_to_deg": Key(
            float, 90.0, "where the wind blows to, degrees from north (90 = toward east)", check=_between(-360.0, 360.0)
        ),
        "gust_m_s": Key(
            float,
            "auto",
            'gust strength, RMS m/s per horizontal axis; "auto" = a third of the wind',
            check=_between(0.0, 10.0),
            words=("auto",),
        ),
        "autopilot": Key(str, "px4", "the mock's personality: px4 | ardupilot", choices=("px4", "ardupilot")),
    },
    "control": {
        "modes": Key(
            str,
            ("brain", "shared", "blend", "auto"),
            f"the control modes flown: {' | '.join(ALL_CONTROLS)}",
            sweep=False,
            choices=ALL_CONTROLS,
        ),
    },
}
SECTION_DOCS = {
    "study": "the study as a whole: trials, seeds and sampling",
    "operator": "the simulated operator (bci_adapters.sim_operator); used by brain, shared and blend",
    "environment": "wind, gusts, track and speed",
    "environment.dims": "[environment.dims.TRACK]: the track's dimensions (the config's [track.TRACK] keys)",
    "control": "the modes; [control.MODE] holds that mode's parameters, any key of the config's [control] table "
    '(e.g. "switching.threshold" = [0.8, 1.0])',
}
OPERATOR_KEYS = tuple(SECTIONS["operator"])
ENVIRONMENT_KEYS = tuple(SECTIONS["environment"])


# ------------------------------------------------------------------------------------------------ errors


def show(value: Any) -> str:
    """A value as an error line shows it (TOML-like)."""
    if isinstance(value, bool):
        return "true" if value else "false"
    if isinstance(value, str):
        return json.dumps(value)
    if isinstance(value, float):
        return f"{value:g}"
    if isinstance(value, list):
        return "[" + ", ".join(show(v) for v in value) + "]"
    if isinstance(value, dict):
        return "{" + ", ".join(f"{k} = {show(v)}" for k, v in value.items()) + "}"
    return str(value)


class _Lines:
    """Where a table or key sits in the TOML text (for the error line). A plain scan: the table headers and
    `key =` lines (bare, dotted or quoted keys); the header's line when the key is not found, else line 1."""

    _HEADER = re.compile(r"^\s*\[\s*([^\]]+?)\s*\]\s*(#.*)?$")
    _KEY = re.compile(
        r"""^\s*((?:"[^"]*"|'[^']*'|[A-Za-z0-9_-]+)(?:\s*\.\s*(?:"[^"]*"|'[^']*'|[A-Za-z0-9_-]+))*)\s*="""
    )

    def __init__(self, text: str) -> None:
        self.tables: dict[str, int] = {}
        self.keys: dict[tuple[str, str], int] = {}
        table = ""
        for n, line in enumerate(text.splitlines(), start=1):
            m = self._HEADER.match(line)
            if m:
                table = self._dotted(m.group(1))
                self.tables.setdefault(table, n)
                continue
            m = self._KEY.match(line)
            if m:
                key = self._dotted(m.group(1))
                full = f"{table}.{key}" if table else key
                tab, _, leaf = full.rpartition(".")
                self.keys.setdefault((tab, leaf), n)
                self.keys.setdefault((table, key), n)

    @staticmethod
    def _dotted(text: str) -> str:
        parts = re.findall(r""""([^"]*)"|'([^']*)'|([A-Za-z0-9_-]+)""", text)
        return ".".join(a or b or c for a, b, c in parts)

    def of(self, table: str, key: str | None = None) -> int:
        if key is not None and (table, key) in self.keys:
            return self.keys[(table, key)]
        if key is not None and "." in key:  # a dotted parameter key written as nested tables
            tab, _, leaf = f"{table}.{key}".rpartition(".")
            if (tab, leaf) in self.keys:
                return self.keys[(tab, leaf)]
        return self.tables.get(table, 1)


class _Errors:
    def __init__(self, source: str, lines: _Lines) -> None:
        self.source, self.lines = source, lines

    def fail(self, table: str, key: str | None, message: str, value: Any = None, has_value: bool = True) -> None:
        where = f"{self.source}:{self.lines.of(table, key)}"
        what = f"[{table}]" if key is None else f"[{table}] {key}"
        if key is not None and has_value:
            what += f" = {show(value)}"
        raise UserError(f"{where}: {what}: {message}")


# ------------------------------------------------------------------------------------------------ the study


@dataclass(frozen=True)
class Range:
    """A `{min, max}` axis: sampled uniformly (random) or by Latin hypercube (lhs)."""

    lo: float
    hi: float


Axis = tuple[Any, ...] | Range  # the values of a swept key (a scalar is a one-value tuple)


@dataclass(frozen=True)
class Study:
    source: str
    name: str
    trials: int
    seed: int
    sampling: str
    samples: int
    sample_seed: int
    operator: dict[str, Axis]
    environment: dict[str, Axis]
    dims: dict[str, dict[str, Any]]  # track -> its dimensions
    modes: tuple[str, ...]
    params: dict[str, dict[str, Axis]]  # mode -> dotted [control] key -> axis


def load_study(path: str | Path) -> Study:
    path = Path(path)
    try:
        raw = path.read_bytes()
    except FileNotFoundError:
        raise UserError(f"{path}: study file not found") from None
    except OSError as exc:
        raise UserError(f"{path}: cannot read study file ({exc.strerror})") from None
    try:
        text = raw.decode("utf-8")
    except UnicodeDecodeError as exc:
        raise UserError(f"{path}: not UTF-8 text (byte {exc.start})") from None
    return loads_study(text, source=str(path))


def loads_study(text: str, source: str = "<study>") -> Study:
    try:
        data = tomllib.loads(text)
    except tomllib.TOMLDecodeError as exc:
        raise UserError(f"{source}: TOML syntax error: {exc}") from None
    err = _Errors(source, _Lines(text))
    for table in data:
        if table not in SECTIONS:
            err.fail(table, None, f"unknown table (known: {', '.join(SECTIONS)})")
        if not isinstance(data[table], dict):
            err.fail(table, None, "expected a table")
    sampled = data.get("study", {}).get("sampling", "grid") != "grid"
    values: dict[str, dict[str, Any]] = {}
    for table, keys in SECTIONS.items():
        given = dict(data.get(table, {}))
        sub = {}
        if table == "environment":
            sub["dims"] = given.pop("dims", {})
        if table == "control":
            sub = {m: given.pop(m) for m in list(given) if m in ALL_CONTROLS}
        values[table] = {}
        for key, value in given.items():
            if key not in keys:
                known = ", ".join(keys) + (", dims" if table == "environment" else "")
                if table == "control":
                    known += ", and a [control.MODE] table per mode"
                err.fail(table, key, f"unknown key (known: {known})", has_value=False)
            values[table][key] = _axis(err, table, key, keys[key], value, sampled)
        for key, spec in keys.items():
            values[table].setdefault(key, spec.default if not spec.sweep else (spec.default,))
        values[table].update({f"\0{k}": v for k, v in sub.items()})
    st = values["study"]
    modes = values["control"]["modes"]
    modes = tuple(modes) if isinstance(modes, tuple | list) else (modes,)
    if len(set(modes)) != len(modes):
        err.fail("control", "modes", "a mode is listed twice", list(modes))
    params = _params(err, values["control"], modes, sampled)
    dims = _dims(err, values["environment"].pop("\0dims"), values["environment"]["track"])
    operator = {k: values["operator"][k] for k in OPERATOR_KEYS}
    environment = {k: values["environment"][k] for k in ENVIRONMENT_KEYS}
    study = Study(
        source=source,
        name=st["name"],
        trials=st["trials"],
        seed=st["seed"],
        sampling=st["sampling"],
        samples=st["samples"],
        sample_seed=st["sample_seed"],
        operator=operator,
        environment=environment,
        dims=dims,
        modes=modes,
        params=params,
    )
    if sampled and not _has_range(study):
        err.fail("study", "sampling", "needs at least one {min, max} range to sample", study.sampling)
    for lat in _values(operator["latency_s"]):
        for per in _values(operator["period_s"]):
            if lat > 10 * per:
                err.fail("operator", "latency_s", f"more than 10 decision periods ({per:g} s)", lat)
    return study


def _axis(err: _Errors, table: str, key: str, spec: Key, value: Any, sampled: bool) -> Any:
    """The key's value checked: a scalar, or (sweepable keys) a list of them or a {min, max} range."""
    if not spec.sweep:
        if table == "control" and key == "modes":
            items = value if isinstance(value, list) else [value]
            if not items:
                err.fail(table, key, "expected at least one mode", value)
            for v in items:
                _scalar(err, table, key, spec, v, shown=value)
            return tuple(items)
        return _scalar(err, table, key, spec, value)
    if isinstance(value, list):
        if not value:
            err.fail(table, key, "expected at least one value", value)
        return tuple(_scalar(err, table, key, spec, v, shown=value) for v in value)
    if isinstance(value, dict):
        return _range(err, table, key, value, sampled, spec)
    return (_scalar(err, table, key, spec, value),)


def _range(err: _Errors, table: str, key: str, value: dict, sampled: bool, spec: Key | None = None) -> Range:
    if set(value) != {"min", "max"}:
        err.fail(table, key, "a range is {min = LOW, max = HIGH}", value)
    if spec is not None and spec.kind is not float:
        err.fail(table, key, "only number keys take a {min, max} range; list the values instead", value)
    lo, hi = value["min"], value["max"]
    for v in (lo, hi):
        if isinstance(v, bool) or not isinstance(v, int | float) or not math.isfinite(v):
            err.fail(table, key, "a range's min and max must be finite numbers", value)
        if spec is not None and spec.check is not None and (reason := spec.check(float(v))):
            err.fail(table, key, reason, value)
    if not lo < hi:
        err.fail(table, key, "a range needs min < max", value)
    if not sampled:
        err.fail(table, key, 'a range needs [study] sampling = "random" or "lhs" (grid takes lists)', value)
    return Range(float(lo), float(hi))


def _scalar(err: _Errors, table: str, key: str, spec: Key, value: Any, shown: Any = None) -> Any:
    shown = value if shown is None else shown
    if isinstance(value, str) and value in spec.words:
        return value
    if spec.kind is float:
        if isinstance(value, bool) or not isinstance(value, int | float):
            words = "".join(f' or "{w}"' for w in spec.words)
            err.fail(table, key, f"expected a number{words}", shown)
        value = float(value)
        if not math.isfinite(value):
            err.fail(table, key, "must be a finite number", shown)
    elif spec.kind is int:
        if isinstance(value, bool) or not isinstance(value, int):
            err.fail(table, key, "expected an integer", shown)
    elif not isinstance(value, str):
        err.fail(table, key, "expected a string", shown)
    if spec.choices is not None and value not in spec.choices:
        err.fail(table, key, f"expected one of {', '.join(spec.choices)}", shown)
    if spec.check is not None and (reason := spec.check(value)):
        err.fail(table, key, reason, shown)
    return value


def _flatten(table: Mapping[str, Any], prefix: str = "") -> dict[str, Any]:
    """Nested tables → dotted keys; a `{min, max}` table is a value (a range), not a table."""
    out: dict[str, Any] = {}
    for k, v in table.items():
        if isinstance(v, dict) and set(v) != {"min", "max"}:
            out.update(_flatten(v, f"{prefix}{k}."))
        else:
            out[f"{prefix}{k}"] = v
    return out


def _control_config(overrides: Mapping[str, Any], source: str) -> Any:
    """controllers.shared.ControlConfig with `overrides` (dotted keys of the config's [control] table)
    applied, checked by the config's own validators; UserError (naming `source`) on a bad one."""
    from gcs.app.config_model import validate

    nested: dict[str, Any] = {}
    for dotted, value in overrides.items():
        *parents, leaf = dotted.split(".")
        table = nested
        for p in parents:
            table = table.setdefault(p, {})
        table[leaf] = value
    return validate({"control": nested}, source).control


def _params(err: _Errors, control: dict[str, Any], modes: tuple[str, ...], sampled: bool) -> dict[str, dict[str, Axis]]:
    out: dict[str, dict[str, Axis]] = {}
    for mode in ALL_CONTROLS:
        table = control.get(f"\0{mode}")
        if table is None:
            continue
        name = f"control.{mode}"
        if not isinstance(table, dict):
            err.fail("control", mode, "expected a table of that mode's parameters", table)
        if mode not in modes:
            err.fail(name, None, f"parameters for a mode not in [control] modes ({', '.join(modes)})")
        axes: dict[str, Axis] = {}
        for key, value in _flatten(table).items():
            if isinstance(value, dict):
                axes[key] = _range(err, name, key, value, sampled)
                checks = [value["min"], value["max"]]
            elif isinstance(value, list):
                if not value:
                    err.fail(name, key, "expected at least one value", value)
                axes[key] = tuple(value)
                checks = list(value)
            else:
                axes[key] = (value,)
                checks = [value]
            for v in checks:
                try:
                    _control_config({key: v}, "")
                except UserError as exc:
                    reason = str(exc).split(": ", 2)[-1]
                    err.fail(name, key, reason, value)
        out[mode] = axes
    return out


def _dims(err: _Errors, given: Any, tracks: Axis) -> dict[str, dict[str, Any]]:
    import dataclasses

    from gcs.app.config_schema import LineDims, RunwayDims, SquareDims, rules_of

    if not isinstance(given, dict):
        err.fail("environment", "dims", "expected tables [environment.dims.TRACK]", given)
    classes = {"runway": RunwayDims, "line": LineDims, "square": SquareDims}
    out: dict[str, dict[str, Any]] = {}
    for track, dims in given.items():
        name = f"environment.dims.{track}"
        if track not in classes:
            err.fail(name, None, f"unknown track (known: {', '.join(STUDY_TRACKS)})")
        if not isinstance(dims, dict):
            err.fail("environment.dims", track, "expected a table of the track's dimensions", dims)
        if track not in _values(tracks):
            err.fail(name, None, "dimensions for a track the study does not fly")
        cls = classes[track]
        defaults = {f: getattr(cls(), f) for f in TRACK_DIMS[track]}
        for key, value in dims.items():
            if key not in defaults:
                err.fail(name, key, f"unknown key (known: {', '.join(defaults)})", has_value=False)
            default = defaults[key]
            rules = rules_of(cls, {f.name: f for f in dataclasses.fields(cls)}[key])
            spec = Key(
                type(default),
                default,
                "",
                sweep=False,
                choices=tuple(rules["choices"]) if "choices" in rules else None,
                check=_rule_check(rules),
            )
            defaults[key] = _scalar(err, name, key, spec, value)
        out[track] = defaults
    for track in _values(tracks):
        out.setdefault(track, {})
    return out


def _rule_check(rules: Mapping[str, Any]) -> Callable[[Any], str | None] | None:
    if "gt" in rules:
        return _at_least(rules["gt"], open_=True)
    if "ge" in rules:
        return _at_least(rules["ge"])
    return None


def _values(axis: Any) -> tuple[Any, ...]:
    return axis if isinstance(axis, tuple) else ()


def _has_range(study: Study) -> bool:
    axes = [*study.operator.values(), *study.environment.values()]
    axes += [a for p in study.params.values() for a in p.values()]
    return any(isinstance(a, Range) for a in axes)


# ------------------------------------------------------------------------------------------------ flights


@dataclass(frozen=True)
class PlannedFlight:
    flight_id: str
    arm: str  # the mode and its parameters, e.g. "shared[switching.threshold=0.8]"
    point: int  # which operator/environment point (grid cell × sample) of the study
    conditions: dict[str, Any]  # the columns that say what was flown (study order)
    spec: RunSpec


CONDITION_COLUMNS = (
    "arm",
    "control",
    "params",
    "trial",
    "seed",
    *OPERATOR_KEYS,
    *ENVIRONMENT_KEYS,
)


def confusion_matrix(pattern: str, accuracy: float) -> tuple[tuple[float, ...], ...] | None:
    """The decoder's confusion matrix (rows: intended, columns: decoded, DEFAULT_VOCABULARY's order) for a
    named pattern at this accuracy; None = uniform errors (the operator's own model)."""
    from gcs.core.types import DEFAULT_VOCABULARY, Intent

    if pattern == "uniform":
        return None
    vocab = list(DEFAULT_VOCABULARY)
    n = len(vocab)
    mirror = {
        Intent.LEFT: Intent.RIGHT,
        Intent.RIGHT: Intent.LEFT,
        Intent.UP: Intent.DOWN,
        Intent.DOWN: Intent.UP,
        Intent.FORWARD: Intent.HOVER,
        Intent.HOVER: Intent.FORWARD,
    }
    rows = []
    for i, intent in enumerate(vocab):
        row = [0.0] * n
        row[i] = accuracy
        target = mirror[intent] if pattern == "mirror" else Intent.HOVER
        if target == intent:  # rest: hover's own errors go anywhere
            for j in range(n):
                if j != i:
                    row[j] = (1.0 - accuracy) / (n - 1)
        else:
            row[vocab.index(target)] += 1.0 - accuracy
        rows.append(tuple(row))
    return tuple(rows)


def _points(axes: dict[str, Axis], study: Study, extra: dict[str, dict[str, Axis]]) -> list[tuple[dict, dict]]:
    """The study's points: every combination of the list axes × (sampled: `samples` draws over the ranges).
    Returns (global values, {mode: sampled parameter values}) per point; a mode's own list axes are crossed
    in `plan`."""
    lists = {k: a for k, a in axes.items() if isinstance(a, tuple)}
    ranges = [("", k, a) for k, a in axes.items() if isinstance(a, Range)]
    ranges += [(m, k, a) for m in study.modes for k, a in extra.get(m, {}).items() if isinstance(a, Range)]
    if ranges:
        unit = _sample(study, len(ranges))
        draws = [[(m, k, r.lo + float(u) * (r.hi - r.lo)) for (m, k, r), u in zip(ranges, row)] for row in unit]
    else:
        draws = [[]]
    out = []
    for combo in itertools.product(*lists.values()):
        base = dict(zip(lists, combo))
        for draw in draws:
            values = dict(base)
            per_mode: dict[str, dict[str, Any]] = {}
            for m, k, v in draw:
                if m:
                    per_mode.setdefault(m, {})[k] = v
                else:
                    values[k] = v
            out.append(({k: values[k] for k in axes}, per_mode))
    return out


def _sample(study: Study, d: int) -> Any:
    import numpy as np

    if study.sampling == "random":
        return np.random.default_rng(study.sample_seed).random((study.samples, d))
    from scipy.stats import qmc

    # scipy >= 1.15 names the generator `rng` (and deprecates `seed`); older releases only know `seed`
    kw = "rng" if "rng" in inspect.signature(qmc.LatinHypercube).parameters else "seed"
    return qmc.LatinHypercube(d=d, **{kw: np.random.default_rng(study.sample_seed)}).random(study.samples)


def flight_id(spec: RunSpec, params: Mapping[str, Any]) -> str:
    """A stable id for what a flight flies (the hash of its spec): the same flight gets the same id in any
    study, process or machine."""
    bci = spec.control in BCI_CONTROLS
    what = {
        "control": spec.control,
        "params": {k: params[k] for k in sorted(params)},
        "operator": [spec.accuracy, spec.period_s, spec.latency_s, spec.confusion] if bci else None,
        "track": [spec.track, {k: spec.track_dims[k] for k in sorted(spec.track_dims)}],
        "flight": [spec.speed_m_s, spec.laps, spec.altitude_m, spec.autopilot],
        "wind": [list(spec.wind_ned_m_s), spec.gust_m_s],
        "seed": spec.seed,
    }
    text = json.dumps(what, sort_keys=True, allow_nan=True, default=repr)
    return hashlib.sha256(text.encode()).hexdigest()[:16]


def plan(study: Study) -> list[PlannedFlight]:
    """Every flight of the study, in study order (trial, point, mode, parameters); each flight id once (a mode
    without a BCI flies once per environment point and seed, whatever the operator's values)."""
    from sitl_mock.dynamics import default_gust_m_s

    axes = {**study.operator, **study.environment}
    points = _points(axes, study, study.params)
    flights: list[PlannedFlight] = []
    seen: set[str] = set()
    controls: dict[tuple, Any] = {}
    for trial in range(study.trials):
        seed = study.seed + trial
        for point, (values, sampled) in enumerate(points):
            wind_m_s, to = values["wind_m_s"], math.radians(values["wind_to_deg"])
            n, e = (wind_m_s * math.cos(to), wind_m_s * math.sin(to)) if wind_m_s else (0.0, 0.0)
            wind = (0.0 if abs(n) < 1e-12 else round(n, 12), 0.0 if abs(e) < 1e-12 else round(e, 12), 0.0)
            gust = values["gust_m_s"]
            gust = default_gust_m_s(wind) if gust == "auto" else gust
            for mode in study.modes:
                mode_axes = study.params.get(mode, {})
                lists = {k: a for k, a in mode_axes.items() if isinstance(a, tuple)}
                for combo in itertools.product(*lists.values()):
                    params = {**dict(zip(lists, combo)), **sampled.get(mode, {})}
                    params = {k: params[k] for k in mode_axes}
                    bci = mode in BCI_CONTROLS
                    key = (mode, json.dumps(params, sort_keys=True))
                    if key not in controls:
                        controls[key] = _control_config(params, study.source) if params else None
                    spec = RunSpec(
                        control=mode,
                        accuracy=values["accuracy"] if bci else math.nan,
                        trial=trial,
                        seed=seed,
                        autopilot=values["autopilot"],
                        speed_m_s=values["speed_m_s"],
                        laps=values["laps"],
                        altitude_m=values["altitude_m"],
                        wind_ned_m_s=wind,
                        gust_m_s=gust,
                        period_s=values["period_s"] if bci else 1.0,
                        latency_s=values["latency_s"] if bci else 0.3,
                        track=values["track"],
                        keep_series=False,
                        track_dims=dict(study.dims.get(values["track"], {})),
                        control_config=controls[key],
                        confusion=confusion_matrix(values["confusion"], values["accuracy"]) if bci else None,
                    )
                    fid = flight_id(spec, params)
                    if fid in seen:
                        continue
                    seen.add(fid)
                    shown = ",".join(f"{k}={_fmt(v)}" for k, v in params.items())
                    arm = f"{mode}[{shown}]" if shown else mode
                    conditions = {
                        "arm": arm,
                        "control": mode,
                        "params": shown,
                        "trial": trial,
                        "seed": seed,
                        **{k: (values[k] if bci else None) for k in OPERATOR_KEYS},
                        **{k: values[k] for k in ENVIRONMENT_KEYS},
                    }
                    conditions["gust_m_s"] = gust
                    flights.append(PlannedFlight(fid, arm, point, conditions, spec))
    return flights


def _fmt(v: Any) -> str:
    return f"{v:.4g}" if isinstance(v, float) else str(v)
