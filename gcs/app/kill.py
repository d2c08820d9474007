"""`brainpilot kill --connect URL [--yes]`: the kill switch as its own command — force-disarm the vehicle now.

COMMAND_LONG MAV_CMD_COMPONENT_ARM_DISARM (param1 0, param2 21196: disarm even in the air) with its
COMMAND_ACK, confirmed by a HEARTBEAT that shows the vehicle disarmed. The vehicle falls: that is what kill
means. Without `--yes` it asks on the terminal first; with no terminal and no `--yes` it exits 2 at once.
It is the operator's explicit choice, so it is sent also while a safety pilot has the vehicle (unlike the
keyboard's kill inside a flight). Exit 0 once disarmed, 1 when the vehicle could not be disarmed.
"""

from __future__ import annotations

import argparse
import asyncio
import logging
import sys

from gcs.core.errors import FlightError, UserError

log = logging.getLogger(__name__)


def configure(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--connect", required=True, metavar="URL", help="the vehicle's MAVLink URL (as for fly)")
    parser.add_argument("--yes", action="store_true", help="do not ask: kill at once")
    parser.add_argument(
        "--timeout", type=float, default=10.0, metavar="S", help="wait this long for a heartbeat (default 10 s)"
    )
    parser.add_argument("--sysid", type=int, default=None, help="this ground station's MAVLink sysid")


def _confirm(url: str) -> bool:
    if not sys.stdin.isatty():
        raise UserError("stdin is not a terminal: give --yes to kill without asking")
    answer = input(f"KILL the vehicle at {url}? It is disarmed at once and falls. Type 'kill' to confirm: ")
    return answer.strip().lower() == "kill"


async def kill(url: str, timeout_s: float, sysid: int | None = None) -> str:
    """Force-disarm the vehicle at `url`; returns what happened (raises FlightError when it did not)."""
    from gcs.link.mavlink_link import DEFAULT_COMPID, DEFAULT_SYSID
    from gcs.vehicle.session import connected_session

    async with connected_session(
        url, sysid=sysid or DEFAULT_SYSID, compid=DEFAULT_COMPID, timeout_s=timeout_s
    ) as session:
        if not session.armed:
            return f"vehicle {session.target_system} already disarmed (mode {session.mode})"
        log.critical("KILL: force-disarming vehicle %d in %s", session.target_system, session.mode)
        await session.disarm(force=True)
        return f"vehicle {session.target_system} killed: force disarmed in {session.mode}"


def run(args: argparse.Namespace) -> int:
    if not args.yes and not _confirm(args.connect):
        print("brainpilot kill: not confirmed, nothing sent", file=sys.stderr)
        return 1
    try:
        what = asyncio.run(kill(args.connect, args.timeout, args.sysid))
    except FlightError as exc:
        print(f"brainpilot kill: FAILED: {exc}", file=sys.stderr)
        return 1
    print(f"brainpilot kill: {what}")
    return 0
