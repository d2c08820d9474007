"""`brainpilot demo`: the embedded default — a shared-control runway flight on the bundled mock.

Owns only the demo's choices: the in-process mock (PX4 personality) and GCS joined by an in-memory MAVLink
pipe, the simulated BCI operator (accuracy 0.8, one decision per second, 0.3 s latency), a Rerun recording
(`demo.rrd`; a viewer is spawned when a display exists), and a metrics table comparing the shared flight
with brain-only and assistant-only flights of the same seed. Sped up (virtual time) by default; `--realtime`
runs the shared flight at 1x to watch it live. Everything it starts ends with it. Flying lives in
`gcs.app.experiment.fly_one`; this module only chooses.
"""

from __future__ import annotations

import argparse
import math
import time
from dataclasses import replace
from pathlib import Path

from gcs.core.errors import UserError
from gcs.core.extras import require


def configure(parser: argparse.ArgumentParser) -> None:
    parser.add_argument(
        "--realtime", action="store_true", help="fly the shared-control lap at 1x (about 4 minutes) instead of sped up"
    )
    parser.add_argument(
        "--rerun",
        metavar="MODE",
        default=None,
        help="spawn|connect[=URL]|save=FILE|off (default: save=demo.rrd, plus spawn with a display)",
    )
    parser.add_argument("--accuracy", type=float, default=0.8, help="simulated BCI accuracy (default 0.8)")
    parser.add_argument("--seed", type=int, default=0, help="seed of the vehicle, wind and operator (default 0)")
    parser.add_argument(
        "--no-compare",
        action="store_true",
        help="fly only the shared-control lap (skip the brain-only and auto comparison)",
    )
    parser.add_argument(
        "--out",
        type=Path,
        default=Path("demo_out"),
        help="directory for summary.json, results.md/.csv and plots (default demo_out)",
    )


def run(args: argparse.Namespace) -> int:
    from gcs.app.experiment import RunSpec, fly_one, run_matrix
    from gcs.app.report import format_table, write_reports
    from gcs.core import clock
    from gcs.sinks import rerun as viz

    if not 0.0 < args.accuracy <= 1.0:
        raise UserError(f"--accuracy: must be in (0, 1], got {args.accuracy:g}")
    mode = viz.demo_mode("demo.rrd") if args.rerun is None else viz.parse_rerun_mode(args.rerun)
    # before the first flight: the recording and the plots need their packages (core dependencies; a broken
    # install still gets one line naming what to install, never a traceback after three flights)
    if mode.enabled:
        require("rerun", f"brainpilot demo --rerun {mode}")
    require("matplotlib", "brainpilot demo (the plots in --out)")
    shared = RunSpec(
        control="shared", accuracy=args.accuracy, trial=0, seed=args.seed, rerun=mode if mode.enabled else None
    )
    others = (
        []
        if args.no_compare
        else [
            replace(shared, control=c, rerun=None, accuracy=args.accuracy if c == "brain" else math.nan)
            for c in ("brain", "auto")
        ]
    )
    print(
        f"brainpilot demo: runway lap (200 m straights, 157 m arcs, 5 m) in shared control, simulated BCI at "
        f"{args.accuracy:.0%} accuracy"
        + ("" if args.no_compare else "; brain-only and auto flights for comparison")
        + (", at 1x" if args.realtime else ", sped up"),
        flush=True,
    )
    wall = time.perf_counter()
    runs = []
    if args.realtime:
        runs.append(clock.run(fly_one(shared), 1.0))
        runs += run_matrix(others, jobs=2)
    else:
        runs = run_matrix([shared, *others], jobs=2)
    rows = write_reports(
        runs, args.out, title="brainpilot demo", notes=f"Seed {args.seed}, mock PX4 personality, no wind."
    )
    print()
    print(format_table(rows))
    print()
    if mode.save_path:
        print(f"Rerun recording: {mode.save_path}   (open it with: rerun {mode.save_path})")
    if mode.spawn:
        print("Rerun viewer spawned.")
    print(f"Reports and plots: {args.out}/   ({time.perf_counter() - wall:.1f} s wall)")
    ok = all(r.get("flight_completed") for r in runs)
    return 0 if ok else 1
