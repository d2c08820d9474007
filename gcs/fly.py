"""`brainpilot fly`: one flight against any MAVLink autopilot (PX4 or ArduPilot, real, SITL or the mock).

Owns: the command's flags (CONTRACTS.md "brainpilot fly"), validating them before anything connects (one line,
exit 2), running `gcs.flight` on a loop scaled by `--speedup`, the one-line outcome and `--summary-json`.
`--control auto|brain|shared|blend`, `--bci`, `--record`, `--rerun`, `--config` and `--zenoh` are accepted
here; their wiring comes with the controllers/BCI pieces. Must not: contain flight logic.
"""
from __future__ import annotations

import argparse
import json
import logging
import math
import sys
from pathlib import Path

from gcs.errors import UserError

TRACKS = ("runway", "hover", "line", "square")
CONTROLS = ("autopilot", "auto", "brain", "shared", "blend")


def configure(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--connect", metavar="URL", required=True,
                        help="vehicle link: udpin:H:P, udpout:H:P, tcp:H:P, DEVICE,BAUD, or MAVSDK style "
                             "udpin://H:P, udpout://H:P, tcp://H:P, tcpout://H:P, serial://DEV:BAUD")
    parser.add_argument("--track", choices=TRACKS, default="runway", help="track to fly (default runway)")
    parser.add_argument("--altitude", type=float, default=5.0, metavar="M", help="track altitude above home (5)")
    parser.add_argument("--speed", type=float, default=3.0, metavar="M_S", help="reference speed (3 m/s)")
    parser.add_argument("--laps", type=int, default=1, metavar="N", help="laps of a closed track (1)")
    parser.add_argument("--duration", type=float, default=None, metavar="S",
                        help="end the flight after S seconds on the track (required for hover)")
    parser.add_argument("--control", default="autopilot", metavar="MODE",
                        help="autopilot (reference pos+vel to the autopilot's controller; default) | auto | "
                             "brain | shared | blend")
    parser.add_argument("--bci", metavar="SPEC", default=None, help="BCI source (for brain/shared/blend)")
    parser.add_argument("--speedup", type=float, default=1.0, metavar="N",
                        help="run every GCS timer N times faster (use the simulator's speedup)")
    parser.add_argument("--tlog", metavar="FILE", default=None, help="write a .tlog of both directions")
    parser.add_argument("--record", metavar="FILE", default=None, help="record the session")
    parser.add_argument("--summary-json", metavar="FILE", default=None, help="write the flight summary as JSON")
    parser.add_argument("--rerun", metavar="MODE", default="off", help="spawn|connect[=URL]|save=FILE|off")
    parser.add_argument("--config", metavar="FILE", default=None, help="configuration file (TOML)")
    parser.add_argument("--zenoh", metavar="ENDPOINT", default=None, help="zenoh endpoint for the bus bridge")
    parser.add_argument("--link-policy", choices=("resume", "abort"), default="resume",
                        help="after a link loss: resume the track once the link is back, or abort and land")
    parser.add_argument("--on-signal", choices=("land", "hold"), default="land",
                        help="what Ctrl-C / SIGTERM does before exit (default land)")
    parser.add_argument("--sysid", type=int, default=245, metavar="ID",
                        help="our MAVLink system id (default 245; ArduPilot's GCS failsafe listens to 255)")
    parser.add_argument("--stream-rate", type=float, default=20.0, metavar="HZ", help="setpoint rate (20 Hz)")
    parser.add_argument("--link-budget", type=float, default=None, metavar="B_S",
                        help="uplink budget in bytes/s; bounds the setpoint rate (65 B per setpoint)")
    parser.add_argument("--heartbeat-timeout", type=float, default=30.0, metavar="S",
                        help="give up when no vehicle heartbeat arrives in S seconds (30)")
    parser.add_argument("-v", "--verbose", action="store_true", help="log every mode change and command")


def build_config(args: argparse.Namespace):  # type: ignore[no-untyped-def]
    """Validate flags (UserError, before anything connects) and build the FlightConfig."""
    from gcs.flight import FlightConfig
    from gcs.link.transport import parse_url

    if parse_url(args.connect).kind == "tcpin":
        raise UserError(f"--connect {args.connect}: the GCS connects to the vehicle; use tcp:HOST:PORT")
    if args.control not in CONTROLS:
        raise UserError(f"--control {args.control!r}: unknown control mode (known: {', '.join(CONTROLS)})")
    if args.control != "autopilot":
        raise UserError(f"--control {args.control}: not wired into `brainpilot fly` yet; use --control autopilot")
    for flag, value in (("--altitude", args.altitude), ("--speed", args.speed), ("--speedup", args.speedup),
                        ("--stream-rate", args.stream_rate), ("--heartbeat-timeout", args.heartbeat_timeout)):
        if not (math.isfinite(value) and value > 0):
            raise UserError(f"{flag} {value!r}: must be a positive number")
    if args.link_budget is not None and not (math.isfinite(args.link_budget) and args.link_budget > 0):
        raise UserError(f"--link-budget {args.link_budget!r}: must be a positive number of bytes/s")
    from gcs.streamer import MIN_RATE_HZ, SPTLN_FRAME_BYTES
    if args.link_budget is not None and args.link_budget / SPTLN_FRAME_BYTES < MIN_RATE_HZ:
        raise UserError(f"--link-budget {args.link_budget:g}: allows under {MIN_RATE_HZ:g} setpoints/s "
                        f"({SPTLN_FRAME_BYTES} B each); PX4 leaves offboard below that")
    if args.altitude > 120:
        raise UserError(f"--altitude {args.altitude:g}: above 120 m")
    if args.laps < 1:
        raise UserError(f"--laps {args.laps}: must be >= 1")
    if args.duration is not None and not (math.isfinite(args.duration) and args.duration > 0):
        raise UserError(f"--duration {args.duration!r}: must be a positive number")
    if args.track == "hover" and args.duration is None:
        raise UserError("--track hover needs --duration S (a hover has no end of its own)")
    if not 1 <= args.sysid <= 255:
        raise UserError(f"--sysid {args.sysid}: must be 1..255")
    for flag, path in (("--tlog", args.tlog), ("--summary-json", args.summary_json)):
        if path and not Path(path).expanduser().resolve().parent.is_dir():
            raise UserError(f"{flag} {path}: directory does not exist")
    from gcs.safety import SafetyConfig
    safety = SafetyConfig(max_alt_m=max(SafetyConfig().max_alt_m, args.altitude + 5.0))
    try:
        return FlightConfig(connect=args.connect, track=args.track, altitude_m=args.altitude, speed_m_s=args.speed,
                            laps=args.laps, duration_s=args.duration, control=args.control, tlog=args.tlog,
                            link_policy=args.link_policy, signal_action=args.on_signal, sysid=args.sysid,
                            stream_hz=args.stream_rate, heartbeat_timeout_s=args.heartbeat_timeout, safety=safety,
                            budget_bytes_s=args.link_budget)
    except ValueError as exc:
        raise UserError(str(exc)) from None


def run(args: argparse.Namespace) -> int:
    from gcs import clock
    from gcs.flight import fly

    config = build_config(args)
    logging.basicConfig(level=logging.INFO if args.verbose else logging.WARNING,
                        format="%(levelname)s %(name)s: %(message)s")
    result = clock.run(fly(config, handle_signals=True), speedup=args.speedup)
    summary = result.summary()
    if args.summary_json:
        Path(args.summary_json).write_text(json.dumps(summary, indent=2) + "\n")
    if result.completed:
        ct = summary["rms_cross_track_m"]
        print(f"brainpilot fly: completed {config.track} ({result.laps} lap(s), {result.duration_s:.1f} s, "
              f"RMS cross-track {ct:.2f} m)" if ct is not None else "brainpilot fly: completed")
        return 0
    print(f"brainpilot fly: {result.exit_reason}", file=sys.stderr)
    return 1
