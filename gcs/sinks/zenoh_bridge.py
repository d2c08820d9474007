"""Zenoh telemetry out: a flight's state, setpoints, authority, BCI events and phases for viewers elsewhere.

Owns: `ZenohBridge` (one zenoh session in peer mode with an explicit connect or listen endpoint and multicast
scouting off, like `bci_adapters.zenoh_adapter`), the JSON payload schemas below, the flight sink
`flight_task(...)` (an extra task for `gcs.flight.flight.Flight`) and the operator's subscriber
`python -m gcs.sinks.zenoh_bridge --connect ENDPOINT [--vehicle NAME]`, which prints `KEY JSON` lines.
This is the only gcs module that imports zenoh, and only lazily (the `bus` extra).

Keys, under `brainpilot/<vehicle>/`: `state` (VehicleState, <= 10 Hz), `setpoint` (the setpoints that left
after safety, <= 10 Hz), `authority` (on a change of holder, else <= 2 Hz), `bci` (every hygiene-log entry:
received, accepted, dropped, gated, stale) and `event` (phase changes, session events, bridge on/offline).
Every payload is one UTF-8 JSON object with `schema` ("brainpilot.state", ...), `version` (1), `vehicle`,
`seq` (per key), `t_s` (the data's time on the flight's session clock, s) and `bridge_t_s` (when the
bridge took it, same clock; a held setpoint keeps its `t_s`); NaN/inf become null. Rates are per wall second:
on a `ScaledTimeLoop(N)` the loop-time period is N times longer, so viewers see the same bandwidth.

Must not: stall or fail the flight. The event loop only appends to a bounded drop-oldest queue; one worker
thread serialises and calls zenoh `put` (state/setpoint with CongestionControl.DROP). Opening the session
happens on that thread too, and every zenoh error is logged once per kind and counted, never raised.
Must not read clocks in the loop other than `loop.time()` (the standalone subscriber may block and sleep).
"""
from __future__ import annotations

import argparse
import asyncio
import collections
import contextlib
import enum
import json
import logging
import math
import signal
import sys
import threading
import time
from collections.abc import Callable, Mapping
from dataclasses import dataclass
from typing import Any

from gcs.core.clock import speedup_of
from gcs.core.errors import UserError

log = logging.getLogger(__name__)

SCHEMA_VERSION = 1
KEY_PREFIX = "brainpilot"
KINDS = ("state", "setpoint", "authority", "bci", "event")
QUEUE_MAX = 256
LINGER_S = 0.2                  # after the last put, before closing the session (let samples leave)
DRAIN_S = 2.0                   # at close: at most this long (wall) to send what is still queued
_BAD_CHUNK = set("/*$?#@ \t\r\n")


@dataclass(frozen=True, slots=True)
class Rates:
    """Upper bounds per wall second (authority also goes out at once when its holder changes)."""

    state_hz: float = 10.0
    setpoint_hz: float = 10.0
    authority_hz: float = 2.0
    poll_hz: float = 10.0        # how often phase and the BCI hygiene log are looked at

    def __post_init__(self) -> None:
        for name in ("state_hz", "setpoint_hz", "authority_hz", "poll_hz"):
            v = getattr(self, name)
            if not (isinstance(v, (int, float)) and math.isfinite(v) and v > 0):
                raise ValueError(f"{name} must be a number > 0, got {v!r}")


def check_vehicle(name: str) -> str:
    """A vehicle name is one key-expression chunk: non-empty, no '/', wildcards, '$', '?', '#', '@' or spaces."""
    if not isinstance(name, str) or not name or any(c in _BAD_CHUNK for c in name):
        raise ValueError(f"expected one key chunk like vehicle1 (no '/', '*', '$', '?', '#', spaces), got {name!r}")
    return name


def key_for(vehicle: str, kind: str) -> str:
    return f"{KEY_PREFIX}/{vehicle}/{kind}"


# ---- payloads (pure) --------------------------------------------------------------------------------------
def jsonable(value: Any) -> Any:
    """Plain JSON types: tuples → lists, enums → names, NaN/inf → None, dataclass-likes → repr fallback."""
    if value is None or isinstance(value, (bool, str)):
        return value
    if isinstance(value, enum.Enum):
        return value.value if isinstance(value, str) else value.name
    if isinstance(value, int):
        return value
    if isinstance(value, float):
        return value if math.isfinite(value) else None
    if isinstance(value, Mapping):
        return {str(k): jsonable(v) for k, v in value.items()}
    if isinstance(value, (list, tuple, set, frozenset, collections.deque)):
        return [jsonable(v) for v in value]
    try:                                                # numpy scalars and arrays
        import numpy as np

        if isinstance(value, np.generic):
            return jsonable(value.item())
        if isinstance(value, np.ndarray):
            return jsonable(value.tolist())
    except ImportError:  # pragma: no cover
        pass
    return repr(value)


def _head(kind: str, vehicle: str, t_s: float) -> dict[str, Any]:
    return {"schema": f"{KEY_PREFIX}.{kind}", "version": SCHEMA_VERSION, "vehicle": vehicle, "t_s": t_s}


def state_payload(vehicle: str, st: Any) -> dict[str, Any]:
    """A `gcs.core.types.VehicleState` (plus `altitude_m` = −down, metres above the local origin)."""
    out = _head("state", vehicle, st.t_s)
    out.update(time_boot_ms=st.time_boot_ms, pos_ned_m=st.pos_ned_m, vel_ned_m_s=st.vel_ned_m_s,
               altitude_m=-st.pos_ned_m[2], roll_rad=st.roll_rad, pitch_rad=st.pitch_rad, yaw_rad=st.yaw_rad,
               yaw_rate_rad_s=st.yaw_rate_rad_s, armed=st.armed, mode=st.mode, custom_mode=st.custom_mode,
               landed_state=st.landed_state, battery_v=st.battery_v, battery_pct=st.battery_pct,
               gps_fix=st.gps_fix, satellites=st.satellites, home_lat_lon_alt=st.home_lat_lon_alt,
               link_age_s=st.link_age_s, link_loss=st.link_loss)
    return out


def setpoint_payload(vehicle: str, sp: Any) -> dict[str, Any]:
    """A `gcs.core.types.Setpoint` as sent (None = that field not controlled); `frame` by name."""
    out = _head("setpoint", vehicle, sp.t_s)
    out.update(pos_ned_m=sp.pos_ned_m, vel_ned_m_s=sp.vel_ned_m_s, acc_ned_m_s2=sp.acc_ned_m_s2,
               yaw_rad=sp.yaw_rad, yaw_rate_rad_s=sp.yaw_rate_rad_s, frame=getattr(sp.frame, "name", sp.frame))
    return out


def authority_payload(vehicle: str, auth: Any) -> dict[str, Any]:
    """A `gcs.core.types.Authority`: alpha 1 = brain, 0 = assistant."""
    out = _head("authority", vehicle, auth.t_s)
    out.update(alpha=auth.alpha, holder=auth.holder, score=auth.score, reason=auth.reason, extra=auth.extra)
    return out


def bci_payload(vehicle: str, entry: Any) -> dict[str, Any]:
    """A `bci_adapters.hygiene.LogEntry`: action received|accepted|dropped|gated|stale, with its reason."""
    out = _head("bci", vehicle, entry.t_s)
    out.update(action=entry.action, reason=entry.reason, source=entry.source, label=entry.label,
               intent=entry.intent, confidence=entry.confidence, detail=entry.detail)
    return out


def event_payload(vehicle: str, t_s: float, kind: str, text: str, data: Mapping | None = None) -> dict[str, Any]:
    """kind: phase | bridge | a `gcs.vehicle.session.SessionEvent` kind (link_lost, mode, armed, statustext, ...)."""
    out = _head("event", vehicle, t_s)
    out.update(kind=kind, text=text, data=dict(data or {}))
    return out


def encode(payload: Mapping[str, Any]) -> bytes:
    return json.dumps(jsonable(payload), separators=(",", ":"), allow_nan=False).encode("utf-8")


class RateLimiter:
    """`ready(now_s)` is True at most once per `period_s` (pure: time passed in)."""

    def __init__(self, period_s: float) -> None:
        self.period_s = float(period_s)
        self._last = -math.inf

    def ready(self, now_s: float) -> bool:
        if now_s - self._last >= self.period_s * (1.0 - 1e-6):   # float sums of ticks fall just short
            self._last = now_s
            return True
        return False

    def reset(self, now_s: float) -> None:
        """Count `now_s` as a send (the next `ready` is one period later)."""
        self._last = now_s


# ---- the bridge ---------------------------------------------------------------------------------------------
def require_zenoh(flag: str = "--zenoh") -> None:
    """UserError (one line) when eclipse-zenoh is not importable."""
    try:
        import zenoh  # noqa: F401
    except ImportError as exc:
        raise UserError(f"{flag}: eclipse-zenoh is not installed ({exc}); pip install 'brainpilot[bus]'") from None


def _check_endpoint(endpoint: str, flag: str) -> str:
    from bci_adapters.zenoh_adapter import check_endpoint

    try:
        return check_endpoint(endpoint)
    except (ValueError, AttributeError) as exc:
        raise UserError(f"{flag}: {exc}") from None


class ZenohBridge:
    """Publishes payload dicts under `brainpilot/<vehicle>/<kind>` from one worker thread.

    `publish(kind, payload)` is thread-safe and never blocks: the queue holds `queue_max` payloads and drops
    the oldest. `start()` starts the worker, which opens the session (`mode` "connect": connect to
    `endpoint`; "listen": listen on it), then sends. `close()` drains (<= DRAIN_S) and closes the session.
    Counters: `sent`, `dropped` (queue overflow), `errors` (by kind of failure).
    """

    def __init__(self, endpoint: str, vehicle: str = "vehicle1", mode: str = "connect",
                 rates: Rates | None = None, queue_max: int = QUEUE_MAX) -> None:
        if mode not in ("connect", "listen"):
            raise ValueError(f"mode must be 'connect' or 'listen', got {mode!r}")
        self.endpoint = _check_endpoint(endpoint, "--zenoh")
        try:
            self.vehicle = check_vehicle(vehicle)
        except ValueError as exc:
            raise UserError(f"zenoh vehicle name: {exc}") from None
        self.mode = mode
        self.rates = rates or Rates()
        self.sent = 0
        self.dropped = 0
        self.errors: collections.Counter[str] = collections.Counter()
        self.opened = threading.Event()       # set once the session is open (or failed: see `failed`)
        self.failed: str | None = None
        self._queue: collections.deque[tuple[str, dict]] = collections.deque()
        self._queue_max = max(1, int(queue_max))
        self._cond = threading.Condition()
        self._stop = False
        self._thread: threading.Thread | None = None
        self._session: Any = None
        self._publishers: dict[str, Any] = {}
        self._seq: collections.Counter[str] = collections.Counter()

    # -- any thread --------------------------------------------------------------------------------------
    def publish(self, kind: str, payload: dict) -> None:
        """Queue one payload for `brainpilot/<vehicle>/<kind>`; drops the oldest when full. Never blocks long."""
        if kind not in KINDS:
            raise ValueError(f"kind must be one of {', '.join(KINDS)}, got {kind!r}")
        with self._cond:
            if self._stop or self.failed is not None:
                return
            if len(self._queue) >= self._queue_max:
                self._queue.popleft()
                self.dropped += 1
            self._queue.append((kind, payload))
            self._cond.notify()

    @property
    def queued(self) -> int:
        return len(self._queue)

    def start(self) -> None:
        if self._thread is None:
            self._thread = threading.Thread(target=self._run, name=f"zenoh-bridge-{self.vehicle}", daemon=True)
            self._thread.start()

    def request_close(self) -> None:
        """Ask the worker to drain and close (non-blocking)."""
        with self._cond:
            self._stop = True
            self._cond.notify()

    def close(self, timeout_s: float = DRAIN_S + 3.0) -> None:
        """Drain and close; blocks (call from a thread, or `await bridge.aclose()`)."""
        self.request_close()
        if self._thread is not None:
            self._thread.join(timeout_s)
            if self._thread.is_alive():
                self._error_once("close", "zenoh bridge worker did not stop in time; leaving it (daemon thread)")

    async def aclose(self) -> None:
        self.request_close()
        await asyncio.get_running_loop().run_in_executor(None, self.close)

    def wait_subscriber(self, timeout_s: float, kind: str = "state") -> bool:
        """Block until some subscriber matches `brainpilot/<vehicle>/<kind>` (for tests and tools)."""
        if not self.opened.wait(timeout_s) or self.failed is not None:
            return False
        deadline = time.monotonic() + timeout_s
        while time.monotonic() < deadline:
            pub = self._publishers.get(kind)
            with contextlib.suppress(Exception):
                if pub is not None and pub.matching_status.matching:
                    return True
            time.sleep(0.02)
        return False

    # -- the worker thread --------------------------------------------------------------------------------
    def _error_once(self, what: str, message: str, *args: Any) -> None:
        self.errors[what] += 1
        if self.errors[what] == 1:
            log.warning(message, *args)

    def _open(self) -> None:
        import zenoh

        from bci_adapters.zenoh_adapter import make_config

        eps = (self.endpoint,)
        config = make_config(connect=eps if self.mode == "connect" else (),
                             listen=eps if self.mode == "listen" else ())
        self._session = zenoh.open(config)
        drop, block = zenoh.CongestionControl.DROP, zenoh.CongestionControl.BLOCK
        for kind in KINDS:
            cc = drop if kind in ("state", "setpoint") else block
            self._publishers[kind] = self._session.declare_publisher(key_for(self.vehicle, kind),
                                                                     congestion_control=cc)
        log.info("zenoh bridge: publishing %s/** (%s %s)", key_for(self.vehicle, "")[:-1], self.mode, self.endpoint)

    def _run(self) -> None:
        try:
            self._open()
        except Exception as exc:                            # zenoh.ZError: port in use, bad endpoint, ...
            self.failed = str(exc).split(" at /")[0]
            self._error_once("open", "zenoh bridge disabled: cannot open a session (%s %s): %s",
                             self.mode, self.endpoint, self.failed)
            with self._cond:
                self._queue.clear()
            self.opened.set()
            self._shutdown()
            return
        self.opened.set()
        deadline: float | None = None
        while True:
            with self._cond:
                while not self._queue and not self._stop:
                    self._cond.wait()
                if self._stop and deadline is None:
                    deadline = time.monotonic() + DRAIN_S
                if not self._queue or (deadline is not None and time.monotonic() > deadline):
                    if self._queue:
                        self.dropped += len(self._queue)
                        self._queue.clear()
                    break
                kind, payload = self._queue.popleft()
            self._put(kind, payload)
        if self.sent:
            time.sleep(LINGER_S)
        self._shutdown()

    def _put(self, kind: str, payload: dict) -> None:
        self._seq[kind] += 1
        try:
            data = encode({**payload, "seq": self._seq[kind]})
        except (TypeError, ValueError) as exc:
            self._error_once(f"encode.{kind}", "zenoh bridge: cannot encode a %s payload: %s", kind, exc)
            return
        try:
            self._publishers[kind].put(data)
            self.sent += 1
        except Exception as exc:                            # zenoh.ZError
            self._error_once(f"put.{kind}", "zenoh bridge: put on %s failed: %s", key_for(self.vehicle, kind), exc)

    def _shutdown(self) -> None:
        pubs, session = list(self._publishers.values()), self._session
        self._publishers, self._session = {}, None
        for pub in pubs:
            with contextlib.suppress(Exception):
                pub.undeclare()
        if session is not None:
            try:
                session.close()
            except Exception as exc:                        # noqa: BLE001
                self._error_once("close", "zenoh bridge: closing the session failed: %s", exc)


# ---- the flight sink ----------------------------------------------------------------------------------------
def bridge_task(bridge: ZenohBridge) -> Callable[[Any], Any]:
    """An extra task for `Flight(..., extra_tasks=[...])` that feeds `bridge` and closes it at the end.

    Follows `flight.session.states`, `flight.streamer.sent`, `flight.session.events`, `flight.phase`,
    and, when the control law has them (`gcs.flight.pipeline.SharedControl`), `flight.law.authority` and the
    hygiene log `flight.law.filter.log`. It only reads; any error in a feed is logged once and that feed
    stops, the flight goes on.
    """
    vehicle = bridge.vehicle

    async def zenoh_bridge(flight: Any) -> None:
        loop = asyncio.get_running_loop()
        speedup = speedup_of(loop)
        scale = speedup if math.isfinite(speedup) else 1.0      # wall Hz → loop-time periods
        rates = bridge.rates

        def pub(kind: str, payload: dict) -> None:
            payload["bridge_t_s"] = loop.time()       # when it left the flight (session clock); t_s: the data's
            bridge.publish(kind, payload)

        bridge.start()
        pub("event", event_payload(vehicle, loop.time(), "bridge", "online",
                                              {"control": getattr(flight.law, "name", ""),
                                               "track": getattr(flight.track, "name", "")}))
        phase: list[str | None] = [None]

        def guarded(name: str, coro_fn: Callable[[], Any]) -> Callable[[], Any]:
            async def run() -> None:
                try:
                    await coro_fn()
                except asyncio.CancelledError:
                    raise
                except Exception as exc:                    # noqa: BLE001 - a sink never takes the flight down
                    bridge._error_once(f"feed.{name}", "zenoh bridge: %s feed stopped: %r", name, exc)
            return run

        async def states() -> None:
            limit = RateLimiter(scale / rates.state_hz)
            async for st in flight.session.states.subscribe(maxsize=1):
                if limit.ready(loop.time()):
                    pub("state", state_payload(vehicle, st))

        async def setpoints() -> None:
            limit = RateLimiter(scale / rates.setpoint_hz)
            async for sp in flight.streamer.sent.subscribe(maxsize=1):
                if limit.ready(loop.time()):
                    pub("setpoint", setpoint_payload(vehicle, sp))

        async def events() -> None:
            async for ev in flight.session.events.subscribe(maxsize=32):
                pub("event", event_payload(vehicle, ev.t_s, ev.kind, ev.text, ev.data))

        def check_phase() -> None:
            now_phase = getattr(flight, "phase", None)
            if now_phase != phase[0]:
                phase[0] = now_phase
                pub("event", event_payload(vehicle, loop.time(), "phase", str(now_phase),
                                                      {"phase": now_phase}))

        async def phases() -> None:
            period = min(scale / rates.poll_hz, 0.05)     # loop time: short phases (arm) are still seen
            while True:
                check_phase()
                await asyncio.sleep(period)

        async def authority() -> None:
            topic = getattr(flight.law, "authority", None)
            if topic is None or not hasattr(topic, "subscribe"):
                return
            periodic = RateLimiter(scale / rates.authority_hz)
            burst = RateLimiter(scale / 20.0)             # holder flapping: at most 20 changes per wall second
            holder = None
            async for auth in topic.subscribe(maxsize=1):
                now = loop.time()
                if auth.holder != holder:
                    if not burst.ready(now):
                        continue                          # a later sample retries
                    periodic.reset(now)
                elif not periodic.ready(now):
                    continue
                holder = auth.holder
                pub("authority", authority_payload(vehicle, auth))

        command_log = getattr(getattr(flight.law, "filter", None), "log", None)
        if command_log is not None and not hasattr(command_log, "entries"):
            command_log = None
        seen = [0]

        def flush_bci() -> None:
            """Publish the hygiene-log entries recorded since the last call."""
            if command_log is None:
                return
            total = sum(command_log.counts.values())
            new = total - seen[0]
            if new > 0:
                entries = list(command_log.entries)
                if new > len(entries):
                    bridge._error_once("bci.lost", "zenoh bridge: %d BCI log entries rotated out unsent",
                                       new - len(entries))
                for entry in entries[-min(new, len(entries)):]:
                    pub("bci", bci_payload(vehicle, entry))
                seen[0] = total

        async def bci() -> None:
            if command_log is None:
                return
            while True:
                await asyncio.sleep(scale / rates.poll_hz)
                flush_bci()

        try:
            async with asyncio.TaskGroup() as tg:
                for name, fn in (("state", states), ("setpoint", setpoints), ("event", events),
                                 ("phase", phases), ("authority", authority), ("bci", bci)):
                    tg.create_task(guarded(name, fn)(), name=f"zenoh-{name}")
        finally:
            with contextlib.suppress(Exception):
                check_phase()                                 # the last phase (landed) before the helpers stop
                flush_bci()
                pub("event", event_payload(vehicle, loop.time(), "bridge", "offline",
                                                      {"sent": bridge.sent, "dropped": bridge.dropped}))
            bridge.request_close()
            with contextlib.suppress(asyncio.CancelledError, Exception):
                await bridge.aclose()
            if bridge.errors:
                log.info("zenoh bridge: sent %d, dropped %d, errors %s", bridge.sent, bridge.dropped,
                         dict(bridge.errors))

    zenoh_bridge.__name__ = "zenoh_bridge"
    return zenoh_bridge


def flight_task(endpoint: str, vehicle_name: str = "vehicle1", listen: bool = False,
                rates: Rates | None = None) -> Callable[[Any], Any]:
    """The `brainpilot fly --zenoh ENDPOINT` sink: `Flight(..., extra_tasks=[flight_task(endpoint)])`.

    Checks now (UserError, before anything connects) that zenoh is installed and that ENDPOINT
    (`tcp/HOST:PORT`, ...) and the vehicle name are well formed; the session opens when the flight starts
    (connects to ENDPOINT, or with `listen` listens on it), on the bridge's own thread.
    """
    require_zenoh()
    bridge = ZenohBridge(endpoint, vehicle_name, "listen" if listen else "connect", rates)
    task = bridge_task(bridge)
    task.bridge = bridge  # type: ignore[attr-defined]
    return task


# ---- `python -m gcs.sinks.zenoh_bridge`: print what arrives --------------------------------------------------------
def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(prog="python -m gcs.sinks.zenoh_bridge",
                                     description="Print brainpilot telemetry published by `brainpilot fly --zenoh`.")
    parser.add_argument("--connect", action="append", default=[], metavar="ENDPOINT",
                        help="endpoint to connect to, e.g. tcp/192.168.1.20:7447 (repeatable)")
    parser.add_argument("--listen", action="append", default=[], metavar="ENDPOINT",
                        help="endpoint to listen on (when the flight connects to us)")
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

    connect = [_check_endpoint(e, "--connect") for e in args.connect]
    listen = [_check_endpoint(e, "--listen") for e in args.listen]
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
        except Exception:  # noqa: BLE001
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
    except Exception as exc:                                # zenoh.ZError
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


if __name__ == "__main__":
    sys.exit(main())
