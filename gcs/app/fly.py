"""`brainpilot fly`: one flight against any MAVLink autopilot (PX4 or ArduPilot, real, SITL or the mock).

Owns: the command's flags (README.md, docs/architecture.md): the effective configuration (`--config FILE`, flags
override the file), validating everything before anything connects (one line, exit 2 — including the `--bci`
spec and a replay file, through `bci_adapters.registry.validate_spec`), then handing the flight to the
composition root `gcs.flight.build.build_flight`: shared control for auto/brain/shared/blend (the autopilot
baseline otherwise), the BCI source (with the `--record` tap, read from the track phase on), and the observers:
the live terminal status (`gcs.sinks.status`), the Rerun sink (`gcs.sinks.rerun`), the optional zenoh telemetry
bridge (`gcs.sinks.zenoh`, when installed); logging (`gcs.app.logsetup`); running the flight on a loop scaled
by `--speedup` (or following the vehicle's clock, `--speedup auto`); finally the one-line outcome,
`--summary-json` and the exit code (0 completed, 1 failed, 2 usage error, 3 the pilot took over: exit_reason
starts "pilot took over").

`prepare(args)` does all validation and returns a `Prepared`; `build_prepared(prep, connect=...)` builds the
flight and `fly_prepared(prep, flight)` is the coroutine (tests run both in-process against a loopback mock).
Must not: contain flight or control logic.

Size (~510 lines, at the ~500 guideline): the command's flags with their help text and their one-line checks
are most of it; the flight itself is `gcs.flight.build`.
"""

from __future__ import annotations

import argparse
import json
import logging
import math
import sys
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from gcs.app.config import CONTROLS, TRACKS, Config
from gcs.core.errors import UserError
from gcs.core.types import ControlMode

OUT_BUDGET_HELP = 64  # gcs.link.share.OUT_BUDGET_B_S (a test keeps them equal; importing it here costs pymavlink)
BCI_CONTROLS = (ControlMode.BRAIN, ControlMode.SHARED, ControlMode.BLEND)
MAX_ALTITUDE_M = 120.0
EXIT_TAKEOVER = 3  # the pilot (or the vehicle's failsafe) took over; 0 completed, 1 other failures, 2 usage

log = logging.getLogger(__name__)


def configure(parser: argparse.ArgumentParser) -> None:
    """The flags. Every flag that the config file can also set defaults to None: the file (or the config's
    own default, shown in brackets) fills in what the command line leaves out."""
    d = Config()  # the defaults in [brackets] are the config's
    parser.epilog = (
        "Defaults in [brackets] come from the configuration (see `brainpilot config show`); "
        "a flag overrides --config FILE, which overrides the defaults. Exit codes: 0 completed, 1 failed, "
        "2 usage error, 3 the pilot took over (the vehicle left OFFBOARD/GUIDED; nothing more was sent)."
    )
    parser.add_argument(
        "--connect",
        metavar="URL",
        default=None,
        help="vehicle link: udpin:H:P, udpout:H:P, tcp:H:P, DEVICE,BAUD (/dev/ttyUSB0,57600, COM5,921600: any "
        "baud the port takes; `brainpilot ports` lists them), or MAVSDK style "
        "udpin://H:P, udpout://H:P, tcp://H:P, tcpout://H:P, serial://DEV:BAUD "
        f"[{d.connection.url}]",
    )
    parser.add_argument(
        "--track", metavar="NAME", default=None, help=f"track to fly: {' | '.join(TRACKS)} [{d.track.name}]"
    )
    parser.add_argument(
        "--altitude", type=float, default=None, metavar="M", help=f"track altitude above home [{d.track.altitude_m:g}]"
    )
    parser.add_argument(
        "--speed", type=float, default=None, metavar="M_S", help=f"reference speed [{d.track.speed_m_s:g} m/s]"
    )
    parser.add_argument("--laps", type=int, default=None, metavar="N", help=f"laps of a closed track [{d.track.laps}]")
    parser.add_argument(
        "--duration",
        type=float,
        default=None,
        metavar="S",
        help="end the flight after S seconds on the track (required for hover)",
    )
    parser.add_argument(
        "--control",
        default=None,
        metavar="MODE",
        help="autopilot (reference pos+vel to the autopilot's own controller) | auto (fuzzy-PID "
        "assistant alone) | brain (BCI commands alone) | shared (switching between brain "
        "and assistant) | blend (weighted mix); brain/shared/blend need --bci "
        f"[{d.flight.control}]",
    )
    parser.add_argument(
        "--bci",
        metavar="SPEC",
        default=None,
        help="BCI source for brain/shared/blend: lsl:name=NAME[,type=T][,source_id=ID]"
        "[,timeout=S] | keyboard[:noisy=P][,tty=PATH] | replay:PATH[,speed=X][,loop] | "
        "sim:accuracy=P,period=S,latency=S,seed=N | zenoh:KEYEXPR[,connect=ENDPOINT]; "
        "commands are read from the start of the track phase (a replay's t=0); "
        "a 'land' command (keyboard q) ends the flight with a landing; keyboard e: e-stop, K K: kill; "
        "ignored by autopilot/auto",
    )
    parser.add_argument(
        "--record",
        metavar="FILE",
        default=None,
        help="record the BCI commands received to FILE (.csv or .jsonl replay format; "
        "play it back with --bci replay:FILE)",
    )
    parser.add_argument(
        "--speedup",
        type=_speedup_arg,
        default=None,
        metavar="N|auto",
        help="run every GCS timer N times faster (use the simulator's speedup), or auto: follow the vehicle's "
        "clock as measured from its time_boot_ms (any SITL faster than real time; one that falls behind slows "
        f"brainpilot with it) [{d.flight.speedup:g}]",
    )
    parser.add_argument("--tlog", metavar="FILE", default=None, help="write a .tlog of both directions")
    parser.add_argument("--summary-json", metavar="FILE", default=None, help="write the flight summary as JSON")
    parser.add_argument(
        "--rerun",
        metavar="MODE",
        default=None,
        help="Rerun view/recording: spawn | connect[=URL] | save=FILE | off, or '+'-joined "
        f"(e.g. spawn+save=f.rrd) [{d.rerun.mode}]",
    )
    parser.add_argument("--config", metavar="FILE", default=None, help="configuration file (TOML)")
    parser.add_argument(
        "--zenoh",
        metavar="ENDPOINT",
        default=None,
        help="publish telemetry (state, setpoints, authority, BCI events) over zenoh to "
        "ENDPOINT, e.g. tcp/127.0.0.1:7447",
    )
    parser.add_argument(
        "--signing-key",
        metavar="FILE",
        default=None,
        help="sign every MAVLink frame with this key (brainpilot signing keygen / setup) and check the vehicle's",
    )
    parser.add_argument(
        "--signing-allow-unsigned",
        action="store_true",
        help="with --signing-key: accept unsigned or badly signed frames from the vehicle (counted in the summary)",
    )
    parser.add_argument(
        "--report",
        metavar="DIR",
        default=None,
        help="write this flight's figures (path by authority, errors, alpha and score, BCI raster), its series "
        "and a markdown summary to DIR",
    )
    parser.add_argument(
        "--lsl-out",
        metavar="NAME",
        nargs="?",
        const="brainpilot",
        default=None,
        help="publish the flight as two LSL outlets for LabRecorder: NAME-events (markers: phases, authority "
        "hand-overs, BCI commands' fates, link and mode events) and NAME-state (position, velocity, reference, "
        "errors, alpha, gains) [NAME: brainpilot]",
    )
    parser.add_argument(
        "--link-policy",
        metavar="POLICY",
        default=None,
        help=f"after a link loss: resume (the track once the link is back) | abort (and land) [{d.flight.link_policy}]",
    )
    parser.add_argument(
        "--autopilot-fence",
        metavar="on|off",
        default=None,
        help="before arming, upload the safety fence (enlarged by [safety] autopilot_fence_margin_m) to the "
        "autopilot, enable it and read it back [on]",
    )
    parser.add_argument(
        "--radio-adapt",
        metavar="on|off",
        default=None,
        dest="radio_adapt",
        help="slow the setpoints and the telemetry asked for as the telemetry radio's buffer fills (its "
        f"RADIO_STATUS; docs/radio.md) [{'on' if d.link.radio_adaptive else 'off'}]",
    )
    parser.add_argument(
        "--on-signal",
        metavar="ACTION",
        default=None,
        help=f"what Ctrl-C / SIGTERM does before exit: land | hold [{d.flight.on_signal}]",
    )
    parser.add_argument(
        "--preflight",
        metavar="MODE",
        default=None,
        help="the preflight audit after connecting, before arming (the table of `brainpilot preflight`): warn "
        "(log each failing check, fly) | require (refuse to arm on any failing check) | off; hard faults (no "
        f"position estimate, no home, battery critical, pre-arm failing) always refuse [{d.flight.preflight}]",
    )
    parser.add_argument(
        "--sysid",
        type=int,
        default=None,
        metavar="ID",
        help=f"our MAVLink system id [{d.connection.sysid}] (ArduPilot's GCS failsafe listens to SYSID_MYGCS=255)",
    )
    parser.add_argument(
        "--stream-rate", type=float, default=None, metavar="HZ", help=f"setpoint rate [{d.streamer.rate_hz:g} Hz]"
    )
    parser.add_argument(
        "--link-budget",
        type=float,
        default=None,
        metavar="B_S",
        help="uplink budget in bytes/s; bounds the setpoint rate (65 B per setpoint)",
    )
    parser.add_argument(
        "--out",
        metavar="URL",
        action="append",
        default=None,
        help="share the vehicle link (repeatable): forward the vehicle's traffic to URL and the client's back, "
        "e.g. udpout:127.0.0.1:14550 for QGroundControl; udpout:, udpin:, tcpin: (serve), tcp:, DEVICE,BAUD; "
        "each client takes "
        f"{OUT_BUDGET_HELP} B/s of --link-budget",
    )
    parser.add_argument(
        "--out-policy",
        metavar="POLICY",
        default=None,
        help="what --out clients may send while brainpilot flies: watch (heartbeats, parameter reads, mission "
        "downloads, message requests; every other message refused and counted) | full (everything) [watch]",
    )
    parser.add_argument(
        "--heartbeat-timeout",
        type=float,
        default=None,
        metavar="S",
        help=f"give up when no vehicle heartbeat arrives in S seconds [{d.connection.heartbeat_timeout_s:g}]",
    )
    parser.add_argument(
        "--status",
        metavar="WHEN",
        default="auto",
        choices=("auto", "panel", "lines", "off"),
        help="live status: auto (a panel on a terminal, plain lines when piped) | panel | lines | off (default auto)",
    )
    from gcs.app.logsetup import add_logging_flags

    add_logging_flags(parser)
    # the console starts at [logging] level, by default warning (the live status shows the rest)
    for action in parser._actions:
        if action.dest == "verbose":
            action.help = "more log output: -v info (mode changes, authority switches), -vv debug"
        elif action.dest == "quiet":
            action.help = "less log output: -q errors only"


def _speedup_arg(text: str) -> float | str:
    """--speedup's value: a number or the word auto (else argparse's one-line usage error, exit 2)."""
    from gcs.core.clock import AUTO

    if text == AUTO:
        return AUTO
    try:
        return float(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"{text!r}: expected a number or auto") from None


def _flag_keys() -> dict[str, str]:
    from gcs.app.config import FLAG_KEYS

    return {**FLAG_KEYS, "link_budget": "streamer.link_budget_b_s"}


@dataclass
class Prepared:
    """Everything a flight needs, validated; nothing opened or connected yet."""

    config: Any  # gcs.app.config.Config (effective)
    flight_config: Any  # gcs.flight.flight.FlightConfig
    control: str
    track: Any
    # from the effective config (no defaults of their own: those are the config's)
    record: str | None
    rerun_mode: str
    zenoh_endpoint: str | None
    zenoh_vehicle: str
    speedup: float | str  # a number, or gcs.core.clock.AUTO
    summary_json: str | None
    log_level: str  # [logging] level
    log_file: str | None
    shared_control: Any = None  # gcs.flight.build.SharedControlSpec; None: the autopilot baseline
    bci_spec: str | None = None  # the validated --bci spec (brain, shared, blend)
    zenoh_task: Any = None  # gcs.sinks.zenoh.flight_task(...), validated
    lsl_task: Any = None  # gcs.sinks.lsl.flight_task(...) for --lsl-out, validated
    report_dir: Path | None = None  # --report DIR (checked writable)
    recorder: Any = None  # gcs.app.flight_report.FlightRecorder for --report


def _check_positive(flag: str, value: Any) -> None:
    if value is not None and not (isinstance(value, (int, float)) and math.isfinite(value) and value > 0):
        raise UserError(f"{flag} {value!r}: must be a positive number")


def _require_extras(cfg: Any, status: str) -> None:
    """The optional packages the chosen features need, checked before anything connects (one line each,
    naming the extra: gcs.core.extras). The BCI adapters check their own (`--bci lsl:…`, `--bci zenoh:…`)."""
    from gcs.core.extras import require

    if cfg.rerun.mode and cfg.rerun.mode != "off":
        require("rerun", f"--rerun {cfg.rerun.mode}")
    if cfg.zenoh.endpoint:
        require("zenoh", f"--zenoh {cfg.zenoh.endpoint}")
    if status == "panel":
        require("rich", "--status panel")


def prepare(args: argparse.Namespace) -> Prepared:
    """Validate flags + config (UserError, before anything connects) and build the unopened pieces."""
    from gcs.app.config import command_filter_kwargs, config_from_args, to_flight_config

    # checks that name the flag itself, before the config merge restates them
    if args.control is not None and args.control not in CONTROLS:
        raise UserError(f"--control {args.control!r}: unknown control mode (known: {', '.join(CONTROLS)})")
    if args.track is not None and args.track not in TRACKS:
        raise UserError(f"--track {args.track!r}: unknown track (known: {', '.join(TRACKS)})")
    for flag, value, choices in (
        ("--link-policy", args.link_policy, ("resume", "abort")),
        ("--on-signal", args.on_signal, ("land", "hold")),
        ("--preflight", args.preflight, ("warn", "require", "off")),
        ("--autopilot-fence", args.autopilot_fence, ("on", "off")),
        ("--radio-adapt", getattr(args, "radio_adapt", None), ("on", "off")),
    ):
        if value is not None and value not in choices:
            raise UserError(f"{flag} {value!r}: expected {' or '.join(choices)}")
    if isinstance(args.autopilot_fence, str):
        args.autopilot_fence = args.autopilot_fence == "on"
    if isinstance(getattr(args, "radio_adapt", None), str):
        args.radio_adapt = args.radio_adapt == "on"
    for flag, value in (
        ("--altitude", args.altitude),
        ("--speed", args.speed),
        ("--speedup", None if args.speedup == "auto" else args.speedup),
        ("--stream-rate", args.stream_rate),
        ("--heartbeat-timeout", args.heartbeat_timeout),
        ("--duration", args.duration),
    ):
        _check_positive(flag, value)
    if args.link_budget is not None and not (math.isfinite(args.link_budget) and args.link_budget > 0):
        raise UserError(f"--link-budget {args.link_budget!r}: must be a positive number of bytes/s")
    if args.laps is not None and args.laps < 1:
        raise UserError(f"--laps {args.laps}: must be >= 1")
    if args.sysid is not None and not 1 <= args.sysid <= 255:
        raise UserError(f"--sysid {args.sysid}: must be 1..255")
    if args.connect is not None:
        from gcs.link.urls import vehicle_url

        vehicle_url(args.connect)

    keys = _flag_keys()
    if args.altitude is not None:
        # documented (docs/safety.md): --altitude raises the ceiling to at least altitude + 5 m, up to 120 m
        if args.altitude > MAX_ALTITUDE_M:
            raise UserError(f"--altitude {args.altitude:g}: above {MAX_ALTITUDE_M:g} m")
        from gcs.app.config import load_config

        ceiling = load_config(getattr(args, "config", None)).safety.max_alt_m
        args = argparse.Namespace(**vars(args), fly_ceiling=max(ceiling, args.altitude + 5.0))
        keys["fly_ceiling"] = "safety.max_alt_m"
    cfg = config_from_args(args, keys)
    _require_extras(cfg, getattr(args, "status", "auto"))

    from gcs.flight.streamer import MIN_RATE_HZ, SPTLN_FRAME_BYTES
    from gcs.link.transport import parse_url

    if args.connect is None and parse_url(cfg.connection.url).kind == "tcpin":
        raise UserError(f"[connection] url = {cfg.connection.url!r}: the GCS connects to the vehicle; use tcp:")
    outs, out_policy = _outs(args)
    budget = cfg.streamer.link_budget_b_s
    if budget is not None and outs:
        from gcs.link.share import OUT_BUDGET_B_S

        budget -= len(outs) * OUT_BUDGET_B_S
    if budget is not None and budget / SPTLN_FRAME_BYTES < MIN_RATE_HZ:
        shared = f" less {len(outs)} --out client(s) at {OUT_BUDGET_HELP} B/s each" if outs else ""
        raise UserError(
            f"--link-budget {cfg.streamer.link_budget_b_s:g}{shared}: allows under {MIN_RATE_HZ:g} setpoints/s "
            f"({SPTLN_FRAME_BYTES} B each); PX4 leaves offboard below that"
        )
    if cfg.track.name == "hover" and cfg.flight.duration_s is None:
        raise UserError("--track hover needs --duration S (a hover has no end of its own)")
    for flag, path in (
        ("--tlog", cfg.flight.tlog),
        ("--summary-json", cfg.flight.summary_json),
        ("--record", cfg.flight.record),
        ("--log-file", cfg.logging.file),
    ):
        if path and not Path(path).expanduser().resolve().parent.is_dir():
            raise UserError(f"{flag} {path}: directory does not exist")

    control = cfg.flight.control
    spec = cfg.bci.spec
    if control in BCI_CONTROLS and not spec:
        raise UserError(
            f"--control {control} needs a BCI source: --bci SPEC (e.g. --bci keyboard, "
            "--bci lsl:name=NAME, --bci replay:FILE)"
        )
    if cfg.flight.record and control not in BCI_CONTROLS:
        raise UserError(
            f"--record {cfg.flight.record}: nothing to record with --control {control} "
            "(BCI commands are only read in brain, shared and blend)"
        )
    if cfg.flight.record:
        from bci_adapters.replay import kind_for

        kind_for(cfg.flight.record)  # .csv or .jsonl, else one line naming --record

    from controllers.trajectory import make_track

    try:
        track = make_track(cfg.track.name, altitude_m=cfg.track.altitude_m, **cfg.track.dims())
    except ValueError as exc:
        raise UserError(f"[track] {cfg.track.name}: {exc}") from None
    flight_config = to_flight_config(cfg)
    if outs:
        import dataclasses

        flight_config = dataclasses.replace(flight_config, outs=outs, out_policy=out_policy)

    prep = Prepared(
        config=cfg,
        flight_config=flight_config,
        control=control,
        track=track,
        record=cfg.flight.record,
        rerun_mode=cfg.rerun.mode,
        zenoh_endpoint=cfg.zenoh.endpoint,
        zenoh_vehicle=cfg.zenoh.vehicle,
        speedup=cfg.flight.speedup,
        summary_json=cfg.flight.summary_json,
        log_level=cfg.logging.level,
        log_file=cfg.logging.file,
    )
    if control != ControlMode.AUTOPILOT:
        from gcs.flight.build import SharedControlSpec

        prep.shared_control = SharedControlSpec(control, cfg.control, command_filter_kwargs(cfg))
        if control in BCI_CONTROLS:
            from bci_adapters.base import AdapterContext
            from bci_adapters.registry import validate_spec

            # the spec (and a replay file) is checked now; the flight builds the adapter on its own context
            assert spec is not None  # a BCI mode without --bci is a UserError above
            validate_spec(
                spec,
                AdapterContext(
                    track=track,
                    cruise_speed_m_s=cfg.track.speed_m_s,
                    altitude_m=cfg.track.altitude_m,
                    extra={"zenoh_endpoint": cfg.zenoh.endpoint} if cfg.zenoh.endpoint else {},
                ),
            )
            prep.bci_spec = spec
    elif spec:
        log.info("--bci %s ignored: --control %s reads no BCI commands", spec, control)
    if prep.zenoh_endpoint:
        try:
            from gcs.sinks import zenoh as bridge_zenoh
        except ImportError:
            raise UserError(
                f"--zenoh {prep.zenoh_endpoint}: the zenoh telemetry bridge (gcs.sinks.zenoh) "
                "is not available in this installation"
            ) from None
        # checks zenoh, the endpoint and the vehicle name now; the session opens when the flight starts
        prep.zenoh_task = bridge_zenoh.flight_task(prep.zenoh_endpoint, prep.zenoh_vehicle)
    if getattr(args, "signing_key", None):
        import dataclasses

        from gcs.link.signing import SigningConfig

        signing = SigningConfig.from_file(args.signing_key, allow_unsigned=bool(args.signing_allow_unsigned))
        prep.flight_config = dataclasses.replace(prep.flight_config, signing=signing)
    elif getattr(args, "signing_allow_unsigned", False):
        raise UserError("--signing-allow-unsigned needs --signing-key FILE")
    if getattr(args, "report", None):
        from gcs.app.flight_report import FlightRecorder, check_report_dir

        prep.report_dir = check_report_dir(args.report)
        prep.recorder = FlightRecorder()
    lsl_out = getattr(args, "lsl_out", None)
    if lsl_out is not None:
        from gcs.sinks import lsl as lsl_sink

        # checks pylsl and the name now; the outlets open when the flight starts
        prep.lsl_task = lsl_sink.flight_task(lsl_out, state_hz=cfg.connection.telemetry_hz)
    return prep


def _outs(args: argparse.Namespace) -> tuple[tuple[str, ...], str]:
    """`--out URL`s (each checked: one line naming it) and `--out-policy` (watch by default)."""
    urls = tuple(getattr(args, "out", None) or ())
    policy = getattr(args, "out_policy", None)
    if policy is not None and policy not in ("watch", "full"):
        raise UserError(f"--out-policy {policy!r}: expected watch or full")
    if policy is not None and not urls:
        raise UserError("--out-policy needs --out URL (the programs sharing the link)")
    if urls:
        from gcs.link.share import parse_out

        for url in urls:
            parse_out(url)
        if len(set(urls)) < len(urls):
            raise UserError(f"--out: a URL given twice ({', '.join(urls)})")
    return urls, policy or "watch"


def observer_tasks(prep: Prepared, view: Any = None, sink: Any = None) -> list:
    """The flight's observer tasks for `prep`: status, Rerun, zenoh bridge, LSL outlets."""
    tasks: list = []
    if view is not None:
        from gcs.sinks import status

        tasks.append(status.flight_task(view))
    if sink is not None:
        from gcs.sinks import rerun as viz

        tasks.append(viz.flight_task(sink))
    if prep.zenoh_task is not None:
        tasks.append(prep.zenoh_task)
    if prep.lsl_task is not None:
        tasks.append(prep.lsl_task)
    if prep.recorder is not None:
        tasks.append(prep.recorder.task())
    return tasks


def build_prepared(
    prep: Prepared, *, connect: Any = None, view: Any = None, sink: Any = None, tasks: Sequence[Any] = ()
) -> Any:
    """The prepared flight, built by `gcs.flight.build.build_flight` (nothing opened yet). `connect` overrides
    the link (e.g. a LoopbackEnd); `tasks` are more observers of the flight's `FlightFeed`."""
    import dataclasses

    from gcs.flight.build import BciSpec, build_flight
    from gcs.flight.topics import FlightPhase

    config = prep.flight_config if connect is None else dataclasses.replace(prep.flight_config, connect=connect)
    bci = None
    if prep.bci_spec is not None:
        from bci_adapters.registry import open_adapter

        recorder = None
        if prep.record:
            from bci_adapters.replay import ReplayWriter

            recorder = ReplayWriter(prep.record)
        spec = prep.bci_spec
        bci = BciSpec(
            adapter=lambda context: open_adapter(spec, context),
            recorder=recorder,
            start_phase=FlightPhase.TRACK,
            entered=True,
            zenoh_endpoint=prep.zenoh_endpoint,
        )
    return build_flight(config, prep.shared_control, bci=bci, tasks=[*observer_tasks(prep, view, sink), *tasks])


async def fly_prepared(
    prep: Prepared, flight: Any, *, handle_signals: bool = False, stop_keys_fd: int | None = None
) -> Any:
    """Fly `flight` (from `build_prepared`) on the running loop: the BCI source is opened first. Returns
    `(FlightResult, summary dict)`. `stop_keys_fd`: a terminal whose e / K K are the stop buttons (the live
    status panel's, when the BCI is not the keyboard on that terminal)."""
    import contextlib

    from gcs.core.errors import FlightError

    uninstall = flight.abort.install_signal_handlers() if handle_signals else (lambda: None)
    try:
        async with contextlib.AsyncExitStack() as stack:
            if stop_keys_fd is not None:
                from bci_adapters.keyboard import KeyboardAdapter

                keys = KeyboardAdapter(stop_keys_fd, stop_only=True, stop_button=flight.abort.press, source="panel")
                await stack.enter_async_context(keys)
            if flight.bci is not None:
                # the BCI source first (an LSL resolve, a terminal, a zenoh session): a source that is
                # not there ends the command before the vehicle link opens, let alone arms
                try:
                    await stack.enter_async_context(flight.bci.adapter)
                except UserError as exc:
                    raise FlightError(f"BCI source {flight.bci.source}: {exc}") from None
            result = await flight.run()
    finally:
        uninstall()
    summary = result.summary()
    if prep.shared_control is not None:
        summary.update(flight.control.controller.summary_fields())
        result.bci_commands_received = summary["bci_commands_received"]
        result.bci_authority_fraction = summary["bci_authority_fraction"]
        result.switches = summary["switches"]
    return result, summary


def _panel_stop_keys_fd(prep: Prepared, view: Any) -> int | None:
    """stdin, when the live panel is drawn on a terminal and no keyboard BCI reads stdin: its e / K K are then
    the stop buttons (a keyboard BCI on stdin has them already)."""
    if view is None or not view.is_tty or sys.stdin is None or not sys.stdin.isatty() or _keyboard_on_stdin(prep):
        return None
    return sys.stdin.fileno()


def _keyboard_on_stdin(prep: Prepared) -> bool:
    spec = prep.bci_spec or ""
    return spec.split(":", 1)[0].strip() == "keyboard" and "tty=" not in spec


def _status_view(args: argparse.Namespace, prep: Prepared, console: Any) -> Any:
    from gcs.sinks.status import StatusView

    mode = getattr(args, "status", "auto")
    if mode == "off":
        return None
    is_tty = {"panel": True, "lines": False}.get(mode)
    return StatusView(
        console=console,
        is_tty=is_tty,
        title=f"brainpilot fly · {prep.control}",
        link_timeout_s=prep.config.connection.link_timeout_s,
    )


def run(args: argparse.Namespace) -> int:
    from gcs.app.logsetup import setup_logging
    from gcs.core import clock

    prep = prepare(args)
    console = None
    try:
        from rich.console import Console

        console = Console()
    except ImportError:  # pragma: no cover - rich is a dependency
        pass
    view = _status_view(args, prep, console)
    setup_logging(
        args,
        console if view is not None and view.is_tty else None,
        default_level=prep.log_level,
        log_file=prep.log_file,
    )
    sink = None
    if prep.rerun_mode and prep.rerun_mode != "off":
        from gcs.app.config import rerun_kwargs
        from gcs.sinks import rerun as viz

        sink = viz.RerunSink(**rerun_kwargs(prep.config))
    try:
        if view is not None:
            view.start()

        if prep.summary_json:  # what a killed flight leaves behind says where its partial files are
            write_summary(prep.summary_json, partial_summary(prep))
        keys_fd = _panel_stop_keys_fd(prep, view)
        if view is not None and view.is_tty and (keys_fd is not None or _keyboard_on_stdin(prep)):
            view.title += " · e e-stop · K K kill"

        async def main() -> Any:
            flight = build_prepared(prep, view=view, sink=sink)
            return await fly_prepared(prep, flight, handle_signals=True, stop_keys_fd=keys_fd)

        result, summary = clock.run(main(), speedup=prep.speedup)
    finally:
        if view is not None:
            view.stop()
        if sink is not None:
            sink.close()
    if prep.summary_json:
        write_summary(prep.summary_json, {**summary, "partial": False, "files": output_files(prep)})
    for url, out in (summary.get("out") or {}).items():  # fly --out: what each client got and what was refused
        refused = ", ".join(f"{n} {name}" for name, n in out["refused_by_message"].items())
        print(
            f"brainpilot fly: --out {url}: {out['to_client']} frames to it, {out['from_client']} from it, "
            f"{out['forwarded']} forwarded, {out['refused']} refused{f' ({refused})' if refused else ''}",
            file=sys.stderr,
        )
    if prep.report_dir is not None:
        from gcs.app.flight_report import write_report

        written = write_report(prep.recorder, summary, prep.report_dir, prep.bci_spec)
        print(f"brainpilot fly: report in {prep.report_dir} ({len(written)} files)", file=sys.stderr)
    if result.completed:
        ct = summary["rms_cross_track_m"]
        extra = ""
        if prep.control in BCI_CONTROLS:
            extra = (
                f", {summary['bci_commands_received']} BCI commands, brain authority "
                f"{summary['bci_authority_fraction']:.0%}, {summary['switches']} switches"
            )
        print(
            f"brainpilot fly: completed {prep.config.track.name} ({result.laps} lap(s), {result.duration_s:.1f} s, "
            f"RMS cross-track {ct:.2f} m{extra})"
            if ct is not None
            else "brainpilot fly: completed"
        )
        return 0
    print(f"brainpilot fly: {result.exit_reason}", file=sys.stderr)
    return exit_code(result)


def output_files(prep: Prepared) -> dict[str, str | None]:
    """The files this flight writes as it goes (each flushed as it is written; see docs/reliability.md)."""
    rerun = prep.rerun_mode or ""
    saved = next((part[5:] for part in rerun.split("+") if part.startswith("save=")), None)
    tlog = prep.flight_config.tlog
    return {
        "tlog": None if tlog is None else str(tlog),
        "record": prep.record,
        "log": prep.log_file,
        "rerun": saved,
    }


def partial_summary(prep: Prepared) -> dict[str, Any]:
    """The summary written before take-off and replaced by the real one at the end: if it is still there, the
    process died mid-flight (SIGKILL, power) and `files` says where what was written until then is."""
    from gcs.flight.metrics import FlightResult

    data = FlightResult(control=prep.control, track=prep.config.track.name).summary()
    data["exit_reason"] = "flight did not finish: brainpilot fly was killed or crashed; the files hold it up to then"
    return {**data, "partial": True, "files": output_files(prep)}


def write_summary(path: str | Path, data: dict[str, Any]) -> None:
    """Atomically (a temporary file renamed over it): a reader never sees half a summary."""
    import os

    target = Path(path)
    tmp = target.with_name(target.name + ".tmp")
    tmp.write_text(json.dumps(data, indent=2) + "\n")
    os.replace(tmp, target)


def exit_code(result: Any) -> int:
    """`brainpilot fly`'s exit code for a flight's result: 0 completed, 3 the pilot took over, 1 otherwise."""
    from gcs.flight.supervision import PILOT_TOOK_OVER

    if result.completed:
        return 0
    return EXIT_TAKEOVER if result.exit_reason.startswith(PILOT_TOOK_OVER) else 1
