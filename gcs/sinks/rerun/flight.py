"""The Rerun sink riding along a flight: what each topic of the `FlightFeed` becomes in the recording.

Owns: `flight_task(sink)`, an observer task for `gcs.flight.build.build_flight(..., tasks=[...])`. It logs the
track and the geofence once, then follows `vehicle` (pose, path, measured velocity), `setpoint` (what left,
after safety), `authority` (α, holder, score; every switch as an event) and `events` (text) as they are
published; every 1/`sink.control_hz` s of loop time it logs the newest `tracking` error, `control` step (gains,
controller velocity) and `phase` change, and every 0.1 s the `bci` hygiene-log entries published since (all of
them; what is left is logged when the flight ends). Must not: hold the flight, or raise into it (the sink
counts its errors).
"""

from __future__ import annotations

import asyncio
from collections.abc import Callable, Coroutine
from typing import Any

from gcs.flight.topics import FlightFeed
from gcs.sinks.rerun.sink import BCI_LOG_QUEUE, RerunSink

BCI_LOG_PERIOD_S = 0.1


def flight_task(sink: RerunSink, track_step_m: float = 1.0) -> Callable[[FlightFeed], Coroutine[Any, Any, None]]:
    """An observer task feeding `sink` from a flight's topics; it only reads, and is cancelled with the flight."""

    async def rerun_sink(feed: FlightFeed) -> None:
        loop = asyncio.get_running_loop()
        info = feed.info
        try:
            sink.log_track(info.track.sample(step_m=track_step_m), name=info.track.name)
            sink.log_geofence(info.safety)
        except Exception:  # noqa: BLE001 - counted in sink.errors; the flight goes on
            sink._note_error("flight_task setup")

        async def events() -> None:
            async for ev in feed.events.subscribe(maxsize=16):
                sink.log_event(
                    ev.t_s, f"{ev.kind}: {ev.text}", "WARN" if ev.kind in ("link_lost", "statustext") else "INFO"
                )

        async def newest() -> None:
            period = 1.0 / sink.control_hz if sink.control_hz > 0 else 0.05
            phase = err = step = None
            while True:
                await asyncio.sleep(period)
                if feed.phase.latest() != phase:
                    phase = feed.phase.latest()
                    sink.log_event(loop.time(), f"phase: {phase}")
                if feed.tracking.latest() is not err:
                    err = feed.tracking.latest()
                    sink.log_tracking(err)
                if feed.control.latest() is not step:
                    step = feed.control.latest()
                    sink.log_step(step)

        async def bci_log() -> None:
            sub = feed.bci.subscribe(maxsize=BCI_LOG_QUEUE)
            try:
                while True:
                    await asyncio.sleep(BCI_LOG_PERIOD_S)
                    for entry in sub.drain():
                        sink.log_bci_hygiene(entry)
            finally:
                for entry in sub.drain():
                    sink.log_bci_hygiene(entry)
                sub.close()

        async def radio() -> None:
            if feed.radio is not None:
                async for st in feed.radio.subscribe(maxsize=8):
                    sink.log_radio(st)

        async with asyncio.TaskGroup() as tg:
            tg.create_task(radio())
            tg.create_task(sink.follow(state=feed.vehicle, setpoint=feed.setpoint, authority=feed.authority))
            tg.create_task(events())
            tg.create_task(newest())
            tg.create_task(bci_log())

    return rerun_sink
