"""`ZenohBridge`: one zenoh session in peer mode publishing payload dicts from its own worker thread.

Owns: the session (an explicit connect or listen endpoint, multicast scouting off, like
`bci_adapters.zenoh_adapter`), one publisher per key, the bounded drop-oldest queue the event loop appends to,
and the worker thread that serialises and calls zenoh `put` (state/setpoint with CongestionControl.DROP).
Opening the session happens on that thread too, and every zenoh error is logged once per kind and counted,
never raised. This and `gcs.sinks.zenoh.viewer` are the only gcs modules that import zenoh, and only lazily
(the `bus` extra).
Must not: block the caller of `publish`, or stall or fail the flight.
"""

from __future__ import annotations

import asyncio
import collections
import contextlib
import logging
import threading
import time
from typing import Any

from gcs.core.errors import UserError
from gcs.core.extras import require
from gcs.sinks.zenoh.payloads import DEFAULT_VEHICLE, KINDS, Rates, check_vehicle, encode, key_for

log = logging.getLogger(__name__)

QUEUE_MAX = 256
LINGER_S = 0.2  # after the last put, before closing the session (let samples leave)
DRAIN_S = 2.0  # at close: at most this long (wall) to send what is still queued


def require_zenoh(flag: str = "--zenoh") -> None:
    """UserError (one line naming the `bus` extra) when eclipse-zenoh is not installed (gcs.core.extras)."""
    require("zenoh", flag)


def checked_endpoint(endpoint: str, flag: str) -> str:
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

    def __init__(
        self,
        endpoint: str,
        vehicle: str = DEFAULT_VEHICLE,
        mode: str = "connect",
        rates: Rates | None = None,
        queue_max: int = QUEUE_MAX,
    ) -> None:
        if mode not in ("connect", "listen"):
            raise ValueError(f"mode must be 'connect' or 'listen', got {mode!r}")
        self.endpoint = checked_endpoint(endpoint, "--zenoh")
        try:
            self.vehicle = check_vehicle(vehicle)
        except ValueError as exc:
            raise UserError(f"zenoh vehicle name: {exc}") from None
        self.mode = mode
        self.rates = rates or Rates()
        self.sent = 0
        self.dropped = 0
        self.errors: collections.Counter[str] = collections.Counter()
        self.opened = threading.Event()  # set once the session is open (or failed: see `failed`)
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
        config = make_config(connect=eps if self.mode == "connect" else (), listen=eps if self.mode == "listen" else ())
        self._session = zenoh.open(config)
        drop, block = zenoh.CongestionControl.DROP, zenoh.CongestionControl.BLOCK
        for kind in KINDS:
            cc = drop if kind in ("state", "setpoint") else block
            self._publishers[kind] = self._session.declare_publisher(key_for(self.vehicle, kind), congestion_control=cc)
        log.info("zenoh bridge: publishing %s/** (%s %s)", key_for(self.vehicle, "")[:-1], self.mode, self.endpoint)

    def _run(self) -> None:
        try:
            self._open()
        except Exception as exc:  # noqa: BLE001 - zenoh.ZError (port in use, bad endpoint): bridge off, flight on
            self.failed = str(exc).split(" at /")[0]
            self._error_once(
                "open",
                "zenoh bridge disabled: cannot open a session (%s %s): %s",
                self.mode,
                self.endpoint,
                self.failed,
            )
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
        except Exception as exc:  # noqa: BLE001 - zenoh.ZError: logged once per kind, the flight goes on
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
            except Exception as exc:  # noqa: BLE001 - zenoh.ZError on the way out: logged, nothing to undo
                self._error_once("close", "zenoh bridge: closing the session failed: %s", exc)
