"""The soak's report: one JSON file with every seed's record and the totals, and a plot over time.

Owns: `summarize(records)` (violations per invariant, faults scheduled and occurred per kind summed over the
seeds, the failing seeds with the one command that reproduces each, wall time per simulated minute),
`write(records, out)` (soak.json, soak.png: RSS, the loop's timers, the deepest queue and the cross-track
error over each long flight) and `format_summary`. Must not: fly or judge a flight.
"""

from __future__ import annotations

import json
import math
from collections import Counter
from pathlib import Path
from typing import Any

from tests.soak.faults import FaultKind

#: what shows that each fault type occurred (counts in a seed's "occurred")
EVIDENCE = {
    FaultKind.LOSS: "loss_frames",
    FaultKind.LATENCY: "latency",
    FaultKind.JITTER: "jitter",
    FaultKind.REORDER: "reorder_frames",
    FaultKind.DUPLICATE: "duplicate_frames",
    FaultKind.LOSS_BURST: "loss_burst_frames",
    FaultKind.OUTAGE: "outage_detected",
    FaultKind.GUST: "gust",
    FaultKind.WEAK_MOTOR: "weak_motor",
    FaultKind.BCI_DROPOUT: "bci_swallowed",
    FaultKind.BCI_GARBAGE: "bci_garbage",
    FaultKind.REBOOT: "reboot_detected",
    FaultKind.TAKEOVER: "takeover",
}


def summarize(records: list[dict[str, Any]]) -> dict[str, Any]:
    checks: Counter[str] = Counter()
    violations: Counter[str] = Counter()
    scheduled: Counter[str] = Counter()
    occurred: Counter[str] = Counter()
    for r in records:
        checks.update(r["checks"])
        violations.update(r["violations"])
        scheduled.update(r["scheduled"])
        occurred.update(r["occurred"])
    failing = [r for r in records if any(r["violations"].values())]
    sim_min = sum(r["minutes"] for r in records)
    wall = sum(r["wall_s"] for r in records)
    return {
        "seeds": [r["seed"] for r in records],
        "minutes_per_seed": sorted({r["minutes"] for r in records}),
        "checks": dict(checks),
        "violations": dict(violations),
        "total_violations": sum(violations.values()),
        "faults_scheduled": dict(scheduled),
        "faults_occurred": {k.value: occurred[v] for k, v in EVIDENCE.items()},
        "fault_evidence": {k.value: v for k, v in EVIDENCE.items()},
        "faults_missing": [k.value for k, v in EVIDENCE.items() if occurred[v] == 0],
        "occurred_detail": dict(occurred),
        "failing_seeds": [{"seed": r["seed"], "reproduce": r["reproduce"], "examples": r["examples"]} for r in failing],
        "wall_s": round(wall, 1),
        "wall_s_per_simulated_minute": round(wall / sim_min, 2) if sim_min else None,
    }


def format_summary(summary: dict[str, Any]) -> str:
    lines = [
        f"chaos soak: {len(summary['seeds'])} seed(s) x {', '.join(f'{m:g}' for m in summary['minutes_per_seed'])}"
        f" min, {summary['wall_s']:.0f} s wall ({summary['wall_s_per_simulated_minute']} s per simulated minute)",
        "invariant          checks  violations",
    ]
    for name, n in summary["checks"].items():
        lines.append(f"  {name:<16} {n:>8}  {summary['violations'].get(name, 0):>10}")
    lines.append("fault              scheduled  occurred (evidence)")
    for kind, n in summary["faults_occurred"].items():
        sched = summary["faults_scheduled"].get(kind, 0)
        lines.append(f"  {kind:<16} {sched:>9}  {n:>8} ({summary['fault_evidence'][kind]})")
    if summary["faults_missing"]:
        lines.append(f"faults that never occurred: {', '.join(summary['faults_missing'])}")
    for f in summary["failing_seeds"]:
        lines.append(f"FAILED seed {f['seed']}: {'; '.join(f['examples'][:3])}\n  reproduce: {f['reproduce']}")
    lines.append("PASS" if summary["total_violations"] == 0 and not summary["faults_missing"] else "FAIL")
    return "\n".join(lines)


def write(records: list[dict[str, Any]], out: Path, plot: bool = True) -> dict[str, Any]:
    """soak.json (the summary and every seed's record) and soak.png in `out`; returns the summary."""
    out.mkdir(parents=True, exist_ok=True)
    summary = summarize(records)
    (out / "soak.json").write_text(json.dumps({"summary": summary, "seeds": records}, indent=1, default=_nan))
    if plot:
        _plot(records, out / "soak.png")
    return summary


def _nan(value: object) -> object:
    return None if isinstance(value, float) and math.isnan(value) else str(value)


def _plot(records: list[dict[str, Any]], path: Path) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, axes = plt.subplots(4, 1, figsize=(10, 11), sharex=True)
    for r in records:
        s = r["series"]
        if not s:
            continue
        t = [p["t_s"] / 60.0 for p in s]
        label = f"seed {r['seed']}"
        axes[0].plot(t, [p["rss_mb"] for p in s], lw=0.8, label=label)
        axes[1].plot(t, [p["timers"] for p in s], lw=0.8)
        axes[2].plot(t, [max(p["topic_depth_max"], p["bci_depth"]) for p in s], lw=0.8)
        axes[3].plot(t, [p["cross_track_m"] for p in s], lw=0.6)
    axes[0].set_ylabel("RSS (MB)")
    axes[1].set_ylabel("loop timers\n(incl. frames in flight)")
    axes[2].set_ylabel("deepest queue\n(topics, BCI)")
    axes[3].set_ylabel("cross-track (m)")
    axes[3].set_xlabel("minutes on the track (long flight)")
    if len(records) <= 10:
        axes[0].legend(fontsize=7, ncol=5)
    n = sum(summarize(records)["violations"].values())
    fig.suptitle(f"chaos soak: {len(records)} seed(s), {n} invariant violation(s)")
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)
