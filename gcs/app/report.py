"""Experiment reports: per-run records -> summary.json, results.md/.csv (mean ± sd per group) and plots.

Pure file output; knows nothing about flying. A run record is a dict with the `brainpilot fly` summary
fields plus `accuracy`, `trial`, `itr_bits_per_min`, and optionally `path_ned_m` / `cross_track_series` /
`authority_series` (lists used for plots, stripped from summary.json). Who had control (brain / assistant) is
shaded with `gcs.app.flight_report`'s helpers, the same as `fly --report`.
"""

from __future__ import annotations

import csv
import json
import math
from collections import defaultdict
from pathlib import Path
from typing import Any

# (field, column title, format)
METRICS: tuple[tuple[str, str, str], ...] = (
    ("completed", "completed", "{:.0%}"),
    ("rms_cross_track_m", "RMS cross-track [m]", "{:.3f}"),
    ("max_cross_track_m", "max cross-track [m]", "{:.2f}"),
    ("rms_altitude_error_m", "RMS alt err [m]", "{:.3f}"),
    ("lap_time_s", "lap time [s]", "{:.1f}"),
    ("bci_authority_fraction", "brain authority", "{:.2f}"),
    ("switches_per_min", "switches/min", "{:.2f}"),
    # the decoder model's nominal Wolpaw ITR (accuracy, classes, decision period), not measured from the flight
    ("itr_bits_per_min", "ITR (model) [bit/min]", "{:.1f}"),
)
SERIES_KEYS = ("path_ned_m", "cross_track_series", "reference_ned_m", "authority_series")
MAX_AUTHORITY_PANELS = 6
CONTROL_ORDER = ("brain", "shared", "blend", "auto", "fixed", "autopilot")


def _mean_sd(values: list[float]) -> tuple[float, float]:
    vals = [float(v) for v in values if v is not None and math.isfinite(float(v))]
    if not vals:
        return math.nan, math.nan
    m = sum(vals) / len(vals)
    sd = math.sqrt(sum((v - m) ** 2 for v in vals) / (len(vals) - 1)) if len(vals) > 1 else 0.0
    return m, sd


def _order_key(r: dict[str, Any]) -> tuple:
    """A run's place in the table's order (BCI modes by accuracy, then the rest), then its trial."""
    acc, control = r.get("accuracy"), r["control"]
    rank = CONTROL_ORDER.index(control) if control in CONTROL_ORDER else len(CONTROL_ORDER)
    return (acc is None, acc or 0.0, rank, control, r.get("trial", 0))


def group_rows(runs: list[dict[str, Any]]) -> list[dict[str, Any]]:
    """One row per (control, accuracy): n, and mean/sd of every metric."""
    groups: dict[tuple[str, float], list[dict]] = defaultdict(list)
    for r in runs:
        acc = r.get("accuracy")
        groups[(r["control"], math.nan if acc is None else float(acc))].append(r)
    rows = []

    def order(item):
        control, acc = item[0]
        rank = CONTROL_ORDER.index(control) if control in CONTROL_ORDER else len(CONTROL_ORDER)
        return (math.isnan(acc), acc if not math.isnan(acc) else 0.0, rank, control)

    for (control, acc), rs in sorted(groups.items(), key=order):
        row: dict[str, Any] = {"control": control, "accuracy": acc, "n": len(rs)}
        for key, _, _ in METRICS:
            m, sd = _mean_sd([float(r[key]) if r.get(key) is not None else math.nan for r in rs])
            row[key] = m
            row[key + "_sd"] = sd
        rows.append(row)
    return rows


def format_table(rows: list[dict[str, Any]]) -> str:
    """Markdown table, mean ± sd (the mean alone for n = 1: one run has no spread to show)."""
    head = ["control", "accuracy", "n"] + [title for _, title, _ in METRICS]
    lines = ["| " + " | ".join(head) + " |", "|" + "---|" * len(head)]
    for row in rows:
        cells = [row["control"], "—" if math.isnan(row["accuracy"]) else f"{row['accuracy']:.2f}", str(row["n"])]
        for key, _, fmt in METRICS:
            m, sd = row[key], row[key + "_sd"]
            if math.isnan(m):
                cells.append("—")
            elif key == "completed" or row["n"] == 1:
                cells.append(fmt.format(m))
            else:
                cells.append(f"{fmt.format(m)} ± {fmt.format(sd)}")
        lines.append("| " + " | ".join(cells) + " |")
    return "\n".join(lines)


def write_reports(
    runs: list[dict[str, Any]], out_dir: Path, title: str = "Runway experiment", notes: str = ""
) -> list[dict[str, Any]]:
    out_dir.mkdir(parents=True, exist_ok=True)
    records = [{k: v for k, v in r.items() if k not in SERIES_KEYS} for r in runs]
    (out_dir / "summary.json").write_text(json.dumps(records, indent=2, default=float) + "\n")
    rows = group_rows(runs)
    md = f"# {title}\n\n{notes}\n\n{format_table(rows)}\n" if notes else f"# {title}\n\n{format_table(rows)}\n"
    (out_dir / "results.md").write_text(md)
    with (out_dir / "results.csv").open("w", newline="") as f:
        fields = ["control", "accuracy", "n"] + [k for key, _, _ in METRICS for k in (key, key + "_sd")]
        w = csv.DictWriter(f, fieldnames=fields)
        w.writeheader()
        for row in rows:
            w.writerow({k: row[k] for k in fields})
    plot_runs(runs, out_dir)
    return rows


def plot_runs(runs: list[dict[str, Any]], out_dir: Path) -> list[Path]:
    """Top view of flown paths over the reference, and cross-track error over time, one colour per mode."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    written: list[Path] = []
    with_paths = [r for r in runs if r.get("path_ned_m")]
    if not with_paths:
        return written
    controls = sorted({r["control"] for r in with_paths})
    colours = dict(zip(controls, plt.rcParams["axes.prop_cycle"].by_key()["color"]))

    def lines_by_control(ax, lines, lw: float) -> None:
        """One line per run in its control's colour; each control labelled once (for the legend)."""
        seen = set()
        for c, xs, ys in lines:
            ax.plot(xs, ys, color=colours[c], lw=lw, alpha=0.7, label=None if c in seen else c)
            seen.add(c)

    def save(fig, name: str) -> None:
        path = out_dir / name
        fig.savefig(path, dpi=110, bbox_inches="tight")
        plt.close(fig)
        written.append(path)

    fig, ax = plt.subplots(figsize=(7, 8))
    ref = next((r["reference_ned_m"] for r in with_paths if r.get("reference_ned_m")), None)
    if ref:
        ax.plot([p[1] for p in ref], [p[0] for p in ref], "k--", lw=1, label="reference")
    paths = ((r["control"], [p[1] for p in r["path_ned_m"]], [p[0] for p in r["path_ned_m"]]) for r in with_paths)
    lines_by_control(ax, paths, lw=0.8)
    ax.set_xlabel("east [m]")
    ax.set_ylabel("north [m]")
    ax.set_aspect("equal")
    ax.legend(loc="best")
    ax.set_title("Flown paths (top view)")
    save(fig, "paths_top.png")
    fig, ax = plt.subplots(figsize=(9, 4))
    series = ((r["control"], r.get("cross_track_series") or []) for r in with_paths)
    lines_by_control(ax, ((c, [s[0] for s in ss], [s[1] for s in ss]) for c, ss in series if ss), lw=0.7)
    ax.set_xlabel("time [s]")
    ax.set_ylabel("cross-track error [m]")
    ax.legend(loc="best")
    ax.grid(alpha=0.3)
    save(fig, "cross_track.png")
    fig = plot_authority(with_paths)
    if fig is not None:
        save(fig, "authority.png")
    return written


def authority_runs(runs: list[dict[str, Any]]) -> list[dict[str, Any]]:
    """The runs whose control was shared with a BCI (an authority series with the brain in it), the first
    trial of each (control, accuracy), at most MAX_AUTHORITY_PANELS, in the table's order."""
    from gcs.app.flight_report import brain_in_command

    seen: set[tuple[Any, Any]] = set()
    out = []
    for r in sorted(runs, key=_order_key):
        series = r.get("authority_series") or []
        key = (r["control"], r.get("accuracy"))
        if key in seen or not r.get("path_ned_m") or not any(brain_in_command(h, a) for a, h in series):
            continue
        seen.add(key)
        out.append(r)
    return out[:MAX_AUTHORITY_PANELS]


def plot_authority(runs: list[dict[str, Any]]) -> Any:
    """Who had control along the path: per BCI run, the top view coloured by the brain's authority α over the
    reference, and its cross-track error over time with the brain's stretches shaded. None without such runs."""
    import matplotlib.pyplot as plt

    from gcs.app.flight_report import brain_in_command, path_by_authority, shade_brain

    panels = authority_runs(runs)
    if not panels:
        return None
    fig, axes = plt.subplots(2, len(panels), figsize=(4.2 * len(panels), 8.5), squeeze=False)
    sc = None
    for k, r in enumerate(panels):
        top, bottom = axes[0][k], axes[1][k]
        path, series = r["path_ned_m"], r["authority_series"]
        n = min(len(path), len(series))
        if r.get("reference_ned_m"):
            top.plot([p[1] for p in r["reference_ned_m"]], [p[0] for p in r["reference_ned_m"]], "k--", lw=0.8)
        sc = path_by_authority(top, [p[1] for p in path[:n]], [p[0] for p in path[:n]], [a for a, _ in series[:n]])
        acc = r.get("accuracy")
        top.set_title(f"{r['control']}" + (f" (accuracy {acc:.2f})" if acc is not None else ""))
        top.set_xlabel("east [m]")
        top.set_aspect("equal", adjustable="datalim")
        xt = r.get("cross_track_series") or []
        m = min(len(xt), len(series))
        ts = [x[0] for x in xt[:m]]
        shade_brain(bottom, ts, [brain_in_command(h, a) for a, h in series[:m]])
        bottom.plot(ts, [x[1] for x in xt[:m]], lw=0.7)
        bottom.set_xlabel("time [s] (shaded: the brain in command)")
        bottom.grid(alpha=0.3)
    axes[0][0].set_ylabel("north [m]")
    axes[1][0].set_ylabel("cross-track error [m]")
    if sc is not None:
        fig.colorbar(sc, ax=list(axes[0]), label="α (1 = brain)", shrink=0.8)
    fig.suptitle("Who had control along the path (blue: the assistant, red: the brain)")
    return fig
