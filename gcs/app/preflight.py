"""`brainpilot preflight --connect URL`: connect without arming and print one table of what a BCI flight needs
from the vehicle — pass / warn / fail, the value found, the value recommended, why.

```
brainpilot preflight --connect udpin:0.0.0.0:14540                    # the table; exit 0 only if nothing fails
brainpilot preflight --connect tcp:127.0.0.1:5760 --bci lsl:name=EEG   # + the BCI source row
brainpilot preflight --json                                           # the same as one JSON object
brainpilot preflight --fix [--yes]                                    # set the recommended values, then re-audit
```
The rules are `gcs.vehicle.preflight` (pure), the gathering `gcs.vehicle.preflight_probe`; recommended values
come from the effective configuration (`--config FILE`: brainpilot's fence, ceiling, setpoint rate, stale
limit, `--sysid`), as `brainpilot fly` would fly it (`gcs.flight.flight.preflight_targets`). `--fix` shows the
changes (NAME old -> new) and asks `apply N changes? [y/N]` on a terminal; with no terminal and no `--yes` it
changes nothing (exit 2). Nothing here arms or changes a mode. Exit codes: 0 nothing fails, 1 something fails
(or the vehicle did not answer / refused a write), 2 usage.
"""

from __future__ import annotations

import argparse
import asyncio
import contextlib
import json
import math
import sys
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from typing import IO, Any

from gcs.app.config import Config
from gcs.core.errors import FlightError, UserError

BCI_WINDOW_S = 2.0  # listen to the BCI source this long for its rate and age
EXIT_FAIL = 1


def configure(parser: argparse.ArgumentParser) -> None:
    d = Config()
    parser.epilog = (
        "Recommended values follow the configuration (--config FILE: [safety] fence and ceiling, [streamer] rate "
        "and stale limit, the GCS sysid). Exit codes: 0 nothing fails, 1 something fails or the vehicle did not "
        "answer, 2 usage (also --fix without a terminal and without --yes: nothing is changed)."
    )
    parser.add_argument(
        "--connect",
        metavar="URL",
        default=None,
        help=f"vehicle link, as for `brainpilot fly` [{d.connection.url}]",
    )
    parser.add_argument("--config", metavar="FILE", default=None, help="configuration file (TOML), as for fly")
    parser.add_argument(
        "--sysid", type=int, default=None, metavar="N", help=f"our MAVLink sysid [{d.connection.sysid}]"
    )
    parser.add_argument(
        "--timeout",
        type=float,
        default=None,
        metavar="S",
        help=f"give up when no vehicle heartbeat arrives in S s [{d.connection.heartbeat_timeout_s:g}]",
    )
    parser.add_argument(
        "--wait",
        type=float,
        default=10.0,
        metavar="S",
        help="let a vehicle that just booted settle this long at most (estimator, home, pre-arm) [%(default)g]",
    )
    parser.add_argument("--bci", metavar="SPEC", default=None, help="also check this BCI source (as fly's --bci)")
    parser.add_argument("--json", action="store_true", help="print one JSON object instead of the table")
    parser.add_argument(
        "--fix",
        action="store_true",
        help="set the recommended values of the failing (and warned) parameters, then audit again",
    )
    parser.add_argument("--yes", action="store_true", help="with --fix: do not ask")


def run(args: argparse.Namespace) -> int:
    from gcs.core import clock

    prep = check(args)
    return clock.run(run_async(args, prep))


@dataclass(frozen=True, slots=True)
class _Prep:
    """The validated command: the effective config and what the flight it describes needs of the vehicle."""

    config: Any  # gcs.app.config.Config
    targets: Any  # gcs.vehicle.preflight.Targets


def check(args: argparse.Namespace) -> _Prep:
    """Validate flags, config and the --bci spec (UserError) before anything connects."""
    from gcs.app.config import config_from_args, to_flight_config
    from gcs.flight.flight import preflight_targets

    if args.sysid is not None and not 1 <= args.sysid <= 255:
        raise UserError(f"--sysid {args.sysid}: must be 1..255")
    for flag, value in (("--timeout", args.timeout), ("--wait", args.wait)):
        if value is not None and not (math.isfinite(value) and value > 0):
            raise UserError(f"{flag} {value!r}: must be a positive number of seconds")
    if args.yes and not args.fix:
        raise UserError("--yes only goes with --fix")
    if args.connect is not None:
        from gcs.link.urls import vehicle_url

        vehicle_url(args.connect)
    keys = {"connect": "connection.url", "sysid": "connection.sysid", "bci": "bci.spec"}
    cfg = config_from_args(args, keys)
    if args.bci:
        from bci_adapters.registry import validate_spec

        validate_spec(args.bci, _bci_context(cfg))
    return _Prep(cfg, preflight_targets(to_flight_config(cfg)))


def _bci_context(cfg: Any) -> Any:
    from bci_adapters.base import AdapterContext
    from controllers.trajectory import make_track

    try:
        track = make_track(cfg.track.name, altitude_m=cfg.track.altitude_m, **cfg.track.dims())
    except ValueError as exc:
        raise UserError(f"[track] {cfg.track.name}: {exc}") from None
    return AdapterContext(track=track, cruise_speed_m_s=cfg.track.speed_m_s, altitude_m=cfg.track.altitude_m)


async def probe_bci(spec: str, context: Any, window_s: float = BCI_WINDOW_S) -> Any:
    """Open the BCI source `spec` and listen `window_s`: how many commands, the newest one's age."""
    from bci_adapters.registry import open_adapter
    from gcs.core.clock import now
    from gcs.vehicle.preflight import BciProbe

    loop = asyncio.get_running_loop()
    count = 0
    newest: float | None = None
    try:
        adapter = open_adapter(spec, context)
        async with adapter:
            t0 = loop.time()

            async def listen() -> None:
                nonlocal count, newest
                async for cmd in adapter.commands():
                    count += 1
                    newest = cmd.t_s

            with contextlib.suppress(TimeoutError):
                async with asyncio.timeout(window_s):
                    await listen()
            window = loop.time() - t0
    except (UserError, FlightError, OSError, RuntimeError) as exc:  # not there, no terminal, no device
        return BciProbe(spec, error=str(exc) or type(exc).__name__)
    return BciProbe(spec, count, window, None if newest is None else now() - newest)


async def run_async(
    args: argparse.Namespace,
    prep: _Prep | None = None,
    *,
    connect: Any = None,
    out: IO[str] | None = None,
    err: IO[str] | None = None,
    tty: bool | None = None,
    ask: Callable[[str], str] | None = None,
) -> int:
    """The audit on a connected vehicle. `connect`: a transport or URL instead of --connect (tests pass a
    loopback end); `tty`/`ask`: whether stdin is a terminal and how to ask on it (default: sys.stdin, input)."""
    from gcs.vehicle.session import connected_session

    prep = prep or check(args)
    out = out or sys.stdout
    err = err or sys.stderr
    cfg = prep.config
    target = connect if connect is not None else cfg.connection.url
    timeout_s = args.timeout if args.timeout is not None else cfg.connection.heartbeat_timeout_s
    from gcs.app.config import to_flight_config

    session_config = to_flight_config(cfg).session
    async with connected_session(
        target,
        sysid=cfg.connection.sysid,
        compid=cfg.connection.compid,
        timeout_s=timeout_s,
        config=session_config,
    ) as session:
        bci = None
        if args.bci:  # after the heartbeat: an adapter that watches the vehicle (sim) sees it
            context = _bci_context(cfg)
            context.state = lambda: session.state
            bci = await probe_bci(args.bci, context)
        return await _Audit(session, prep, args, bci, out, err, tty, ask).run()


class _Audit:
    def __init__(
        self,
        session: Any,
        prep: _Prep,
        args: argparse.Namespace,
        bci: Any,
        out: IO[str],
        err: IO[str],
        tty: bool | None,
        ask: Callable[[str], str] | None,
    ) -> None:
        self.session, self.prep, self.args, self.bci = session, prep, args, bci
        self.out, self.err = out, err
        self.tty = tty if tty is not None else bool(getattr(sys.stdin, "isatty", lambda: False)())
        self.ask = ask or input

    async def _audit(self) -> tuple[Any, list[Any]]:
        from gcs.vehicle import preflight
        from gcs.vehicle.preflight_probe import gather

        gathered = await gather(self.session, self.args.wait, self.bci)
        return gathered, preflight.audit(gathered.values(), gathered.snapshot, self.prep.targets)

    async def run(self) -> int:
        from gcs.vehicle import preflight

        gathered, checks = await self._audit()
        applied: list[tuple[Any, Any]] = []
        if self.args.fix:
            todo = preflight.fixes(checks)
            if not self.args.json:
                self._table(checks)
            if todo and self.session.armed:
                raise FlightError(f"vehicle {self.session.target_system} is armed: --fix changes nothing in flight")
            if not todo:
                print("preflight: nothing --fix can set", file=self.err)
            else:
                self._show_fixes(todo)
                if not await self._confirmed(len(todo)):
                    print("preflight: not confirmed, nothing changed", file=self.err)
                    return EXIT_FAIL
                applied = await self._apply(gathered, todo)
                gathered, checks = await self._audit()
                if not self.args.json:
                    print("after --fix:", file=self.out)
        if self.args.json:
            print(json.dumps(self._json(checks, applied), indent=2), file=self.out)
        elif not (self.args.fix and not applied):
            self._table(checks)
        refused = [c.param for c, echo in applied if echo is None or not _same(echo.value, c.fix_value, echo.ptype)]
        if refused:
            raise FlightError(f"the vehicle did not take {', '.join(refused)}")
        failing = preflight.failed(checks)
        print(
            f"preflight: {preflight.summary(checks)}" + (" (fix the failing checks)" if failing else ""), file=self.err
        )
        return EXIT_FAIL if failing else 0

    def _show_fixes(self, todo: Sequence[Any]) -> None:
        from gcs.app.param_files import format_value

        print(f"--fix would set {len(todo)} parameter(s):", file=self.err)
        for c in todo:
            print(
                f"  {c.param} {format_value(c.found_value or 0.0, 9)} -> {format_value(c.fix_value, 9)}", file=self.err
            )

    async def _confirmed(self, n: int) -> bool:
        if self.args.yes:
            return True
        if not self.tty:
            raise UserError(f"--fix: stdin is not a terminal: give --yes to apply the {n} change(s); nothing changed")
        loop = asyncio.get_running_loop()
        answer = await loop.run_in_executor(None, self.ask, f"apply {n} change(s)? [y/N] ")
        return answer.strip().lower() in ("y", "yes")

    async def _apply(self, gathered: Any, todo: Sequence[Any]) -> list[tuple[Any, Any]]:
        from gcs.app.param_files import format_value
        from gcs.vehicle.preflight_probe import apply_fixes

        applied = await apply_fixes(self.session, gathered.params, todo)
        for c, echo in applied:
            new = "no echo" if echo is None else format_value(echo.value, echo.ptype)
            print(f"{c.param}: {format_value(c.found_value or 0.0, 9)} -> {new}", file=self.err)
        return applied

    def _table(self, checks: Sequence[Any]) -> None:
        s = self.session
        name = getattr(s.autopilot, "value", "generic")
        ap = {"px4": "PX4", "ardupilot": "ArduPilot"}.get(name, name)
        print(
            f"preflight: {ap} vehicle {s.target_system} ({s.mode}, {'armed' if s.armed else 'disarmed'})", file=self.out
        )
        rows = [("STATUS", "CHECK", "FOUND", "RECOMMENDED", "WHY")]
        rows += [(c.status.upper(), c.name, c.found, c.recommended, c.why) for c in checks]
        widths = [max(len(r[i]) for r in rows) for i in range(4)]
        for r in rows:
            print("  ".join(cell.ljust(w) for cell, w in zip(r[:4], widths)) + "  " + r[4], file=self.out)

    def _json(self, checks: Sequence[Any], applied: Sequence[tuple[Any, Any]]) -> dict:
        from gcs.vehicle import preflight

        s = self.session
        counts = {str(st): sum(1 for c in checks if c.status == st) for st in preflight.Status}
        return {
            "autopilot": getattr(s.autopilot, "value", "generic"),
            "vehicle": s.target_system,
            "ok": not preflight.failed(checks),
            "counts": counts,
            "checks": [
                {
                    "name": c.name,
                    "status": str(c.status),
                    "found": c.found,
                    "recommended": c.recommended,
                    "why": c.why,
                    "hard": c.hard,
                    "param": c.param,
                    "fix_value": c.fix_value,
                }
                for c in checks
            ],
            "fixed": [
                {"name": c.param, "old": c.found_value, "new": None if echo is None else echo.value}
                for c, echo in applied
            ],
        }


def _same(a: float, b: float | None, ptype: int) -> bool:
    from gcs.app.param import same_value

    return b is not None and same_value(a, b, ptype)
