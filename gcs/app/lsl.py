"""`brainpilot lsl list`: the LSL streams visible from this machine, with the `--bci` spec that picks each.

Owns: the subcommand (table or `--json`). The resolving itself is `bci_adapters.lsl_inlet.list_streams`.
Must not: open an inlet or read samples.
"""

from __future__ import annotations

import argparse
import json
import math
from dataclasses import asdict

from gcs.core.errors import UserError
from gcs.core.extras import require


def configure(parser: argparse.ArgumentParser) -> None:
    sub = parser.add_subparsers(dest="lsl_command", metavar="ACTION")
    sub.required = True
    p = sub.add_parser("list", help="list the LSL streams visible on the network", description="list LSL streams")
    p.add_argument("--wait", type=float, default=2.0, metavar="S", help="how long to look for streams (default 2 s)")
    p.add_argument("--json", action="store_true", help="print a JSON list instead of a table")


def run(args: argparse.Namespace) -> int:
    if not (math.isfinite(args.wait) and 0 < args.wait <= 60):
        raise UserError(f"--wait {args.wait!r}: expected seconds in (0, 60]")
    require("pylsl", "brainpilot lsl list")
    from bci_adapters.lsl_inlet import list_streams

    streams = list_streams(args.wait)
    if args.json:
        print(json.dumps([{**asdict(s), "spec": s.spec()} for s in streams], indent=2))
        return 0
    if not streams:
        print(f"no LSL stream visible within {args.wait:g} s (across machines see KnownPeers in docs/adapters.md)")
        return 0
    rows = [("NAME", "TYPE", "SOURCE_ID", "HOST", "CHANNELS", "RATE_HZ", "FORMAT", "SPEC")]
    rows += [
        (
            s.name,
            s.type,
            s.source_id or "-",
            s.hostname,
            str(s.channel_count),
            f"{s.nominal_srate_hz:g}",
            s.channel_format,
            f"--bci {s.spec()}",
        )
        for s in streams
    ]
    widths = [max(len(r[i]) for r in rows) for i in range(len(rows[0]))]
    for r in rows:
        print("  ".join(c.ljust(w) for c, w in zip(r, widths, strict=True)).rstrip())
    return 0
