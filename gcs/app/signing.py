"""`brainpilot signing keygen FILE` and `brainpilot signing setup --connect URL --key FILE --secure-link`.

keygen: a new 32-byte key (64 hex digits, mode 0600; never overwrites). setup: SETUP_SIGNING (the key and the
initial timestamp) to the vehicle, which then signs everything and (per its own policy: ArduPilot except on
its USB channel, PX4 per MAV_SIGN_CFG) rejects unsigned frames; confirmed by the vehicle's next frames arriving
signed with that key. The key travels in clear, so setup runs only over a link the user vouches for with
`--secure-link` (USB, a cable, loopback) — never over the radio by default. `fly --signing-key FILE` then signs
the flight (`gcs.link.signing`).
Must not: keep the key anywhere but the given file (and its .timestamp beside it).
"""

from __future__ import annotations

import argparse
import asyncio
import sys

from gcs.core.errors import FlightError, UserError


def configure(parser: argparse.ArgumentParser) -> None:
    sub = parser.add_subparsers(dest="signing_command", metavar="ACTION")
    sub.required = True
    k = sub.add_parser("keygen", help="write a new signing key to FILE (mode 0600)", description="new signing key")
    k.add_argument("file", metavar="FILE", help="where to write the key (refuses to overwrite)")
    s = sub.add_parser("setup", help="send the key to the vehicle (SETUP_SIGNING) over a secure link")
    s.add_argument("--connect", required=True, metavar="URL", help="the vehicle's MAVLink URL (USB or a cable)")
    s.add_argument("--key", required=True, metavar="FILE", help="the key file (brainpilot signing keygen)")
    s.add_argument(
        "--secure-link",
        action="store_true",
        help="confirm that URL is a secure link (USB, a cable, loopback): the key is sent in clear",
    )
    s.add_argument("--timeout", type=float, default=10.0, metavar="S", help="wait this long for the vehicle")
    s.add_argument("--sysid", type=int, default=None, help="this ground station's MAVLink sysid")


async def setup(url: str, key_path: str, timeout_s: float, sysid: int | None = None) -> str:
    from pymavlink.dialects.v20 import ardupilotmega as mavlink

    from gcs.link.mavlink_link import DEFAULT_COMPID, DEFAULT_SYSID
    from gcs.link.signing import SigningConfig, TimestampStore, apply
    from gcs.vehicle.session import connected_session

    config = SigningConfig.from_file(key_path)
    # unsigned until the vehicle has the key
    async with connected_session(
        url, sysid=sysid or DEFAULT_SYSID, compid=DEFAULT_COMPID, timeout_s=timeout_s
    ) as session:
        link = session.link
        timestamp = TimestampStore.beside(key_path).start()
        link.send(
            mavlink.MAVLink_setup_signing_message(
                session.target_system, session.target_component, list(config.key), timestamp
            )
        )
        apply(link.mav, config, timestamp)  # the vehicle signs from now on: its frames must verify under our key
        loop = asyncio.get_running_loop()
        deadline = loop.time() + timeout_s
        while loop.time() < deadline:
            if link.mav.signing.goodsig_count > 0:
                return f"vehicle {session.target_system} signs with the key in {key_path}"
            await asyncio.sleep(0.1)
        raise FlightError(f"vehicle {session.target_system} did not start signing with the key (SETUP_SIGNING lost?)")


def run(args: argparse.Namespace) -> int:
    from gcs.link.signing import keygen, load_key

    if args.signing_command == "keygen":
        path = keygen(args.file)
        load_key(path)
        print(f"brainpilot signing: new key in {path} (mode 600); keep it secret, back it up")
        return 0
    if not args.secure_link:
        raise UserError(
            "setup sends the key in clear: run it over a link you know is secure (USB, a cable, loopback) and "
            "confirm with --secure-link; never over the telemetry radio"
        )
    load_key(args.key)  # a bad key file is a usage error before connecting
    try:
        what = asyncio.run(setup(args.connect, args.key, args.timeout, args.sysid))
    except FlightError as exc:
        print(f"brainpilot signing: FAILED: {exc}", file=sys.stderr)
        return 1
    print(f"brainpilot signing: {what}")
    return 0
