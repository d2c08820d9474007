"""The Rerun sink riding along a flight: what each topic of the `FlightFeed` becomes in the recording.

Owns: `flight_task(sink)`, an observer task for `gcs.flight.build.build_flight(..., tasks=[...])`. It logs the
track and the geofence once, then follows the feed: `vehicle` (pose, path, measured velocity), `setpoint`
(what left, after safety), `tracking` (cross-track and altitude error), `control` (gains, controller
velocity), `authority` (α, holder, score; switches as events), `bci` (every hygiene-log entry), and
`events` and `phase` as text. Must not: hold the flight, or raise into it (the sink counts its errors).
"""
from __future__ import annotations

import asyncio

from gcs.flight.topics import FlightFeed, FlightPhase
from gcs.sinks.rerun.sink import RerunSink


def flight_task(sink: RerunSink, track_step_m: float = 1.0):  # type: ignore[no-untyped-def]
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
                sink.log_event(ev.t_s, f"{ev.kind}: {ev.text}",
                               "WARN" if ev.kind in ("link_lost", "statustext") else "INFO")

        def phase(p: FlightPhase) -> None:
            sink.log_event(loop.time(), f"phase: {p}")

        async with asyncio.TaskGroup() as tg:
            tg.create_task(sink.follow(state=feed.vehicle, setpoint=feed.setpoint, authority=feed.authority,
                                       tracking=feed.tracking, control=feed.control, bci_log=feed.bci))
            tg.create_task(events())
            tg.create_task(feed.phase.subscribe(maxsize=16, replay_latest=True).forward(phase))

    return rerun_sink
