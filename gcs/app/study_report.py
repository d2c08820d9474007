"""What a study's flights say: the summary table with 95 % confidence intervals, the paired tests between
modes on the same seeds, and the plots (error vs accuracy per mode, error vs brain authority).

Owns: `summarize` (per arm — a mode with its parameters — and per swept condition: flights, completed,
cross-track RMS and brain authority with Student-t 95 % intervals), `paired` (every two arms on the same
seed and conditions: the mean RMS difference with its interval, Wilcoxon's signed-rank test and the paired
t-test, scipy.stats), and `write_report` (summary.csv, paired.csv, summary.md and the two PNGs, matplotlib
Agg). A mode without a BCI is paired with every operator setting of the same seed and environment.
Must not: fly, or write the results file (gcs.app.study_store does).
"""

from __future__ import annotations

import csv
import math
import statistics
from collections.abc import Iterable, Sequence
from pathlib import Path
from typing import Any

from gcs.app.experiment import BCI_CONTROLS
from gcs.app.study_spec import ENVIRONMENT_KEYS, OPERATOR_KEYS

METRIC = "rms_cross_track_m"
AUTHORITY = "bci_authority_fraction"


def ci95(values: Sequence[float]) -> tuple[float, float, float]:
    """(mean, low, high) of the Student-t 95 % interval of the mean; the interval is nan for fewer than 2."""
    from scipy import stats

    vals = [v for v in values if v is not None and math.isfinite(v)]
    if not vals:
        return math.nan, math.nan, math.nan
    mean = statistics.fmean(vals)
    if len(vals) < 2:
        return mean, math.nan, math.nan
    half = float(stats.t.ppf(0.975, len(vals) - 1)) * statistics.stdev(vals) / math.sqrt(len(vals))
    return mean, mean - half, mean + half


def swept(rows: Iterable[dict[str, Any]]) -> list[str]:
    """The operator and environment columns that take more than one value in these rows."""
    rows = list(rows)
    return [c for c in (*OPERATOR_KEYS, *ENVIRONMENT_KEYS) if len({r[c] for r in rows if r[c] is not None}) > 1]


def _arms(rows: Iterable[dict[str, Any]]) -> list[str]:
    return list(dict.fromkeys(r["arm"] for r in rows))


def summarize(rows: list[dict[str, Any]]) -> list[dict[str, Any]]:
    """One row per arm (conditions "all") and, when the study sweeps something, per arm and condition."""
    cols = swept(rows)
    groups: dict[tuple, list[dict[str, Any]]] = {}
    for r in rows:
        groups.setdefault((r["arm"], "all"), []).append(r)
    for r in rows if cols else ():
        cond = ", ".join(f"{c}={_fmt(r[c])}" for c in cols if r[c] is not None)
        if cond:  # (a mode without a BCI in a study that sweeps only the operator: its "all" row says it)
            groups.setdefault((r["arm"], cond), []).append(r)
    out = []
    for (arm, cond), members in groups.items():
        rms = ci95([m[METRIC] for m in members])
        bci = members[0]["control"] in BCI_CONTROLS
        auth = ci95([m[AUTHORITY] for m in members]) if bci else (math.nan,) * 3
        out.append(
            {
                "arm": arm,
                "conditions": cond,
                "flights": len(members),
                "completed": sum(bool(m["completed"]) for m in members),
                "errors": sum(bool(m["error"]) for m in members),
                "rms_mean_m": rms[0],
                "rms_ci_low_m": rms[1],
                "rms_ci_high_m": rms[2],
                "authority_mean": auth[0],
                "authority_ci_low": auth[1],
                "authority_ci_high": auth[2],
            }
        )
    return out


def _pair_key(row: dict[str, Any], with_operator: bool) -> tuple:
    cols = (*OPERATOR_KEYS, *ENVIRONMENT_KEYS) if with_operator else ENVIRONMENT_KEYS
    return (row["seed"], *(row[c] for c in cols))


def paired(rows: list[dict[str, Any]]) -> list[dict[str, Any]]:
    """Every two arms compared on the flights they share (same seed and conditions): RMS of a − RMS of b."""
    from scipy import stats

    arms = _arms(rows)
    by_arm = {a: [r for r in rows if r["arm"] == a and r[METRIC] is not None] for a in arms}
    out = []
    for i, a in enumerate(arms):
        for b in arms[i + 1 :]:
            ra, rb = by_arm[a], by_arm[b]
            both = bool(ra and rb) and ra[0]["control"] in BCI_CONTROLS and rb[0]["control"] in BCI_CONTROLS
            index: dict[tuple, list[dict[str, Any]]] = {}
            for r in rb:
                index.setdefault(_pair_key(r, both), []).append(r)
            diffs = [x[METRIC] - y[METRIC] for x in ra for y in index.get(_pair_key(x, both), [])]
            mean, lo, hi = ci95(diffs)
            p_w = p_t = math.nan
            if len(diffs) >= 2 and any(d != 0.0 for d in diffs):
                p_w = float(stats.wilcoxon(diffs).pvalue)
                if statistics.stdev(diffs) > 0:
                    p_t = float(stats.ttest_1samp(diffs, 0.0).pvalue)
            out.append(
                {
                    "arm_a": a,
                    "arm_b": b,
                    "pairs": len(diffs),
                    "a_better": sum(d < 0 for d in diffs),
                    "mean_diff_m": mean,
                    "diff_ci_low_m": lo,
                    "diff_ci_high_m": hi,
                    "wilcoxon_p": p_w,
                    "paired_t_p": p_t,
                }
            )
    return out


def _fmt(v: Any) -> str:
    if isinstance(v, float):
        return "—" if math.isnan(v) else f"{v:.4g}"
    return str(v)


def _md_table(rows: list[dict[str, Any]], columns: Sequence[str]) -> str:
    lines = ["| " + " | ".join(columns) + " |", "|" + "---|" * len(columns)]
    lines += ["| " + " | ".join(_fmt(r[c]) for c in columns) + " |" for r in rows]
    return "\n".join(lines)


def _write_csv(rows: list[dict[str, Any]], path: Path) -> None:
    with open(path, "w", newline="", encoding="utf-8") as f:
        if not rows:
            return
        w = csv.DictWriter(f, fieldnames=list(rows[0]), lineterminator="\n")
        w.writeheader()
        w.writerows({k: (repr(v) if isinstance(v, float) else v) for k, v in r.items()} for r in rows)


def format_summary(summary: list[dict[str, Any]]) -> str:
    """The per-arm rows (conditions "all") as a plain table for the terminal."""
    rows = [r for r in summary if r["conditions"] == "all"]
    width = max([len(r["arm"]) for r in rows] + [3])
    head = f"{'arm':<{width}}  flights  done  RMS m [95% CI]           brain authority [95% CI]"
    lines = [head, "-" * len(head)]
    for r in rows:
        rms = f"{r['rms_mean_m']:.3f} [{r['rms_ci_low_m']:.3f}, {r['rms_ci_high_m']:.3f}]"
        auth = (
            ""
            if math.isnan(r["authority_mean"])
            else f"{r['authority_mean']:.2f} [{r['authority_ci_low']:.2f}, {r['authority_ci_high']:.2f}]"
        )
        lines.append(f"{r['arm']:<{width}}  {r['flights']:>7}  {r['completed']:>4}  {rms:<24} {auth}")
    return "\n".join(lines)


def write_report(rows: list[dict[str, Any]], out: Path, title: str, notes: str) -> list[dict[str, Any]]:
    """summary.csv, paired.csv, summary.md, error_vs_accuracy.png, error_vs_authority.png; returns the summary."""
    summary = summarize(rows)
    pairs = paired(rows)
    _write_csv(summary, out / "summary.csv")
    _write_csv(pairs, out / "paired.csv")
    md = [
        f"# {title}",
        "",
        notes,
        "",
        "## Cross-track RMS and brain authority (means with Student-t 95 % intervals)",
        "",
        _md_table(summary, list(summary[0]) if summary else ["arm"]),
        "",
        "## Paired comparisons (same seed and conditions; difference = a − b, negative: a flies closer)",
        "",
        _md_table(pairs, list(pairs[0]) if pairs else ["arm_a"]),
        "",
        "![error vs accuracy](error_vs_accuracy.png)",
        "![error vs authority](error_vs_authority.png)",
        "",
    ]
    (out / "summary.md").write_text("\n".join(md), encoding="utf-8")
    plot(rows, out)
    return summary


def _bins(values: list[float]) -> dict[float, float]:
    """value -> its group's x: the distinct values when there are few, else the centres of 8 equal bins."""
    distinct = sorted(set(values))
    if len(distinct) <= 8:
        return {v: v for v in distinct}
    lo, hi = distinct[0], distinct[-1]
    w = (hi - lo) / 8
    return {v: lo + w * (min(int((v - lo) / w), 7) + 0.5) for v in distinct}


def plot(rows: list[dict[str, Any]], out: Path) -> list[Path]:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    paths = []
    ok = [r for r in rows if r[METRIC] is not None]
    bci = [r for r in ok if r["control"] in BCI_CONTROLS]
    fig, ax = plt.subplots(figsize=(7, 4.5))
    xs = _bins([r["accuracy"] for r in bci]) if bci else {}
    colors = plt.rcParams["axes.prop_cycle"].by_key()["color"]
    for k, arm in enumerate(_arms(ok)):
        members = [r for r in ok if r["arm"] == arm]
        color = colors[k % len(colors)]
        if members[0]["control"] not in BCI_CONTROLS:
            mean = statistics.fmean(m[METRIC] for m in members)
            ax.axhline(mean, ls="--", lw=1.2, color=color, label=f"{arm} (no BCI)")
            continue
        groups: dict[float, list[float]] = {}
        for m in members:
            groups.setdefault(xs[m["accuracy"]], []).append(m[METRIC])
        x = sorted(groups)
        stats_ = [ci95(groups[v]) for v in x]
        mid = [s[0] for s in stats_]
        err = [
            [0.0 if math.isnan(s[1]) else s[0] - s[1] for s in stats_],
            [0.0 if math.isnan(s[2]) else s[2] - s[0] for s in stats_],
        ]
        ax.errorbar(x, mid, yerr=err, marker="o", capsize=3, color=color, label=arm)
    ax.set_xlabel("decoder accuracy")
    ax.set_ylabel("cross-track RMS (m)")
    ax.set_title("error vs accuracy (mean, 95 % CI)")
    ax.grid(alpha=0.3)
    if ok:
        ax.legend(fontsize=8)
    paths.append(_save(fig, out / "error_vs_accuracy.png", plt))

    fig, ax = plt.subplots(figsize=(7, 4.5))
    for k, arm in enumerate(_arms(ok)):
        members = [r for r in bci if r["arm"] == arm and r[AUTHORITY] is not None]
        if not members:
            continue
        color = colors[k % len(colors)]
        ax.scatter([m[AUTHORITY] for m in members], [m[METRIC] for m in members], s=10, alpha=0.35, color=color)
        ax.scatter(
            [statistics.fmean(m[AUTHORITY] for m in members)],
            [statistics.fmean(m[METRIC] for m in members)],
            s=80,
            marker="D",
            edgecolor="black",
            color=color,
            label=arm,
        )
    ax.set_xlabel("brain authority (fraction of the flight)")
    ax.set_ylabel("cross-track RMS (m)")
    ax.set_title("error vs brain authority (flights; diamonds: means)")
    ax.grid(alpha=0.3)
    if bci:
        ax.legend(fontsize=8)
    paths.append(_save(fig, out / "error_vs_authority.png", plt))
    return paths


def _save(fig: Any, path: Path, plt: Any) -> Path:
    fig.savefig(path, dpi=110, bbox_inches="tight")
    plt.close(fig)
    return path
