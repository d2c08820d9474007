"""The `brainpilot` command line: one subcommand per role, each owned by its module.

Each subcommand module provides `configure(parser)` (adds its flags) and `run(args) -> int`. User mistakes
(`gcs.core.errors.UserError`, argparse errors) exit 2 with one line; flight failures exit non-zero with one line.
"""

from __future__ import annotations

import argparse
import importlib
import importlib.metadata
import logging
import sys

# name -> (module, help). Modules import heavy optional dependencies lazily, inside `run`.
SUBCOMMANDS: dict[str, tuple[str, str]] = {
    "sim": ("sitl_mock.cli", "run the bundled mock autopilot (PX4 or ArduPilot personality)"),
    "fly": ("gcs.app.fly", "fly one flight against any MAVLink autopilot"),
    "experiment": ("gcs.app.experiment", "run the paper's runway experiment on the bundled mock"),
    "study": ("gcs.app.study", "simulation studies from a TOML file: resumable, on local processes or a Dask cluster"),
    "demo": ("gcs.app.demo", "shared-control runway flight on the mock with a Rerun recording"),
    "param": ("gcs.app.param", "list, get, set, save, load and diff autopilot parameters (.parm / .params)"),
    "preflight": (
        "gcs.app.preflight",
        "audit the vehicle for a BCI flight without arming: failsafes, fence, pre-arm, GPS, battery, RC, BCI",
    ),
    "fence": ("gcs.app.fence", "upload, download and clear the autopilot's own geofence (mission protocol)"),
    "config": ("gcs.app.config", "inspect the effective configuration"),
    "kill": ("gcs.app.kill", "KILL: force-disarm the vehicle at once (it falls); asks first unless --yes"),
    "signing": ("gcs.app.signing", "MAVLink 2 signing: keygen FILE, setup --connect URL --key FILE --secure-link"),
    "ports": ("gcs.app.ports", "list the serial ports with their USB ids and a guess (SiK radio, Pixhawk, ...)"),
    "lsl": ("gcs.app.lsl", "list the LSL streams visible on the network (lsl list)"),
    "bci-publish": ("bci_adapters.zenoh_adapter", "publish BCI commands over zenoh"),
}


def version() -> str:
    """The installed distribution's version ("unknown" when run from a source tree that is not installed)."""
    try:
        return importlib.metadata.version("brainpilot")
    except importlib.metadata.PackageNotFoundError:
        return "unknown"


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(
        prog="brainpilot",
        description="Fly a quadrotor with a brain-computer interface, with fuzzy-PID shared control.",
    )
    parser.add_argument("--version", action="version", version=f"%(prog)s {version()}")
    sub = parser.add_subparsers(dest="command", metavar="COMMAND")
    sub.required = True
    for name, (module_name, help_text) in SUBCOMMANDS.items():
        try:
            module = importlib.import_module(module_name)
        except ImportError as exc:  # a subcommand whose module is missing must not break the others
            logging.getLogger(__name__).debug("subcommand %s unavailable: %s", name, exc)
            continue
        p = sub.add_parser(name, help=help_text, description=help_text)
        module.configure(p)
        p.set_defaults(_run=module.run)
    return parser


def main(argv: list[str] | None = None) -> int:
    from gcs.core.errors import FlightError, UserError

    parser = build_parser()
    args = parser.parse_args(argv)
    try:
        code = args._run(args)
    except UserError as exc:
        print(f"brainpilot {args.command}: error: {exc}", file=sys.stderr)
        return exc.exit_code
    except FlightError as exc:
        print(f"brainpilot {args.command}: {exc}", file=sys.stderr)
        return exc.exit_code
    except KeyboardInterrupt:
        print(f"brainpilot {args.command}: interrupted", file=sys.stderr)
        return 130
    return int(code or 0)


if __name__ == "__main__":
    sys.exit(main())
