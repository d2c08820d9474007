"""`python -m tests.fuzz` (`make fuzz`): run every fuzz target for a number of cases or seconds; print cases/s.

    python -m tests.fuzz                        # every target, 100 000 cases each (atheris if installed)
    python -m tests.fuzz --seconds 60           # or by time
    python -m tests.fuzz --target gcs_mavlink --cases 20000 --engine hypothesis

Engines: `atheris` (libFuzzer, coverage-guided, one subprocess per target; a crash's input is written to
`tests/data/fuzz/<target>/crash-<sha1>`, which the suite's bounded run then replays) when it is importable, else
`hypothesis` (in-process, `st.binary()` plus the target's seeds; a failing input is saved the same way).
Exit status 1 when any target crashed.

Owns: the per-target runs and the summary table. Must not: be collected by pytest (`make test` never runs it).
"""

from __future__ import annotations

import argparse
import hashlib
import importlib.util
import logging
import os
import re
import shutil
import subprocess
import sys
import tempfile
import time
from pathlib import Path

from tests.fuzz import targets

ROOT = Path(__file__).resolve().parents[2]
HANG_S = 10


def _save_crash(name: str, data: bytes) -> Path:
    folder = targets.REGRESSIONS / name
    folder.mkdir(parents=True, exist_ok=True)
    path = folder / f"crash-{hashlib.sha1(data).hexdigest()}"
    path.write_bytes(data)
    return path


def run_atheris(name: str, cases: int, seconds: float | None) -> tuple[int, float, int, str]:
    """(cases, seconds, crashes, note) for one target under libFuzzer."""
    target = targets.TARGETS[name]
    artifacts = targets.REGRESSIONS / name
    artifacts.mkdir(parents=True, exist_ok=True)
    corpus = Path(tempfile.mkdtemp(prefix=f"fuzz-{name}-"))
    try:
        for i, seed in enumerate(targets.seeds(name)):
            (corpus / f"seed-{i}").write_bytes(seed)
        args = [
            sys.executable,
            "-m",
            "tests.fuzz.atheris_worker",
            name,
            f"-runs={cases}",
            f"-max_len={target.max_len}",
            f"-artifact_prefix={artifacts}/",
            "-print_final_stats=1",
            f"-timeout={HANG_S}",  # one input running longer than this is a hang: reported as a crash
            "-rss_limit_mb=2048",
            "-seed=1",
            str(corpus),
        ]
        if seconds is not None:
            args.insert(5, f"-max_total_time={int(seconds)}")
        t0 = time.monotonic()
        proc = subprocess.run(
            args, cwd=ROOT, capture_output=True, text=True, env={**os.environ, "PYTHONPATH": str(ROOT)}
        )
        elapsed = time.monotonic() - t0
    finally:
        shutil.rmtree(corpus, ignore_errors=True)
    runs = re.findall(r"stat::number_of_executed_units:\s*(\d+)", proc.stderr)
    done = int(runs[-1]) if runs else 0
    fuzzing = re.findall(r"Done \d+ runs in (\d+) second", proc.stderr)
    if fuzzing:  # libFuzzer's own time, without the start-up (instrumenting the imports takes ~10 s)
        elapsed = max(1.0, float(fuzzing[-1]))
    crashed = proc.returncode != 0
    note = ""
    if crashed:
        m = re.search(r"Test unit written to (\S+)", proc.stderr)
        note = f"crash: {m.group(1) if m else 'see output'}"
        sys.stderr.write(proc.stderr[-4000:])
    return done, elapsed, int(crashed), note


def run_hypothesis(name: str, cases: int, seconds: float | None) -> tuple[int, float, int, str]:
    """(cases, seconds, crashes, note) for one target under hypothesis, in chunks of 2000 examples."""
    from hypothesis import HealthCheck, Phase, given, settings
    from hypothesis import seed as hseed
    from hypothesis import strategies as st

    target = targets.TARGETS[name]
    count = 0
    t0 = time.monotonic()
    for data in targets.seeds(name):
        targets.run_target(target, data)
        count += 1
    failing: list[bytes] = []
    chunk = 0
    while count < cases and (seconds is None or time.monotonic() - t0 < seconds):
        n = min(2000, cases - count)

        @hseed(chunk)
        @settings(
            max_examples=n,
            deadline=None,
            database=None,
            derandomize=False,
            phases=(Phase.generate, Phase.shrink),
            suppress_health_check=list(HealthCheck),
        )
        @given(st.binary(max_size=target.max_len))
        def fuzz(data: bytes) -> None:
            nonlocal count
            count += 1
            try:
                targets.run_target(target, data)
            except BaseException:
                failing.append(data)
                raise

        chunk += 1
        try:
            fuzz()
        except Exception as exc:  # noqa: BLE001 - report, save, go on to the next target
            path = _save_crash(name, failing[-1]) if failing else None
            return count, time.monotonic() - t0, 1, f"crash: {type(exc).__name__}: {exc} ({path})"
    return count, time.monotonic() - t0, 0, ""


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(prog="python -m tests.fuzz", description=__doc__.split("\n")[0])
    parser.add_argument("--cases", type=int, default=100_000, help="cases per target (default 100000)")
    parser.add_argument("--seconds", type=float, default=None, help="stop each target after this many seconds")
    parser.add_argument("--target", action="append", choices=sorted(targets.TARGETS), help="only these (repeat)")
    parser.add_argument("--engine", choices=("auto", "atheris", "hypothesis"), default="auto")
    args = parser.parse_args(argv)
    engine = args.engine
    if engine == "auto":
        engine = "atheris" if importlib.util.find_spec("atheris") is not None else "hypothesis"
    logging.basicConfig(handlers=[logging.NullHandler()])
    run = run_atheris if engine == "atheris" else run_hypothesis
    print(
        f"engine: {engine}; {args.cases} cases per target" + (f", at most {args.seconds:g} s" if args.seconds else "")
    )
    print(f"{'target':<15} {'cases':>9} {'seconds':>8} {'cases/s':>8} {'crashes':>7}")
    total_crashes = 0
    for name in args.target or list(targets.TARGETS):
        done, elapsed, crashes, note = run(name, args.cases, args.seconds)
        total_crashes += crashes
        rate = done / elapsed if elapsed > 0 else 0.0
        print(f"{name:<15} {done:>9} {elapsed:>8.1f} {rate:>8.0f} {crashes:>7}  {note}", flush=True)
    return 1 if total_crashes else 0


if __name__ == "__main__":
    raise SystemExit(main())
