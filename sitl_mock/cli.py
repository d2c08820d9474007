"""`brainpilot sim` / `python -m sitl_mock`: run the bundled mock autopilot until SIGINT/SIGTERM.

Owns: the command's flags, their validation (one line naming the flag, exit 2), the startup line naming the
endpoints, and one log line per mode change, arming and failsafe. Must not: contain vehicle logic (runner,
endpoint, autopilot do).
"""

from __future__ import annotations

import argparse
import asyncio
import math
import signal
import sys

from gcs.core.errors import UserError


def _floats(flag: str, text: str, n: int) -> tuple[float, ...]:
    parts = [p.strip() for p in text.split(",")]
    if len(parts) != n:
        raise UserError(f"{flag} {text!r}: expected {n} comma-separated numbers")
    try:
        values = tuple(float(p) for p in parts)
    except ValueError:
        raise UserError(f"{flag} {text!r}: not a number") from None
    if not all(math.isfinite(v) for v in values):
        raise UserError(f"{flag} {text!r}: values must be finite")
    return values


def _number(flag: str, value: float, lo: float, hi: float, lo_open: bool = False) -> float:
    if not math.isfinite(value) or value > hi or value < lo or (lo_open and value == lo):
        bound = f"({lo}, {hi}]" if lo_open else f"[{lo}, {hi}]"
        raise UserError(f"{flag} {value!r}: must be in {bound}")
    return value


def configure(parser: argparse.ArgumentParser) -> None:
    parser.add_argument(
        "--autopilot",
        choices=("px4", "ardupilot"),
        default="px4",
        help="personality: PX4 (heartbeat autopilot 12, streams at once on UDP) or ArduPilot "
        "(autopilot 3, sends only HEARTBEAT until streams are requested); default px4",
    )
    parser.add_argument(
        "--mavlink",
        action="append",
        metavar="URL",
        default=None,
        help="endpoint, repeatable, replaces the defaults: udpout:HOST:PORT (send first), "
        "udpin:HOST:PORT (bind, answer the last sender), tcpin:HOST:PORT (server; port 0 "
        "picks one, printed at startup), DEVICE,BAUD (serial/pty). Defaults: px4 -> "
        "udpout:127.0.0.1:14540 and udpout:127.0.0.1:14550; ardupilot -> tcpin:127.0.0.1:5760",
    )
    parser.add_argument(
        "--speedup",
        type=float,
        default=1.0,
        metavar="N",
        help="run simulated time N times faster than wall time (default 1); a GCS should use the same speedup",
    )
    parser.add_argument(
        "--home",
        metavar="LAT,LON,ALT",
        default=None,
        help="home position, degrees and metres AMSL (default: the real SITL's home, "
        "Zurich for px4, CMAC for ardupilot)",
    )
    parser.add_argument(
        "--wind", metavar="N,E,D", default="0,0,0", help="steady wind, air velocity NED in m/s (default 0,0,0)"
    )
    parser.add_argument(
        "--gust",
        type=float,
        default=None,
        metavar="M_S",
        help="gust strength, RMS m/s per horizontal axis (default: 1/3 of the --wind speed, so 0 without wind)",
    )
    parser.add_argument(
        "--loss",
        type=float,
        default=0.0,
        metavar="P",
        help="drop probability per packet, each direction, every endpoint (default 0)",
    )
    parser.add_argument(
        "--latency",
        type=float,
        default=0.0,
        metavar="S",
        help="one-way delay in simulated seconds, each direction (default 0)",
    )
    parser.add_argument(
        "--radio",
        metavar="SPEC",
        default=None,
        help="put a SiK-like telemetry radio pair between the vehicle and every endpoint (docs/radio.md): "
        "sik[:air=KBPS,ecc=on|off,baud=N,buf=B,window=S,latency=S,loss=P,fade=PER_S,fade_s=S,range=M,"
        "netid=N,status=S], e.g. sik:air=64,ecc=on,baud=57600,range=500 (defaults: SiK's, air=64, ecc off, "
        "57600 baud, 2048 B buffer, no range limit); RADIO_STATUS comes from sysid 51, compid 68",
    )
    parser.add_argument(
        "--seed", type=int, default=0, metavar="N", help="random seed for sensor noise, gusts and link loss (default 0)"
    )
    parser.add_argument(
        "--local-offset",
        metavar="N,E,D",
        default="0,0,0",
        dest="local_offset",
        help="where the vehicle sits in its own local frame (LOCAL_POSITION_NED) on the ground, "
        "m: as when it was carried after its EKF origin was set, or the baro drifted "
        "(default 0,0,0)",
    )
    parser.add_argument(
        "--boot-time",
        type=float,
        default=None,
        metavar="S",
        dest="boot_time",
        help="simulated seconds from boot until the vehicle is armable (default: the "
        "autopilot personality's own figure)",
    )
    faults = parser.add_argument_group("command faults (repeatable; commands as MAV_CMD names or numbers)")
    faults.add_argument(
        "--drop-ack",
        action="append",
        default=[],
        metavar="CMD",
        dest="drop_ack",
        help="execute CMD but never send its COMMAND_ACK (a lost downlink frame), e.g. NAV_LAND",
    )
    faults.add_argument(
        "--ignore-command",
        action="append",
        default=[],
        metavar="CMD",
        dest="ignore_command",
        help="neither execute nor acknowledge CMD (lost on the uplink every time)",
    )
    faults.add_argument(
        "--refuse-mode",
        action="append",
        default=[],
        metavar="MODE",
        dest="refuse_mode",
        help="refuse mode changes (DO_SET_MODE, SET_MODE) to MODE, e.g. AUTO.LAND or LAND",
    )
    faults.add_argument(
        "--ignore-mode",
        action="append",
        default=[],
        metavar="MODE",
        dest="ignore_mode",
        help="neither enter nor answer mode changes to MODE",
    )
    parser.add_argument(
        "--rc-script",
        metavar="T:ACTION,...",
        default=None,
        dest="rc_script",
        help="the safety pilot's simulated RC transmitter, T in simulated seconds since boot: switch=N (mode "
        "switch position 1-6: PX4 COM_FLTMODE1-6, mock defaults Position/Hold/Return/Land; ArduPilot "
        "FLTMODE1-6, mock defaults LOITER/ALT_HOLD/POSHOLD/RTL/LAND/STABILIZE), mode=NAME (the position set to "
        "that mode), sticks=R/P/T/Y (-1..1; PX4 takes over from OFFBOARD beyond COM_RC_STICK_OV when "
        "COM_RC_OVERRIDE has bit 1), center. Example: 60:mode=POSCTL,65:sticks=0/0/-0.6/0. Once used, the "
        "transmitter is on and RC_CHANNELS is sent",
    )
    parser.add_argument(
        "--signing-key",
        metavar="FILE",
        default=None,
        dest="signing_key",
        help="the vehicle's stored MAVLink 2 signing key (64 hex digits, as brainpilot signing keygen writes): it "
        "signs everything and rejects unsigned frames except on the first --mavlink link (its USB channel) "
        "and, on PX4, as MAV_SIGN_CFG says",
    )


def _validate(args: argparse.Namespace) -> dict:
    from sitl_mock.transports import parse_vehicle_url

    speedup = _number("--speedup", args.speedup, 0.0, 1000.0, lo_open=True)
    home = None
    if args.home is not None:
        lat, lon, alt = _floats("--home", args.home, 3)
        if not -90 <= lat <= 90 or not -180 <= lon <= 180 or not -500 <= alt <= 9000:
            raise UserError(f"--home {args.home!r}: latitude -90..90, longitude -180..180, altitude -500..9000 m")
        home = (lat, lon, alt)
    wind = _floats("--wind", args.wind, 3)
    if max(abs(v) for v in wind) > 30:
        raise UserError(f"--wind {args.wind!r}: components must be within +-30 m/s")
    if args.gust is None:
        from sitl_mock.dynamics import default_gust_m_s

        gust = default_gust_m_s(wind)  # the same rule as `brainpilot experiment runway --gust`
    else:
        gust = _number("--gust", args.gust, 0.0, 20.0)
    local_offset = _floats("--local-offset", args.local_offset, 3)
    if max(abs(v) for v in local_offset) > 10000:
        raise UserError(f"--local-offset {args.local_offset!r}: components must be within +-10000 m")
    loss = _number("--loss", args.loss, 0.0, 1.0)
    latency = _number("--latency", args.latency, 0.0, 10.0)
    if args.boot_time is not None:
        _number("--boot-time", args.boot_time, 0.0, 600.0)
    if args.seed < 0:
        raise UserError(f"--seed {args.seed}: must be >= 0")
    urls = args.mavlink
    for url in urls or ():
        parse_vehicle_url(url)
    from sitl_mock.endpoint import CommandFaults, command_id

    for flag, values in (("--drop-ack", args.drop_ack), ("--ignore-command", args.ignore_command)):
        for v in values:
            try:
                command_id(v)
            except ValueError as exc:
                raise UserError(f"{flag} {v!r}: {exc}") from None
    command_faults = CommandFaults(
        drop_acks_for=set(args.drop_ack),
        ignore_commands=set(args.ignore_command),
        refuse_modes=set(args.refuse_mode),
        ignore_modes=set(args.ignore_mode),
    )
    rc_script = []
    if args.rc_script:
        from sitl_mock.autopilot.rc import parse_rc_script

        try:
            rc_script = parse_rc_script(args.rc_script)
        except ValueError as exc:
            raise UserError(f"--rc-script: {exc}") from None
    radio = None
    if args.radio:
        from sitl_mock.radio import parse_radio_spec

        radio = parse_radio_spec(args.radio)
    signing_key = None
    if args.signing_key:
        from sitl_mock.endpoint.signing import read_key_file

        try:
            signing_key = read_key_file(args.signing_key)
        except ValueError as exc:
            raise UserError(f"--signing-key {args.signing_key}: {exc}") from None
    return dict(
        radio=radio,
        signing_key=signing_key,
        speedup=speedup,
        home=home,
        wind=wind,
        gust=gust,
        loss=loss,
        latency=latency,
        urls=urls,
        local_offset=local_offset,
        command_faults=command_faults,
        rc_script=rc_script,
    )


def run(args: argparse.Namespace) -> int:
    from gcs.core.clock import make_loop

    opts = _validate(args)
    loop = make_loop(opts["speedup"])
    try:
        return loop.run_until_complete(_main(args, opts))
    finally:
        loop.close()


def _say(text: str) -> None:
    print(text, flush=True)


async def _main(args: argparse.Namespace, opts: dict) -> int:
    from sitl_mock.runner import MockVehicle

    loop = asyncio.get_running_loop()
    stop = asyncio.Event()
    for sig in (signal.SIGINT, signal.SIGTERM):
        try:
            loop.add_signal_handler(sig, stop.set)
        except (NotImplementedError, RuntimeError):
            pass

    def on_event(t_s: float, text: str) -> None:
        _say(f"sitl_mock [{t_s:9.2f} s] {text}")

    vehicle = MockVehicle(
        args.autopilot,
        opts["urls"],
        home=opts["home"],
        seed=args.seed,
        wind=opts["wind"],
        gust=opts["gust"],
        loss=opts["loss"],
        latency_s=opts["latency"],
        boot_to_armable_s=args.boot_time,
        on_event=on_event,
        local_offset_ned_m=opts["local_offset"],
        command_faults=opts["command_faults"],
        rc_script=opts["rc_script"],
        signing_key=opts["signing_key"],
        radio=opts["radio"],
    )
    await vehicle.start()
    try:
        lat, lon, alt = vehicle.home
        _say(
            f"sitl_mock: {args.autopilot} vehicle up (sysid 1, home {lat:.6f},{lon:.6f},{alt:.1f}, "
            f"speedup {opts['speedup']:g}x, seed {args.seed}); MAVLink on {' '.join(vehicle.endpoints())}"
        )
        if opts["radio"] is not None:
            _say(f"sitl_mock: radio {opts['radio'].describe()} (RADIO_STATUS from sysid 51, compid 68)")
        if opts["command_faults"]:
            _say(f"sitl_mock: command faults {opts['command_faults']}")
        waiter = asyncio.ensure_future(stop.wait())
        runner = asyncio.ensure_future(vehicle.wait())
        done, _ = await asyncio.wait({waiter, runner}, return_when=asyncio.FIRST_COMPLETED)
        waiter.cancel()
        if runner in done:
            runner.result()  # surfaces a crash of the vehicle task
        else:
            runner.cancel()
    finally:
        await vehicle.stop()
    for side, n in vehicle.radio_stats().items():
        _say(
            f"sitl_mock: radio {side}: overflows {n['overflows']} ({n['overflow_b']} B), txbuf min {n['txbuf_min']}%, "
            f"packets {n['packets_sent']} sent {n['packets_lost']} lost, rxerrors {n['rx_errors']}, fixed {n['fixed']}"
        )
    _say(f"sitl_mock: stopped after {vehicle.t_s:.1f} simulated s")
    return 0


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(
        prog="python -m sitl_mock", description="the bundled mock autopilot (same as `brainpilot sim`)"
    )
    configure(parser)
    args = parser.parse_args(argv)
    try:
        return run(args)
    except UserError as exc:
        print(f"sitl_mock: error: {exc}", file=sys.stderr)
        return exc.exit_code
    except KeyboardInterrupt:
        return 0
