"""The zenoh telemetry bridge riding along a flight: the `FlightFeed` topics as zenoh samples.

Owns: `bridge_task(bridge)` and `flight_task(endpoint, ...)` (`brainpilot fly --zenoh ENDPOINT`), observer tasks
for `gcs.flight.build.build_flight(..., tasks=[...])`: `vehicle` → `state`, `setpoint` → `setpoint` (both rate
limited per wall second: on a `ScaledTimeLoop(N)` the loop-time period is N times longer, so viewers see the
same bandwidth), `authority` → `authority` (at once on a change of holder, at most 20 per wall second, else
<= 2 Hz), `bci` → `bci` (every hygiene-log entry), `radio` → `radio` (every RADIO_STATUS of the telemetry
radio), `events` and `phase` → `event`, plus the bridge's own online/offline events. What is still queued
when the flight ends is sent before `offline`.
Must not: stall or fail the flight: a feed that errs is logged once and stops, the others go on.
"""

from __future__ import annotations

import asyncio
import contextlib
import logging
import math
from collections.abc import Callable, Coroutine
from typing import Any

from gcs.core.clock import speedup_of
from gcs.flight.topics import FlightFeed, FlightPhase
from gcs.sinks.zenoh.bridge import ZenohBridge, require_zenoh
from gcs.sinks.zenoh.payloads import (
    DEFAULT_VEHICLE,
    RateLimiter,
    Rates,
    authority_payload,
    bci_payload,
    event_payload,
    radio_payload,
    setpoint_payload,
    state_payload,
)

log = logging.getLogger(__name__)

BCI_QUEUE = 4096  # hygiene-log entries a slow feed may have pending (every one is sent)


def bridge_task(bridge: ZenohBridge) -> Callable[[FlightFeed], Coroutine[Any, Any, None]]:
    """An observer task that feeds `bridge` from a flight's topics and closes it at the end."""
    vehicle = bridge.vehicle

    async def zenoh_bridge(feed: FlightFeed) -> None:
        loop = asyncio.get_running_loop()
        speedup = speedup_of(loop)
        scale = speedup if math.isfinite(speedup) else 1.0  # wall Hz → loop-time periods
        rates = bridge.rates

        def pub(kind: str, payload: dict) -> None:
            payload["bridge_t_s"] = loop.time()  # when it left the flight (session clock); t_s: the data's
            bridge.publish(kind, payload)

        bridge.start()
        pub(
            "event",
            event_payload(
                vehicle, loop.time(), "bridge", "online", {"control": feed.info.control, "track": feed.info.track.name}
            ),
        )

        def guarded(name: str, coro_fn: Callable[[], Any]) -> Callable[[], Any]:
            async def run() -> None:
                try:
                    await coro_fn()
                except asyncio.CancelledError:
                    raise
                except Exception as exc:  # noqa: BLE001 - a sink never takes the flight down
                    bridge._error_once(f"feed.{name}", "zenoh bridge: %s feed stopped: %r", name, exc)

            return run

        async def states() -> None:
            limit = RateLimiter(scale / rates.state_hz)
            async for st in feed.vehicle.subscribe(maxsize=1):
                if limit.ready(loop.time()):
                    pub("state", state_payload(vehicle, st))

        async def setpoints() -> None:
            limit = RateLimiter(scale / rates.setpoint_hz)
            async for sp in feed.setpoint.subscribe(maxsize=1):
                if limit.ready(loop.time()):
                    pub("setpoint", setpoint_payload(vehicle, sp))

        async def events() -> None:
            async for ev in feed.events.subscribe(maxsize=32):
                pub("event", event_payload(vehicle, ev.t_s, ev.kind, ev.text, ev.data))

        def on_phase(phase: FlightPhase) -> None:
            pub("event", event_payload(vehicle, loop.time(), "phase", str(phase), {"phase": phase}))

        async def phases() -> None:
            await feed.phase.subscribe(maxsize=16, replay_latest=True).forward(on_phase)

        async def authority() -> None:
            periodic = RateLimiter(scale / rates.authority_hz)
            burst = RateLimiter(scale / 20.0)  # holder flapping: at most 20 changes per wall second
            holder = None
            async for auth in feed.authority.subscribe(maxsize=1):
                now = loop.time()
                if auth.holder != holder:
                    if not burst.ready(now):
                        continue  # a later sample retries
                    periodic.reset(now)
                elif not periodic.ready(now):
                    continue
                holder = auth.holder
                pub("authority", authority_payload(vehicle, auth))

        async def radio() -> None:
            if feed.radio is not None:  # every report (about 1 Hz)
                async for st in feed.radio.subscribe(maxsize=8):
                    pub("radio", radio_payload(vehicle, st))

        bci_sub = feed.bci.subscribe(maxsize=BCI_QUEUE)

        async def bci() -> None:
            await bci_sub.forward(lambda entry: pub("bci", bci_payload(vehicle, entry)))

        try:
            async with asyncio.TaskGroup() as tg:
                for name, fn in (
                    ("state", states),
                    ("setpoint", setpoints),
                    ("event", events),
                    ("phase", phases),
                    ("authority", authority),
                    ("bci", bci),
                    ("radio", radio),
                ):
                    tg.create_task(guarded(name, fn)(), name=f"zenoh-{name}")
        finally:
            with contextlib.suppress(Exception):
                if bci_sub.dropped:
                    bridge._error_once("bci.lost", "zenoh bridge: %d BCI log entries dropped unsent", bci_sub.dropped)
                pub(
                    "event",
                    event_payload(
                        vehicle, loop.time(), "bridge", "offline", {"sent": bridge.sent, "dropped": bridge.dropped}
                    ),
                )
            bridge.request_close()
            with contextlib.suppress(asyncio.CancelledError, Exception):
                await bridge.aclose()
            if bridge.errors:
                log.info(
                    "zenoh bridge: sent %d, dropped %d, errors %s", bridge.sent, bridge.dropped, dict(bridge.errors)
                )

    zenoh_bridge.__name__ = "zenoh_bridge"
    return zenoh_bridge


def flight_task(
    endpoint: str, vehicle_name: str = DEFAULT_VEHICLE, listen: bool = False, rates: Rates | None = None
) -> Callable[[FlightFeed], Coroutine[Any, Any, None]]:
    """The `brainpilot fly --zenoh ENDPOINT` sink: `build_flight(..., tasks=[flight_task(endpoint)])`.

    Checks now (UserError, before anything connects) that zenoh is installed and that ENDPOINT
    (`tcp/HOST:PORT`, ...) and the vehicle name are well formed; the session opens when the flight starts
    (connects to ENDPOINT, or with `listen` listens on it), on the bridge's own thread.
    """
    require_zenoh()
    bridge = ZenohBridge(endpoint, vehicle_name, "listen" if listen else "connect", rates)
    task = bridge_task(bridge)
    task.bridge = bridge  # type: ignore[attr-defined]  # a function takes attributes; Callable does not say so
    return task
