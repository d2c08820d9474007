"""`brainpilot fence`: upload, download and clear the autopilot's own geofence over MAVLink.

```
brainpilot fence --connect udpin:0.0.0.0:14540 upload [--config FILE]   # [safety]'s fence + margin, around home
brainpilot fence download [--json]                                     # what the vehicle holds
brainpilot fence clear                                                 # no fence areas any more
```
`upload` draws [safety]'s fence (enlarged by `autopilot_fence_margin_m`) around the vehicle's home
(HOME_POSITION), uploads it with the mission protocol (`mission_type` FENCE), enables it with
`autopilot_fence_action` (PX4 GF_ACTION / GF_MAX_VER_DIST; ArduPilot FENCE_ACTION / FENCE_ALT_MAX /
FENCE_TYPE / FENCE_ENABLE), reads it back and compares: what `brainpilot fly` does before arming
(gcs.flight.autopilot_fence). Exit codes: 0 done, 1 the vehicle did not answer, refused or read back
something else, 2 usage or config errors.
"""

from __future__ import annotations

import argparse
import json
import math
import sys
from typing import IO, Any

from gcs.app.config import Config
from gcs.core.errors import FlightError, UserError

ACTIONS = ("upload", "download", "clear")


def configure(parser: argparse.ArgumentParser) -> None:
    d = Config()
    parser.epilog = (
        "Exit codes: 0 done, 1 the vehicle did not answer, refused, or read back another fence, 2 usage error."
    )
    parser.add_argument(
        "--connect",
        metavar="URL",
        default=None,
        help="vehicle link, as for `brainpilot fly`: udpin:H:P, udpout:H:P, tcp:H:P, DEVICE,BAUD, "
        f"udpin://H:P, tcp://H:P, serial://DEV:BAUD [{d.connection.url}]",
    )
    parser.add_argument("--config", metavar="FILE", default=None, help="configuration file (TOML): [safety]")
    parser.add_argument(
        "--sysid", type=int, default=d.connection.sysid, metavar="N", help="our MAVLink system id [%(default)s]"
    )
    parser.add_argument(
        "--timeout",
        type=float,
        default=d.connection.heartbeat_timeout_s,
        metavar="S",
        help="give up when no vehicle heartbeat arrives in S seconds [%(default)g]",
    )
    parser.add_argument("--json", action="store_true", help="download: print the fence as JSON")
    parser.add_argument("action", choices=ACTIONS, help="upload | download | clear")


def run(args: argparse.Namespace) -> int:
    from gcs.core import clock

    check(args)
    return clock.run(run_async(args))


def check(args: argparse.Namespace) -> None:
    """Validate flags and the config (UserError) before anything connects."""
    from gcs.app.config import load_config

    if not 1 <= args.sysid <= 255:
        raise UserError(f"--sysid {args.sysid}: must be 1..255")
    if not (math.isfinite(args.timeout) and args.timeout > 0):
        raise UserError(f"--timeout {args.timeout!r}: must be a positive number of seconds")
    if args.connect is not None:
        from gcs.link.urls import vehicle_url

        vehicle_url(args.connect)
    args.loaded_config = load_config(args.config)
    if args.action == "upload" and args.loaded_config.safety.fence == "none":
        raise UserError(f"{args.config or 'config'}: [safety] fence = none: there is no fence to upload")
    if args.json and args.action != "download":
        raise UserError("--json: only for download")


def fence_json(fence: Any) -> dict[str, Any]:
    """The fence as plain JSON data (None fields for the other kind)."""
    if fence is None:
        return {"kind": "none"}
    return {
        "kind": fence.kind,
        "center_lat_lon_deg": list(fence.center_lat_lon_deg) if fence.center_lat_lon_deg else None,
        "radius_m": fence.radius_m,
        "vertices_lat_lon_deg": [list(v) for v in fence.vertices_lat_lon_deg],
        "max_alt_m": fence.max_alt_m,
    }


async def run_async(
    args: argparse.Namespace, *, connect: Any = None, out: IO[str] | None = None, err: IO[str] | None = None
) -> int:
    """The action on a connected vehicle. `connect`: a transport or URL instead of --connect (tests pass a
    loopback end). `check(args)` must have run."""
    from gcs.flight import autopilot_fence as af
    from gcs.link.codec import Autopilot
    from gcs.link.mission import read_home
    from gcs.link.params import vehicle_link
    from gcs.vehicle.fence import describe

    out = out or sys.stdout
    err = err or sys.stderr
    config: Config = args.loaded_config
    target = connect if connect is not None else (args.connect or config.connection.url)
    async with vehicle_link(target, sysid=args.sysid, compid=config.connection.compid, timeout_s=args.timeout) as v:
        link, ts, tc, px4 = v
        autopilot = Autopilot.PX4 if px4 else Autopilot.ARDUPILOT
        if args.action == "clear":
            await af.clear(link, ts, tc)
            print("fence cleared", file=err)
        elif args.action == "download":
            fence = await af.read_back(link, ts, tc, autopilot)
            if args.json:
                print(json.dumps(fence_json(fence)), file=out)
            else:
                print(describe(fence), file=out)
        else:
            home = await read_home(link, ts, tc)
            if home is None:
                raise FlightError("the vehicle reported no home position to draw the fence around")
            safety = config.safety
            fence = af.fence_for(safety, home[0], home[1])
            assert fence is not None  # check() refused fence = none
            await af.install(link, ts, tc, autopilot, fence, safety.autopilot_fence_action)
            print(describe(fence), file=out)
            print(f"uploaded, enabled ({safety.autopilot_fence_action} on breach) and read back identical", file=err)
        return 0
