"""`brainpilot experiment runway`: the paper's experiment on the bundled mock, every mode × accuracy × trial.

Owns: the run matrix, one in-process flight per run (mock + GCS on `gcs.core.clock.VirtualTimeLoop`, joined by an
in-memory MAVLink pipe, so a 4-minute lap takes seconds and is deterministic for its seed), progress and
completion tracking (a lap counts only when the *vehicle* has flown all of it), and the reports
(`gcs.app.report`). Runs are spread over worker processes (`--jobs`). Must not: contain control or protocol code.
"""

from __future__ import annotations

import argparse
import asyncio
import math
import os
import sys
import time
from collections.abc import Awaitable, Callable, Coroutine
from concurrent.futures import ProcessPoolExecutor
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, cast

from gcs.core.errors import UserError
from gcs.core.extras import require

ALL_CONTROLS = ("brain", "shared", "blend", "auto", "fixed", "autopilot")
DEFAULT_CONTROLS = "brain,shared,blend,auto,fixed,autopilot"
BCI_CONTROLS = ("brain", "shared", "blend")
COMPLETION_FRACTION = 0.98  # of laps × track length, flown by the vehicle itself
CORRIDOR_M = 15.0  # a lap flown further than this off the track does not count


@dataclass(frozen=True)
class RunSpec:
    control: str
    accuracy: float  # nan for modes without a BCI
    trial: int
    seed: int
    autopilot: str = "px4"
    speed_m_s: float = 3.0
    laps: int = 1
    altitude_m: float = 5.0
    wind_ned_m_s: tuple[float, float, float] = (0.0, 0.0, 0.0)
    gust_m_s: float = 0.0
    period_s: float = 1.0
    latency_s: float = 0.3
    track: str = "runway"
    rerun: Any = None  # a RerunSink mode (str or gcs.sinks.rerun.RerunMode) for this run, None = off
    tlog: str | None = None
    keep_series: bool = True
    extra: dict = field(default_factory=dict)
    # added for `brainpilot study` (defaults = what the experiment always flew)
    track_dims: dict = field(default_factory=dict)  # controllers.trajectory.make_track's dimensions of `track`
    control_config: Any = None  # controllers.shared.ControlConfig of the run, None = the defaults
    confusion: tuple[tuple[float, ...], ...] | None = None  # the decoder's confusion matrix (vocabulary order)


class _Progress:
    """Follows the vehicle along the track (the flight's `FlightFeed`): unwrapped progress, path and
    cross-track series and who had authority there (decimated).

    It projects the vehicle with its own previous progress as the hint, not the reference's: a vehicle that
    lags the reference by more than the track's search window (the brain-only runs near the end of the lap)
    would otherwise be measured against the wrong stretch. That is why its series is not the flight's
    `TrackingError` (projected near the reference, as the summary's RMS figures always were)."""

    def __init__(self, period_s: float = 0.5) -> None:
        self.period_s = period_s
        self.s_m: float | None = None
        self.max_s_m = 0.0
        self.max_abs_xt_m = 0.0
        self.path: list[tuple[float, float, float]] = []
        self.xt: list[tuple[float, float]] = []
        self.authority: list[tuple[float, str]] = []  # (α, holder) at each path point: the report's shading
        self.goal_m = math.inf
        self.done_t_s: float | None = None  # track time when the vehicle finished the last lap

    def finished(self) -> bool:
        return self.max_s_m >= self.goal_m

    async def run(self, feed: Any) -> None:
        from gcs.flight.topics import FlightPhase

        loop = asyncio.get_running_loop()
        track = feed.info.track
        self.goal_m = COMPLETION_FRACTION * feed.info.laps * track.length_m
        t0: float | None = None
        while True:
            await asyncio.sleep(self.period_s)
            if feed.phase.latest() is not FlightPhase.TRACK:
                continue
            st = feed.vehicle.latest()
            now = loop.time()
            t0 = now if t0 is None else t0
            pr = track.project(st.pos_ned_m, hint_s_m=self.s_m if self.s_m is not None else 0.0)
            if self.s_m is None or abs(pr.s_m - self.s_m) < 50.0:  # ignore a jump to the other straight
                self.s_m = pr.s_m
                self.max_s_m = max(self.max_s_m, pr.s_m)
            self.max_abs_xt_m = max(self.max_abs_xt_m, abs(pr.cross_track_m))
            if self.done_t_s is None and self.finished():
                self.done_t_s = now - t0
            self.path.append(tuple(round(v, 2) for v in st.pos_ned_m))
            self.xt.append((round(now - t0, 2), round(pr.cross_track_m, 3)))
            auth = feed.authority.latest()
            self.authority.append((round(auth.alpha, 3), str(auth.holder)) if auth is not None else (0.0, "assistant"))


async def fly_one(spec: RunSpec) -> dict[str, Any]:
    """One flight on the in-process mock; returns the run record (summary fields + experiment fields)."""
    from bci_adapters.sim import SimOperatorAdapter
    from bci_adapters.sim_operator import OperatorConfig
    from controllers.shared import ControlConfig
    from gcs.core.loopback import loopback_pair
    from gcs.flight.build import BciSpec, SharedControlSpec, build_flight
    from gcs.flight.flight import FlightConfig
    from gcs.flight.pipeline import SharedControl
    from gcs.flight.safety import SafetyConfig
    from sitl_mock.runner import MockVehicle

    gcs_end, vehicle_end = loopback_pair()
    safety = SafetyConfig()
    control = SharedControlSpec(spec.control, ControlConfig() if spec.control_config is None else spec.control_config)
    bci = None
    if spec.control in BCI_CONTROLS:
        operator = OperatorConfig(
            accuracy=spec.accuracy,
            period_s=spec.period_s,
            latency_s=spec.latency_s,
            seed=spec.seed * 7919 + 17,
            confusion=spec.confusion,
        )
        bci = BciSpec(adapter=lambda context: SimOperatorAdapter(operator, context))
    config = FlightConfig(
        connect=gcs_end,
        track=spec.track,
        track_dims=dict(spec.track_dims),
        altitude_m=spec.altitude_m,
        speed_m_s=spec.speed_m_s,
        laps=spec.laps,
        control=spec.control,
        safety=safety,
        tlog=spec.tlog,
        heartbeat_timeout_s=10.0,
        ready_timeout_s=60.0,
    )
    progress = _Progress()
    tasks = [_named(progress.run, "progress")]
    sink = None
    if spec.rerun:
        from gcs.sinks import rerun as viz

        sink = viz.RerunSink(spec.rerun)
        tasks.append(viz.flight_task(sink))
    async with MockVehicle(
        spec.autopilot, [vehicle_end], seed=spec.seed, wind=spec.wind_ned_m_s, gust=spec.gust_m_s, boot_to_armable_s=0.5
    ):
        flight = build_flight(config, control, bci=bci, tasks=tasks, end_condition=progress.finished)
        try:
            result = await flight.run()
        finally:
            if sink is not None:
                sink.close()
    adapter = flight.bci.adapter if flight.bci is not None else None
    track = flight.feed.info.track
    rec = result.summary()
    rec.update(cast(SharedControl, flight.control.controller).summary_fields())  # built from a SharedControlSpec
    total = spec.laps * track.length_m
    lap_ok = progress.max_s_m >= COMPLETION_FRACTION * total and progress.max_abs_xt_m <= CORRIDOR_M
    rec["flight_completed"] = rec["completed"]
    rec["completed"] = bool(rec["completed"] and lap_ok)
    rec["vehicle_progress_m"] = progress.max_s_m
    rec["lap_time_s"] = progress.done_t_s / spec.laps if progress.done_t_s is not None else None
    dur_min = (rec.get("duration_s") or 0.0) / 60.0
    rec["switches_per_min"] = rec["switches"] / dur_min if dur_min > 0 else 0.0
    rec["accuracy"] = spec.accuracy if spec.control in BCI_CONTROLS else None
    rec["trial"] = spec.trial
    rec["seed"] = spec.seed
    rec["wind_ned_m_s"] = list(spec.wind_ned_m_s)
    rec["gust_m_s"] = spec.gust_m_s
    if adapter is not None:
        rec["itr_bits_per_min"] = adapter.itr_bits_per_min
        rec["observed_accuracy"] = adapter.observed_accuracy
    else:
        rec["itr_bits_per_min"] = None
    if spec.keep_series:
        rec["path_ned_m"] = progress.path
        rec["cross_track_series"] = progress.xt
        rec["authority_series"] = progress.authority
        rec["reference_ned_m"] = [tuple(round(v, 2) for v in p) for p in track.sample(2.0)]
    return rec


def _named(fn: Callable[[Any], Awaitable[None]], name: str) -> Callable[[Any], Coroutine[Any, Any, None]]:
    async def task(feed: Any) -> None:
        await fn(feed)

    task.__name__ = name
    return task


def run_spec(spec: RunSpec) -> dict[str, Any]:
    """Run one spec on a fresh virtual-time loop (picklable entry point for worker processes)."""
    from gcs.core import clock

    wall = time.perf_counter()
    rec = clock.run(fly_one(spec), float("inf"))
    rec["wall_s"] = time.perf_counter() - wall
    return rec


def build_matrix(controls: list[str], accuracies: list[float], trials: int, seed: int, **kw: Any) -> list[RunSpec]:
    specs = []
    for trial in range(trials):
        for control in controls:
            accs = accuracies if control in BCI_CONTROLS else [math.nan]
            for acc in accs:
                specs.append(RunSpec(control=control, accuracy=acc, trial=trial, seed=seed + trial, **kw))
    return specs


def run_matrix(
    specs: list[RunSpec], jobs: int, on_done: Callable[[dict[str, Any]], object] | None = None
) -> list[dict[str, Any]]:
    if jobs <= 1 or len(specs) == 1:
        out = []
        for s in specs:
            out.append(run_spec(s))
            if on_done:
                on_done(out[-1])
        return out
    results: list[dict[str, Any] | None] = [None] * len(specs)
    with ProcessPoolExecutor(max_workers=jobs) as pool:
        futures = {pool.submit(run_spec, s): i for i, s in enumerate(specs)}
        from concurrent.futures import as_completed

        for fut in as_completed(futures):
            results[futures[fut]] = fut.result()
            if on_done:
                on_done(cast(dict[str, Any], results[futures[fut]]))  # the record just stored
    return [r for r in results if r is not None]


# ---- command line ---------------------------------------------------------------------------------------------


def _floats(flag: str, n: int | None = None) -> Callable[[str], list[float]]:
    def parse(text: str) -> list[float]:
        try:
            vals = [float(x) for x in text.split(",") if x.strip()]
        except ValueError:
            raise argparse.ArgumentTypeError(f"{flag}: expected comma-separated numbers, got {text!r}") from None
        if n is not None and len(vals) != n:
            raise argparse.ArgumentTypeError(f"{flag}: expected {n} numbers, got {text!r}")
        if not all(math.isfinite(v) for v in vals):
            raise argparse.ArgumentTypeError(f"{flag}: numbers must be finite, got {text!r}")
        return vals

    return parse


def _controls(text: str) -> list[str]:
    names = [c.strip() for c in text.split(",") if c.strip()]
    bad = [c for c in names if c not in ALL_CONTROLS]
    if bad or not names:
        raise argparse.ArgumentTypeError(
            f"--controls: unknown mode(s) {', '.join(bad) or text!r} (known: {', '.join(ALL_CONTROLS)})"
        )
    return names


def _positive_int(flag: str) -> Callable[[str], int]:
    def parse(text: str) -> int:
        try:
            v = int(text)
        except ValueError:
            raise argparse.ArgumentTypeError(f"{flag}: expected a whole number, got {text!r}") from None
        if v < 1:
            raise argparse.ArgumentTypeError(f"{flag}: must be >= 1, got {v}")
        return v

    return parse


def configure(parser: argparse.ArgumentParser) -> None:
    sub = parser.add_subparsers(dest="experiment", metavar="EXPERIMENT")
    sub.required = True
    p = sub.add_parser(
        "runway",
        help="the paper's runway track (200 m straights, 157 m arcs, 5 m altitude)",
        description="Fly the paper's runway on the bundled mock for every control mode, BCI accuracy "
        "and trial (in-process, virtual time), then write summary.json, results.md/.csv "
        "and plots to --out and print the table.",
    )
    p.add_argument(
        "--controls",
        type=_controls,
        default=_controls(DEFAULT_CONTROLS),
        help=f"comma-separated control modes (default {DEFAULT_CONTROLS}; 'fixed' = fixed-gain PID)",
    )
    p.add_argument(
        "--trials", type=_positive_int("--trials"), default=3, help="trials per mode and accuracy (default 3)"
    )
    p.add_argument("--seed", type=int, default=0, help="base seed; trial k uses seed+k (default 0)")
    p.add_argument(
        "--accuracy",
        type=_floats("--accuracy"),
        default=[0.8],
        help="BCI decoder accuracy, comma-separated for a sweep, e.g. 0.6,0.7,0.8,0.9,1.0 (default 0.8)",
    )
    p.add_argument(
        "--wind",
        type=_floats("--wind", 3),
        default=[0.0, 0.0, 0.0],
        metavar="N,E,D",
        help="steady wind, m/s NED (default 0,0,0)",
    )
    p.add_argument(
        "--gust",
        type=float,
        default=None,
        metavar="M_S",
        help="gust strength, RMS m/s per horizontal axis (default: 1/3 of the --wind speed, so 0 without wind)",
    )
    p.add_argument("--speed", type=float, default=3.0, help="cruise speed m/s (default 3)")
    p.add_argument("--laps", type=_positive_int("--laps"), default=1, help="laps per run (default 1)")
    p.add_argument("--autopilot", choices=("px4", "ardupilot"), default="px4", help="mock personality (default px4)")
    p.add_argument("--period", type=float, default=1.0, help="BCI decision period s (default 1.0)")
    p.add_argument("--latency", type=float, default=0.3, help="BCI decoder latency s (default 0.3)")
    p.add_argument(
        "--jobs",
        type=_positive_int("--jobs"),
        default=min(2, os.cpu_count() or 1),
        help="worker processes (default: up to 2)",
    )
    p.add_argument(
        "--config",
        type=Path,
        default=None,
        metavar="FILE",
        help="fly the [control] section of this brainpilot config file (e.g. `study tune`'s best.toml)",
    )
    p.add_argument("--out", type=Path, default=Path("experiment_out"), help="output directory (default experiment_out)")


def _check(args: argparse.Namespace) -> None:
    for acc in args.accuracy:
        if not 0.0 < acc <= 1.0:
            raise UserError(f"--accuracy: each value must be in (0, 1], got {acc:g}")
    if not 0.5 <= args.speed <= 8.0:
        raise UserError(f"--speed: must be between 0.5 and 8 m/s, got {args.speed:g}")
    if not args.period > 0 or not args.latency >= 0:
        raise UserError("--period must be > 0 and --latency >= 0")
    if args.gust is not None and not (math.isfinite(args.gust) and args.gust >= 0):
        raise UserError(f"--gust: must be >= 0, got {args.gust:g}")


def run(args: argparse.Namespace) -> int:
    from gcs.app.report import format_table, write_reports
    from gcs.sinks.status import StatusView

    _check(args)
    require("matplotlib", "experiment (the plots in --out)")  # before the first run, not after the last
    wind = tuple(args.wind)
    from sitl_mock.dynamics import default_gust_m_s

    gust = args.gust if args.gust is not None else default_gust_m_s(wind)  # the one rule, shared with `sim --gust`
    control_config = None
    if getattr(args, "config", None) is not None:
        from gcs.app.config import load_config

        control_config = load_config(args.config).control
    specs = build_matrix(
        args.controls,
        args.accuracy,
        args.trials,
        args.seed,
        autopilot=args.autopilot,
        speed_m_s=args.speed,
        laps=args.laps,
        wind_ned_m_s=wind,
        gust_m_s=gust,
        period_s=args.period,
        latency_s=args.latency,
        control_config=control_config,
    )
    wall = time.perf_counter()
    with StatusView(title="brainpilot experiment", show_panel=False) as view:
        bar = view.progress(len(specs), f"runway: {len(specs)} flights")
        runs = run_matrix(specs, args.jobs, on_done=lambda rec: bar.advance())
    notes = (
        f"{len(runs)} flights on the bundled mock ({args.autopilot} personality), {args.laps} lap(s) at "
        f"{args.speed:g} m/s, wind {wind} m/s, gusts {gust:.2f} m/s, BCI period {args.period:g} s, latency "
        f"{args.latency:g} s, seeds {args.seed}..{args.seed + args.trials - 1}. 'completed' = the vehicle flew "
        f">= {COMPLETION_FRACTION:.0%} of every lap within {CORRIDOR_M:g} m of the track and landed."
    )
    rows = write_reports(runs, args.out, notes=notes)
    print(format_table(rows))
    print(f"\n{len(runs)} flights in {time.perf_counter() - wall:.1f} s wall; results in {args.out}/")
    return 0 if all(r.get("flight_completed") for r in runs) else 1


if __name__ == "__main__":
    from gcs.app.cli import main

    sys.exit(main(["experiment", *sys.argv[1:]]))
