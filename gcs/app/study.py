"""`brainpilot study run STUDY.toml --out DIR`: simulation studies from a file, resumable, on local worker
processes or a Dask cluster.

Owns: the command (flags, the checks before anything flies), the run — plan the study
(`gcs.app.study_spec`), skip the flights already in DIR's results file (`gcs.app.study_store`), fly the rest on
the executor (`gcs.app.study_exec`), append each row as its flight finishes — the progress line with its ETA
(tqdm on a terminal, a plain line every few seconds otherwise), and the reports at the end
(`gcs.app.study_report`). Running the same command again resumes an interrupted study; a finished one only
writes its reports again. Must not: contain control, protocol or flight code (one flight is
`gcs.app.experiment.run_spec`).
"""

from __future__ import annotations

import argparse
import os
import shutil
import signal
import sys
import time
from pathlib import Path
from typing import Any

from gcs.core.errors import UserError
from gcs.core.extras import require


def configure(parser: argparse.ArgumentParser) -> None:
    sub = parser.add_subparsers(dest="study", metavar="ACTION")
    sub.required = True
    p = sub.add_parser(
        "run",
        help="fly every flight of a study file (resumes an interrupted one), then write its reports",
        description="Fly the study described by STUDY.toml on the bundled mock (in-process, virtual time): "
        "every flight not yet in DIR/flights.csv, appended as it finishes; then flights.parquet, summary.md/.csv, "
        "paired.csv and plots in DIR. Run it again to resume. See docs/studies.md.",
    )
    p.add_argument("file", type=Path, metavar="STUDY.toml", help="the study (docs/studies.md, examples/studies/)")
    p.add_argument("--out", type=Path, required=True, metavar="DIR", help="the study's directory (results, reports)")
    p.add_argument(
        "--executor",
        default="local",
        metavar="local|dask:ADDRESS",
        help="local: worker processes on this machine (default); dask:tcp://SCHEDULER:8786: a dask.distributed cluster",
    )
    p.add_argument(
        "--jobs",
        type=int,
        default=None,
        help="local: worker processes (default: up to 2; 1 flies in this process); dask: ignored (the cluster's)",
    )
    p.add_argument("--dry-run", action="store_true", help="print how many flights the study has and are left, fly none")
    p.set_defaults(_study_run=run_study)
    t = sub.add_parser(
        "tune",
        help="search the shared-control settings with Optuna (cross-track RMS down, brain authority up)",
        description="Search the [control] settings of a mode with Optuna's multi-objective TPE: every trial flies "
        "the same seeds on the bundled mock; writes trials.csv, pareto.csv/.png, best.toml (a [control] section "
        "for --config) and best.json to --out. See docs/studies.md.",
    )
    from gcs.app import tune

    tune.configure(t)
    t.add_argument(
        "--executor",
        default="local",
        metavar="local|dask:ADDRESS",
        help="where the flights fly: local worker processes (default) or a dask.distributed cluster",
    )
    t.set_defaults(_study_run=tune.run)


class _Progress:
    """tqdm on a terminal, else one plain line every `every_s` wall seconds (and at the end)."""

    def __init__(self, total: int, done: int, title: str, every_s: float = 10.0) -> None:
        self.total, self.done, self.title, self.every_s = total, done, title, every_s
        self.start_done = done
        self.t0 = self.last = time.monotonic()
        self.bar: Any = None
        if sys.stderr.isatty():
            from tqdm import tqdm

            self.bar = tqdm(total=total, initial=done, desc=title, unit="flight", file=sys.stderr, smoothing=0.1)

    def advance(self) -> None:
        self.done += 1
        if self.bar is not None:
            self.bar.update(1)
            return
        now = time.monotonic()
        if now - self.last >= self.every_s or self.done == self.total:
            self.last = now
            print(self.line(now), file=sys.stderr, flush=True)

    def line(self, now: float) -> str:
        flown = self.done - self.start_done
        rate = flown / max(now - self.t0, 1e-9)
        left = self.total - self.done
        eta = f"ETA {_duration(left / rate)}" if rate > 0 and left else ("done" if not left else "ETA —")
        return f"{self.title}: {self.done}/{self.total} flights ({self.start_done} resumed), {rate * 60:.1f}/min, {eta}"

    def close(self) -> None:
        if self.bar is not None:
            self.bar.close()


def _interrupt(signum: int, frame: Any) -> None:
    raise KeyboardInterrupt


def _duration(s: float) -> str:
    n = round(s)
    return f"{n // 3600}h{n // 60 % 60:02d}m" if n >= 3600 else f"{n // 60}m{n % 60:02d}s"


def run(args: argparse.Namespace) -> int:
    return int(args._study_run(args))


def run_study(args: argparse.Namespace) -> int:
    from gcs.app import study_exec
    from gcs.app.study_spec import load_study, plan
    from gcs.app.study_store import PARQUET_FILE, ResultStore, write_parquet

    executor = study_exec.parse_executor(args.executor)
    jobs = args.jobs if args.jobs is not None else min(2, os.cpu_count() or 1)
    if jobs < 1:
        raise UserError(f"--jobs: must be >= 1, got {jobs}")
    study = load_study(args.file)
    for module in ("scipy", "pyarrow", "tqdm", "matplotlib"):
        require(module, "study run")  # before the first flight, not after the last
    study_exec.check_executor(executor)
    flights = plan(study)
    store = ResultStore(args.out)
    if args.dry_run:
        if store.path.exists():
            store.read()
        left = sum(f.flight_id not in store.done for f in flights)
        print(f"study {study.name}: {len(flights)} flights, {left} to fly ({len(flights) - left} in {store.path})")
        return 0
    store.open()
    try:
        record = args.out / "study.toml"  # what was asked, beside what came of it
        if not (record.exists() and record.samefile(args.file)):  # (resumed from DIR/study.toml itself)
            shutil.copyfile(args.file, record)
        todo = [f for f in flights if f.flight_id not in store.done]
        by_id = {f.flight_id: f for f in flights}
        title = f"study {study.name}"
        print(
            f"{title}: {len(flights)} flights, {len(flights) - len(todo)} already in {store.path}, "
            f"{len(todo)} to fly on {executor}" + (f" ({jobs} jobs)" if executor == "local" else ""),
            file=sys.stderr,
        )
        progress = _Progress(len(flights), len(flights) - len(todo), title)
        wall = time.perf_counter()
        previous = signal.signal(signal.SIGTERM, _interrupt)  # a batch scheduler's stop: as Ctrl-C
        try:
            tasks = [study_exec.FlightTask(f.flight_id, f.spec) for f in todo]
            finished = study_exec.execute(tasks, executor, jobs)
            try:
                for row in finished:
                    store.append({**by_id[row["flight_id"]].conditions, **row})
                    progress.advance()
            finally:
                finished.close()  # the pool or the cluster's futures, also on Ctrl-C
        except KeyboardInterrupt:
            progress.close()
            done = sum(f.flight_id in store.done for f in flights)
            print(
                f"{title}: interrupted with {done} of {len(flights)} flights in {store.path}; "
                "run the same command again to resume",
                file=sys.stderr,
            )
            return 130
        finally:
            signal.signal(signal.SIGTERM, previous)
        progress.close()
        rows = store.rewrite(f.flight_id for f in flights)
    finally:
        store.close()
    write_parquet(rows, args.out / PARQUET_FILE)
    from gcs.app.study_report import format_summary, write_report

    errors = [r for r in rows if r["error"]]
    notes = (
        f"{len(rows)} flights from {args.file.name} on the bundled mock (in-process, virtual time); "
        f"{sum(bool(r['completed']) for r in rows)} completed, {len(errors)} raised. Trials: seeds "
        f"{study.seed}..{study.seed + study.trials - 1}; sampling {study.sampling}."
    )
    summary = write_report(rows, args.out, f"Study {study.name}", notes)
    print(format_summary(summary))
    print(f"\n{len(todo)} flights flown in {time.perf_counter() - wall:.1f} s wall; results in {args.out}/")
    for r in errors[:5]:
        print(f"flight {r['flight_id']} ({r['arm']}, seed {r['seed']}): {r['error']}", file=sys.stderr)
    return 1 if errors else 0


if __name__ == "__main__":
    from gcs.app.cli import main

    sys.exit(main(["study", *sys.argv[1:]]))
