"""`brainpilot fly --report DIR`: the figures a paper needs for one flight, and a markdown summary.

Owns: `FlightRecorder` (an observer task of the flight: the track, tracking errors, authority and BCI hygiene
entries, as they were published) and `write_report(recorder, summary, dir)`, which writes
- `path.png`: top view of the flown path over the reference, shaded by who had authority (brain / assistant;
  a blend by α);
- `errors.png`: cross-track and altitude error over time, the brain's stretches shaded;
- `authority.png`: α and the arbiter's flight-status score over time, with the switching threshold's
  hand-overs marked;
- `bci.png`: the BCI commands as a raster by class (accepted filled, gated / dropped / stale hollow);
- `report.md`: the summary's figures, the ITR (`nominal` from the simulated decoder's model when the BCI is
  `sim:`; brainpilot cannot measure one without the operator's intended classes), and the figures;
- `series.csv`: the per-step series the figures are drawn from.
The shading (`brain_in_command`, `authority_spans`, `shade_brain`, `path_by_authority`) is the one copy: the
experiment's report (`gcs.app.report`) draws its runs with it too.
Must not: fly, or import matplotlib before `write_report` (the flight runs without it).
"""

from __future__ import annotations

import asyncio
import csv
import math
from collections.abc import Callable, Coroutine
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from gcs.core.errors import UserError
from gcs.core.extras import require


@dataclass
class FlightRecorder:
    """Collects what the report draws, from a flight's `FlightFeed` (use `task` in `build_flight(tasks=...)`)."""

    rows: list[tuple[float, float, float, float, float, float, float, float, float, str]] = field(
        default_factory=list
    )  # t, north, east, ref_north, ref_east, cross_track, altitude_error, alpha, score, holder
    bci: list[tuple[float, str, str, str]] = field(default_factory=list)  # t, action, reason, intent
    handovers: list[tuple[float, str]] = field(default_factory=list)  # t, new holder
    track: Any = None
    t0: float | None = None

    def task(self) -> Callable[[Any], Coroutine[Any, Any, None]]:
        async def flight_report(feed: Any) -> None:
            self.track = feed.info.track

            async def steps() -> None:
                async for err in feed.tracking.subscribe(maxsize=100_000):
                    st, ref, step = feed.vehicle.latest(), feed.reference.latest(), feed.control.latest()
                    auth = step.authority if step is not None else None
                    if st is None or ref is None:
                        continue
                    self.t0 = err.t_s if self.t0 is None else self.t0
                    self.rows.append(
                        (
                            err.t_s,
                            st.pos_ned_m[0],
                            st.pos_ned_m[1],
                            ref.pos_ned_m[0],
                            ref.pos_ned_m[1],
                            err.cross_track_m,
                            err.altitude_error_m,
                            auth.alpha if auth is not None else 0.0,
                            auth.score if auth is not None else math.nan,
                            str(auth.holder) if auth is not None else "assistant",
                        )
                    )

            async def authority() -> None:
                async for a in feed.authority.subscribe(maxsize=100_000):
                    if a.extra.get("switched"):
                        self.handovers.append((a.t_s, str(a.holder)))

            def on_bci(e: Any) -> None:
                self.bci.append((e.t_s, e.action, e.reason, e.intent or e.label))

            async with asyncio.TaskGroup() as tg:
                tg.create_task(steps())
                tg.create_task(authority())
                tg.create_task(feed.bci.subscribe(maxsize=100_000).forward(on_bci))

        return flight_report


def check_report_dir(path: str) -> Path:
    """`--report DIR`: created now (UserError naming it if it cannot be), so a flight never ends unable to write."""
    p = Path(path)
    try:
        p.mkdir(parents=True, exist_ok=True)
        probe = p / ".write-test"
        probe.write_text("")
        probe.unlink()
    except OSError as exc:
        raise UserError(f"--report {path}: cannot write there ({exc.strerror or exc})") from None
    require("matplotlib", "--report")
    return p


def nominal_itr(bci_spec: str | None) -> tuple[float | None, str]:
    """(bits/min, how it was obtained) for the flight's BCI: the simulated decoder's model, or None."""
    if not bci_spec or not bci_spec.startswith("sim"):
        return None, "not available: brainpilot does not know the operator's intended classes"
    from bci_adapters.registry import open_adapter

    try:
        adapter = open_adapter(bci_spec)
    except UserError:
        return None, "not available"
    return float(adapter.itr_bits_per_min), "nominal (the simulated decoder's accuracy and decision period)"


def brain_in_command(holder: str, alpha: float) -> bool:
    """Who had control, for the shading: the brain when it holds authority, or in a blend weighted to it."""
    return holder == "brain" or (holder == "blend" and alpha >= 0.5)


def authority_spans(ts: list[float], flags: list[bool]) -> list[tuple[float, float]]:
    """Contiguous stretches of time where `flags` holds."""
    out, start = [], None
    for t, f in zip(ts, flags, strict=True):
        if f and start is None:
            start = t
        elif not f and start is not None:
            out.append((start, t))
            start = None
    if start is not None and ts:
        out.append((start, ts[-1]))
    return out


def path_by_authority(ax: Any, east: list[float], north: list[float], alpha: list[float], s: float = 4) -> Any:
    """The flown path on `ax` (top view), each point coloured by the brain's authority α (blue: the
    assistant, red: the brain). Returns the scatter (for a colour bar)."""
    return ax.scatter(
        east, north, c=alpha, cmap="coolwarm", vmin=0.0, vmax=1.0, s=s, label="flown (colour: brain authority α)"
    )


def shade_brain(ax: Any, ts: list[float], brain: list[bool]) -> int:
    """Shade on a time axis the stretches where the brain had control; returns how many."""
    spans = authority_spans(ts, brain)
    for s0, s1 in spans:
        ax.axvspan(s0, s1, color="tab:red", alpha=0.12, lw=0)
    return len(spans)


def write_report(
    rec: FlightRecorder, summary: dict[str, Any], out_dir: Path, bci_spec: str | None = None
) -> list[Path]:
    """The figures, `series.csv` and `report.md` in `out_dir`; returns what was written."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    out_dir.mkdir(parents=True, exist_ok=True)
    written: list[Path] = []
    t0 = rec.t0 or 0.0
    ts = [r[0] - t0 for r in rec.rows]
    brain = [brain_in_command(r[9], r[7]) for r in rec.rows]

    def save(fig: Any, name: str) -> None:
        path = out_dir / name
        fig.savefig(path, dpi=110, bbox_inches="tight")
        plt.close(fig)
        written.append(path)

    # top view: the path over the reference, coloured by authority
    fig, ax = plt.subplots(figsize=(7, 7))
    ax.plot([r[4] for r in rec.rows], [r[3] for r in rec.rows], "k--", lw=1, label="reference")
    if rec.rows:
        sc = path_by_authority(ax, [r[2] for r in rec.rows], [r[1] for r in rec.rows], [r[7] for r in rec.rows])
        fig.colorbar(sc, ax=ax, label="α (1 = brain)")
    ax.set_xlabel("east [m]")
    ax.set_ylabel("north [m]")
    ax.set_aspect("equal", adjustable="datalim")
    ax.legend(loc="best")
    ax.set_title("Flown path over the reference (top view)")
    save(fig, "path.png")

    # errors over time, the brain's stretches shaded
    fig, (a1, a2) = plt.subplots(2, 1, figsize=(9, 5), sharex=True)
    for a in (a1, a2):
        shade_brain(a, ts, brain)
    a1.plot(ts, [r[5] for r in rec.rows], lw=0.8)
    a1.set_ylabel("cross-track [m]")
    a2.plot(ts, [r[6] for r in rec.rows], lw=0.8, color="tab:green")
    a2.set_ylabel("altitude error [m]")
    a2.set_xlabel("track time [s] (shaded: the brain in command)")
    a1.set_title("Tracking error")
    save(fig, "errors.png")

    # authority and the flight-status score
    fig, ax = plt.subplots(figsize=(9, 3.5))
    ax.plot(ts, [r[7] for r in rec.rows], lw=1, label="α (brain authority)")
    ax.plot(ts, [r[8] for r in rec.rows], lw=0.8, label="flight-status score")
    for t, holder in rec.handovers:
        ax.axvline(t - t0, color="tab:red" if holder == "brain" else "tab:blue", lw=0.6, alpha=0.6)
    ax.set_xlabel("track time [s] (lines: hand-overs, red to the brain, blue to the assistant)")
    ax.legend(loc="best")
    ax.set_title("Authority")
    save(fig, "authority.png")

    # BCI raster by class
    fig, ax = plt.subplots(figsize=(9, 3.5))
    classes = sorted({c for _, _, _, c in rec.bci if c})
    rows_y = {c: i for i, c in enumerate(classes)}
    for action, style in (
        ("accepted", dict(marker="o", color="tab:green", label="accepted")),
        ("gated", dict(marker="o", mfc="none", color="tab:orange", label="gated")),
        ("dropped", dict(marker="x", color="tab:red", label="dropped")),
        ("stale", dict(marker="x", color="tab:gray", label="stale")),
    ):
        pts = [(t - t0, rows_y[c]) for t, a, _, c in rec.bci if a == action and c in rows_y]
        if pts:
            ax.plot([p[0] for p in pts], [p[1] for p in pts], ls="none", ms=5, **style)  # type: ignore[arg-type]
    ax.set_yticks(range(len(classes)), classes)
    ax.set_xlabel("track time [s]")
    if classes:
        ax.legend(loc="best")
    ax.set_title("BCI commands by class")
    save(fig, "bci.png")

    series = out_dir / "series.csv"
    with series.open("w", newline="") as f:
        w = csv.writer(f)
        w.writerow(
            [
                "t_s",
                "north_m",
                "east_m",
                "ref_north_m",
                "ref_east_m",
                "cross_track_m",
                "altitude_error_m",
                "alpha",
                "score",
                "holder",
            ]
        )
        for r in rec.rows:
            w.writerow([f"{r[0] - t0:.3f}", *(f"{v:.4f}" for v in r[1:9]), r[9]])
    written.append(series)

    itr, how = nominal_itr(bci_spec)
    counts: dict[str, int] = {}
    for _, action, _, _ in rec.bci:
        counts[action] = counts.get(action, 0) + 1

    def fmt(v: Any, spec: str = "{:.3f}") -> str:
        return "—" if v is None or (isinstance(v, float) and not math.isfinite(v)) else spec.format(v)

    lines = [
        f"# Flight report: {summary.get('track', '')} · {summary.get('control', '')}",
        "",
        f"- exit: {summary.get('exit_reason', '')} (completed: {summary.get('completed')})",
        f"- duration {fmt(summary.get('duration_s'), '{:.1f}')} s, laps {summary.get('laps')}",
        "",
        "| figure | value |",
        "|---|---|",
        f"| RMS cross-track [m] | {fmt(summary.get('rms_cross_track_m'))} |",
        f"| max cross-track [m] | {fmt(summary.get('max_cross_track_m'), '{:.2f}')} |",
        f"| RMS altitude error [m] | {fmt(summary.get('rms_altitude_error_m'))} |",
        f"| brain authority | {fmt(summary.get('bci_authority_fraction'), '{:.0%}')} |",
        f"| hand-overs (switches) | {summary.get('switches', 0)} |",
        f"| BCI commands received | {summary.get('bci_commands_received', 0)} |",
        f"| BCI commands accepted / gated / dropped / stale | {counts.get('accepted', 0)} / {counts.get('gated', 0)}"
        f" / {counts.get('dropped', 0)} / {counts.get('stale', 0)} |",
        f"| ITR [bit/min] | {fmt(itr, '{:.1f}')} ({how}) |",
        f"| landing | {summary.get('landing', '')} |",
        "",
        "![path](path.png)",
        "![errors](errors.png)",
        "![authority](authority.png)",
        "![bci](bci.png)",
        "",
        "`series.csv` holds the per-step series the figures are drawn from.",
    ]
    md = out_dir / "report.md"
    md.write_text("\n".join(lines) + "\n")
    written.append(md)
    return written
