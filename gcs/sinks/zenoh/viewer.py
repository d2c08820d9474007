"""`python -m gcs.sinks.zenoh`: print the telemetry a flight publishes (`brainpilot fly --zenoh`) as `KEY JSON` lines.

Owns the operator's subscriber on another machine: `--connect ENDPOINT` (or `--listen` when the flight
connects to the viewer), `--vehicle NAME`, `--kind KIND`, `--count N`. It may block and sleep (it is not on
a flight's loop). Must not: publish.
"""

from __future__ import annotations

import argparse
import signal
import sys
import threading
from typing import Any

from gcs.core.errors import UserError
from gcs.sinks.zenoh.bridge import checked_endpoint, require_zenoh
from gcs.sinks.zenoh.payloads import KEY_PREFIX, KINDS, check_vehicle


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(
        prog="python -m gcs.sinks.zenoh",
        description="Print brainpilot telemetry published by `brainpilot fly --zenoh`.",
    )
    parser.add_argument(
        "--connect",
        action="append",
        default=[],
        metavar="ENDPOINT",
        help="endpoint to connect to, e.g. tcp/192.168.1.20:7447 (repeatable)",
    )
    parser.add_argument(
        "--listen",
        action="append",
        default=[],
        metavar="ENDPOINT",
        help="endpoint to listen on (when the flight connects to us)",
    )
    parser.add_argument("--vehicle", default="*", help="vehicle name (default: every vehicle)")
    parser.add_argument("--kind", default="**", help="state|setpoint|authority|bci|event (default all)")
    parser.add_argument("--count", type=int, default=0, help="exit after N samples (0 = run until Ctrl-C)")
    args = parser.parse_args(argv)
    try:
        return _subscribe(args)
    except UserError as exc:
        print(f"bridge_zenoh: {exc}", file=sys.stderr)
        return exc.exit_code


def _subscribe(args: argparse.Namespace) -> int:
    require_zenoh("bridge_zenoh")
    import zenoh

    from bci_adapters.zenoh_adapter import make_config

    connect = [checked_endpoint(e, "--connect") for e in args.connect]
    listen = [checked_endpoint(e, "--listen") for e in args.listen]
    if not connect and not listen:
        raise UserError("--connect ENDPOINT or --listen ENDPOINT is required, e.g. --connect tcp/127.0.0.1:7447")
    if args.vehicle != "*":
        try:
            check_vehicle(args.vehicle)
        except ValueError as exc:
            raise UserError(f"--vehicle: {exc}") from None
    if args.kind != "**" and args.kind not in KINDS:
        raise UserError(f"--kind: expected one of {', '.join(KINDS)}, got {args.kind!r}")
    keyexpr = f"{KEY_PREFIX}/{args.vehicle}/{args.kind}"
    stop = threading.Event()
    lock = threading.Lock()
    got = [0]

    def on_sample(sample: Any) -> None:
        try:
            text = sample.payload.to_bytes().decode("utf-8", "replace")
        except Exception:  # noqa: BLE001 - a sample without a readable payload is skipped
            return
        with lock:
            got[0] += 1
            print(f"{sample.key_expr} {text}", flush=True)
            if args.count and got[0] >= args.count:
                stop.set()

    for sig in (signal.SIGINT, signal.SIGTERM):
        signal.signal(sig, lambda *_: stop.set())
    try:
        session = zenoh.open(make_config(connect, listen))
    except Exception as exc:  # noqa: BLE001 - zenoh.ZError, reported as one UserError line
        raise UserError(f"cannot open a zenoh session: {str(exc).split(' at /')[0]}") from None
    try:
        sub = session.declare_subscriber(keyexpr, on_sample)
        print(f"# subscribed to {keyexpr} (connect={connect} listen={listen})", file=sys.stderr, flush=True)
        peers_seen = 0
        while not stop.wait(0.05):
            n = len(list(session.info.peers_zid()))
            if n != peers_seen:
                peers_seen = n
                print(f"# peers: {n}", file=sys.stderr, flush=True)
        sub.undeclare()
    finally:
        session.close()
    print(f"# received {got[0]} sample(s)", file=sys.stderr, flush=True)
    return 0
