"""`brainpilot param`: list, get, set, save, load and diff autopilot parameters over MAVLink.

```
brainpilot param --connect udpin:0.0.0.0:14540 list                # NAME VALUE lines on stdout
brainpilot param get SYSID_THISMAV MPC_XY_VEL_MAX                  # one line each
brainpilot param set MPC_XY_VEL_MAX 8                              # confirmed by the vehicle's PARAM_VALUE echo
brainpilot param save vehicle.parm | load vehicle.params | diff FILE
```
Files: `.parm` (MAVProxy / Mission Planner) or `.params` (QGroundControl), by suffix (`gcs.app.param_files`).
The protocol is `gcs.link.params`; this module waits for the vehicle's heartbeat (its sysid, compid and
whether it is PX4, which encodes integers byte-wise), runs one action and prints. Exit codes: 0 done, 1 the
vehicle did not answer (or refused a write), 2 usage or input (unknown parameter, a value the type cannot
hold, a malformed file: FILE:LINE).
"""

from __future__ import annotations

import argparse
import asyncio
import math
import os
import struct
import sys
from collections.abc import Sequence
from typing import IO, Any

from gcs.app.config import Config
from gcs.core.errors import FlightError, UserError

ACTIONS = ("list", "get", "set", "save", "load", "diff")
REQUEST_TIMEOUT_S = 1.0  # per try of one request / quiet time of the list stream
REQUEST_TRIES = 5
_INT_RANGE = {
    1: (0, 2**8 - 1),
    2: (-(2**7), 2**7 - 1),
    3: (0, 2**16 - 1),
    4: (-(2**15), 2**15 - 1),
    5: (0, 2**32 - 1),
    6: (-(2**31), 2**31 - 1),
    7: (0, 2**64 - 1),
    8: (-(2**63), 2**63 - 1),
}


def configure(parser: argparse.ArgumentParser) -> None:
    d = Config()
    parser.epilog = (
        "FILE: .params is QGroundControl's tab-separated format, anything else MAVProxy/Mission Planner .parm "
        "(NAME VALUE lines). Exit codes: 0 done, 1 the vehicle did not answer or refused a write, "
        "2 usage or input error."
    )
    parser.add_argument(
        "--connect",
        metavar="URL",
        default=None,
        help="vehicle link, as for `brainpilot fly`: udpin:H:P, udpout:H:P, tcp:H:P, DEVICE,BAUD, "
        f"udpin://H:P, tcp://H:P, serial://DEV:BAUD [{d.connection.url}]",
    )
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
    parser.add_argument("action", choices=ACTIONS, help="list | get NAME... | set NAME VALUE | save/load/diff FILE")
    parser.add_argument("operands", nargs="*", metavar="ARG", help="parameter names, NAME VALUE, or FILE")


def run(args: argparse.Namespace) -> int:
    from gcs.core import clock

    check(args)
    try:
        return clock.run(run_async(args))
    except BrokenPipeError:  # `brainpilot param list | head`: the reader is gone, nothing more to say
        os.dup2(os.open(os.devnull, os.O_WRONLY), sys.stdout.fileno())
        return 0


def check(args: argparse.Namespace) -> None:
    """Validate flags and operands (UserError) before anything connects; parses a load/diff FILE."""
    if not 1 <= args.sysid <= 255:
        raise UserError(f"--sysid {args.sysid}: must be 1..255")
    if not (math.isfinite(args.timeout) and args.timeout > 0):
        raise UserError(f"--timeout {args.timeout!r}: must be a positive number of seconds")
    if args.connect is not None:
        from gcs.link.urls import vehicle_url

        vehicle_url(args.connect)
    n = len(args.operands)
    wanted = {"list": n == 0, "get": n >= 1, "set": n == 2, "save": n == 1, "load": n == 1, "diff": n == 1}
    if not wanted[args.action]:
        usage = {"list": "list", "get": "get NAME...", "set": "set NAME VALUE"}.get(args.action, f"{args.action} FILE")
        raise UserError(f"usage: brainpilot param {usage}")
    if args.action == "set":
        from gcs.app.param_files import parse_value

        args.value = parse_value(args.operands[1], f"set {args.operands[0]}")
    if args.action in ("load", "diff"):
        from gcs.app.param_files import load

        args.file_params = load(args.operands[0])


async def run_async(
    args: argparse.Namespace, *, connect: Any = None, out: IO[str] | None = None, err: IO[str] | None = None
) -> int:
    """The action on a connected vehicle. `connect`: a transport or URL instead of --connect (tests pass a
    loopback end). `check(args)` must have run."""
    from gcs.link.params import vehicle_link

    out = out or sys.stdout
    err = err or sys.stderr
    d = Config()
    target = connect if connect is not None else (args.connect or d.connection.url)
    async with vehicle_link(target, sysid=args.sysid, compid=d.connection.compid, timeout_s=args.timeout) as v:
        link, ts, tc, px4 = v
        return await _Action(link, ts, tc, px4, out=out, err=err).run(args)


def same_value(a: float, b: float, ptype: int) -> bool:
    """Equal as the vehicle stores them (float32 for REAL32)."""
    if ptype == 9:
        return _f32(a) == _f32(b)
    return a == b


def _f32(x: float) -> float:
    try:
        return float(struct.unpack("<f", struct.pack("<f", x))[0])
    except OverflowError:
        return math.copysign(math.inf, x)


def checked_value(name: str, value: float, ptype: int, where: str) -> float:
    """`value` as parameter `name` of MAV_PARAM_TYPE `ptype` can hold it, else UserError."""
    if ptype in _INT_RANGE:
        lo, hi = _INT_RANGE[ptype]
        if not value.is_integer():
            raise UserError(f"{where}: {name} is an integer parameter; {value:g} is not an integer")
        if not lo <= value <= hi:
            raise UserError(f"{where}: {name} = {value:g} is out of its type's range {lo}..{hi}")
        return value
    if math.isinf(_f32(value)):
        raise UserError(f"{where}: {name} = {value:g} does not fit a 32-bit float")
    return value


class _Action:
    def __init__(self, link: Any, sysid: int, compid: int, px4: bool, *, out: IO[str], err: IO[str]) -> None:
        self.link, self.sysid, self.compid, self.px4 = link, sysid, compid, px4
        self.out, self.err = out, err
        self.kw: dict[str, Any] = dict(bytewise=px4, timeout_s=REQUEST_TIMEOUT_S, tries=REQUEST_TRIES)

    async def run(self, args: argparse.Namespace) -> int:
        action = args.action
        if action == "list":
            self._print_rows(await self._read_all())
        elif action == "get":
            self._print_rows([await self._read_one(name, "get") for name in args.operands], sort=False)
        elif action == "set":
            await self._set(args.operands[0], args.value)
        elif action == "save":
            await self._save(args.operands[0])
        elif action == "load":
            await self._load(args.operands[0], args.file_params)
        else:
            self._diff(args.operands[0], args.file_params, await self._read_all())
        return 0

    # -- reads ----------------------------------------------------------------------------------------------
    async def _read_all(self) -> list[Any]:
        from gcs.link.params import read_all

        loop = asyncio.get_running_loop()
        started = loop.time()
        tty = bool(getattr(self.err, "isatty", lambda: False)())
        shown = [-1.0]

        def progress(received: int, count: int) -> None:
            now = loop.time()
            if tty and (now - shown[0] >= 0.1 or received == count):
                shown[0] = now
                print(f"\rparam: {received}/{count} parameters", end="", file=self.err, flush=True)

        params = await read_all(self.link, self.sysid, self.compid, progress=progress, **self.kw)
        if tty:
            print(file=self.err)
        if params is None:
            raise FlightError(f"vehicle {self.sysid} did not send its parameter list")
        print(f"param: {len(params)} parameters in {loop.time() - started:.1f} s", file=self.err)
        return params

    async def _read_one(self, name: str, what: str) -> Any:
        from gcs.link.params import read_one

        self._check_name(name, what)
        param = await read_one(self.link, self.sysid, self.compid, name, **self.kw)
        if param is None:
            raise UserError(f"{what} {name}: unknown parameter (vehicle {self.sysid} does not answer for it)")
        return param

    @staticmethod
    def _check_name(name: str, what: str) -> None:
        if not name or len(name) > 16 or not name.isascii() or not name.isprintable():
            raise UserError(f"{what} {name!r}: not a parameter name (at most 16 ASCII characters)")

    # -- writes ---------------------------------------------------------------------------------------------
    async def _write(self, name: str, value: float, ptype: int) -> Any:
        from gcs.link.params import write_param

        echo = await write_param(self.link, self.sysid, self.compid, name, value, ptype, **self.kw)
        if echo is None:
            raise FlightError(f"set {name}: no PARAM_VALUE echo from vehicle {self.sysid}")
        return echo

    async def _set(self, name: str, value: float) -> None:
        current = await self._read_one(name, "set")
        value = checked_value(name, value, current.ptype, "set")
        echo = await self._write(name, value, current.ptype)
        self._print_rows([echo])
        if not same_value(echo.value, value, current.ptype):
            raise FlightError(f"set {name}: the vehicle kept {_fmt(echo)} (asked for {value:g})")

    async def _save(self, path: str) -> None:
        from gcs.app import param_files

        params = await self._read_all()
        autopilot = "PX4" if self.px4 else "ArduPilot"
        header = f"{autopilot} vehicle {self.sysid}, {len(params)} parameters, saved by brainpilot param"
        param_files.save(path, params, sysid=self.sysid, compid=self.compid, header=header)
        print(f"param: saved {len(params)} parameters to {path}", file=self.err)

    async def _load(self, path: str, wanted: Sequence[Any]) -> None:
        vehicle = {p.name: p for p in await self._read_all()}
        todo = []
        for fp in wanted:  # everything checked before the first write
            have = vehicle.get(fp.name)
            if have is None:
                raise UserError(f"{path}:{fp.line}: unknown parameter {fp.name} (not on vehicle {self.sysid})")
            value = checked_value(fp.name, fp.value, have.ptype, f"{path}:{fp.line}")
            if not same_value(have.value, value, have.ptype):
                todo.append((fp, have, value))
        refused = []
        for fp, have, value in todo:
            echo = await self._write(fp.name, value, have.ptype)
            if same_value(echo.value, value, have.ptype):
                print(f"{fp.name}: {_fmt(have)} -> {_fmt(echo)}", file=self.out)
            else:
                refused.append(f"{fp.name} kept {_fmt(echo)}")
        print(
            f"param: loaded {path}: {len(todo) - len(refused)} changed, {len(wanted) - len(todo)} unchanged",
            file=self.err,
        )
        if refused:
            raise FlightError(f"load {path}: the vehicle refused {len(refused)}: {', '.join(refused[:5])}")

    # -- diff -----------------------------------------------------------------------------------------------
    def _diff(self, path: str, wanted: Sequence[Any], params: Sequence[Any]) -> None:
        from gcs.app.param_files import format_value

        vehicle = {p.name: p for p in params}
        differ = 0
        for fp in sorted(wanted, key=lambda f: f.name):
            have = vehicle.get(fp.name)
            if have is None:
                print(f"{fp.name}: file {format_value(fp.value, fp.ptype)}, not on the vehicle", file=self.out)
                differ += 1
            elif not same_value(have.value, fp.value, have.ptype):
                file_text = format_value(fp.value, have.ptype)
                print(f"{fp.name}: file {file_text}, vehicle {format_value(have.value, have.ptype)}", file=self.out)
                differ += 1
        print(f"param: {differ} of {len(wanted)} parameters in {path} differ from the vehicle", file=self.err)

    def _print_rows(self, params: Sequence[Any], sort: bool = True) -> None:
        rows = sorted(params, key=lambda p: p.name) if sort else params
        for p in rows:
            print(_fmt(p), file=self.out)


def _fmt(p: Any) -> str:
    from gcs.app.param_files import format_value

    return f"{p.name} {format_value(p.value, p.ptype)}"
