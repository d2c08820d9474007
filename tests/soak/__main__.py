"""`python -m tests.soak`: run the chaos soak and write its report (`make soak` runs 20 seeds x 30 minutes).

```
python -m tests.soak --seeds 20 --minutes 30 --out soak_out   # seeds 0..19, two worker processes
python -m tests.soak --seed 7 --minutes 30                     # one seed: reproduces a failing one exactly
```
Exit status 0 when no invariant was violated and every fault type occurred, 1 otherwise.
"""

from __future__ import annotations

import argparse
import os
import sys
from concurrent.futures import ProcessPoolExecutor, as_completed
from pathlib import Path
from typing import Any


def _one(args: tuple[int, float]) -> dict[str, Any]:
    from tests.soak.run import run_seed

    return run_seed(*args)


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(prog="python -m tests.soak", description=__doc__.splitlines()[0])
    which = p.add_mutually_exclusive_group()
    which.add_argument("--seeds", type=int, default=20, help="how many seeds, from --first-seed (default 20)")
    which.add_argument("--seed", type=int, default=None, help="just this seed (reproduce a failing one)")
    p.add_argument("--first-seed", type=int, default=0)
    p.add_argument("--minutes", type=float, default=30.0, help="simulated minutes of the long flight (default 30)")
    p.add_argument("--jobs", type=int, default=min(2, os.cpu_count() or 1), help="worker processes (default 2)")
    p.add_argument("--out", type=Path, default=Path("soak_out"), help="report directory (default soak_out)")
    p.add_argument("--no-plot", action="store_true")
    args = p.parse_args(argv)
    if not args.minutes > 0 or (args.seed is None and args.seeds < 1) or args.jobs < 1:
        p.error("--minutes must be > 0, --seeds and --jobs >= 1")
    seeds = [args.seed] if args.seed is not None else list(range(args.first_seed, args.first_seed + args.seeds))
    from tests.soak.report import format_summary, write

    records: list[dict[str, Any]] = []

    def done(rec: dict[str, Any]) -> None:
        records.append(rec)
        bad = sum(rec["violations"].values())
        print(f"seed {rec['seed']}: {bad} violation(s), {rec['wall_s']:.0f} s wall", flush=True)
        for ex in rec["examples"][:3]:
            print(f"  {ex}\n  reproduce: {rec['reproduce']}", flush=True)

    if args.jobs == 1 or len(seeds) == 1:
        for s in seeds:
            done(_one((s, args.minutes)))
    else:
        with ProcessPoolExecutor(max_workers=args.jobs) as pool:
            for fut in as_completed([pool.submit(_one, (s, args.minutes)) for s in seeds]):
                done(fut.result())
                write(sorted(records, key=lambda r: r["seed"]), args.out, plot=False)  # partial results survive
    records.sort(key=lambda r: r["seed"])
    summary = write(records, args.out, plot=not args.no_plot)
    print(format_summary(summary))
    print(f"report: {args.out / 'soak.json'}" + ("" if args.no_plot else f", {args.out / 'soak.png'}"))
    return 0 if summary["total_violations"] == 0 and not summary["faults_missing"] else 1


if __name__ == "__main__":
    sys.exit(main())
