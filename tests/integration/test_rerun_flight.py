"""The Rerun and status observers riding along a real flight (`gcs.flight.build.build_flight`) against the
in-process mock (virtual time)."""

from __future__ import annotations

import asyncio
import io
import re

import pytest

from bci_adapters import registry
from gcs.core import clock
from gcs.flight.build import BciSpec, SharedControlSpec
from gcs.sinks import rerun as viz
from gcs.sinks import status
from tests.support.mock import fly_on_mock
from tests.support.procs import load_scaled

pytestmark = pytest.mark.needs("rerun", "rich")


def _view() -> status.StatusView:
    """The status panel, drawn into a string: what an operator would read."""
    from rich.console import Console

    return status.StatusView(console=Console(file=io.StringIO(), force_terminal=False, width=250), plain_period_s=3600)


def _rows(path) -> dict[str, int]:
    """Rows per entity path in a saved recording."""
    from rerun import chunk as rerun_chunk

    rows: dict[str, int] = {}
    for chunk in rerun_chunk.RrdReader(path).stream():
        rows[chunk.entity_path] = rows.get(chunk.entity_path, 0) + chunk.num_rows
    return rows


def _close(sink) -> None:
    """End the sink's writer outside the loop (a blocking join), with a hang guard stretched by the load (the
    writer's flush took over 10 s of wall beside CPU burners), as fly does after its loop."""
    sink.close(timeout_s=load_scaled(10.0))


def test_flight_with_rerun_and_status_tasks(tmp_path):
    path = tmp_path / "mock_flight.rrd"
    view = _view()
    config = dict(
        track="line",
        track_dims={"length_m": 30.0},
        altitude_m=5.0,
        speed_m_s=3.0,
        heartbeat_timeout_s=10,
        ready_timeout_s=60,
    )

    sink = viz.RerunSink(f"save={path}")

    async def main():
        result, _, _ = await fly_on_mock(config, "px4", seed=0, tasks=[viz.flight_task(sink), status.flight_task(view)])
        return result

    try:
        result = clock.run(main(), speedup=float("inf"))
    finally:
        _close(sink)
    assert result.completed, result.exit_reason
    assert sink.errors == {}
    rows = _rows(path)
    assert rows["/world/track"] == 1 and rows["/world/geofence"] == 1
    # at least the tracking phase's poses (≈ 10 s at 20 Hz), setpoints and tracking errors
    assert rows["/world/vehicle"] > 200
    assert rows["/world/setpoint/position"] > 100
    assert rows["/plots/tracking/cross_track_m"] > 100
    # autopilot, mode and armed events of the session, and the phases connect … track … landing
    assert rows["/events/log"] >= 8
    line = view.line()
    # the last status copied during the landing: lap done, disarmed, inside the fence
    for needle in ("lap 1/1", "armed disarmed", "link ok"):
        assert needle in line, (needle, line)
    margin = float(re.search(r"fence margin ([\d.]+) m", line).group(1))
    assert abs(margin - (300.0 - 30.0)) < 1.0  # 30 m north of home, 300 m cylinder


def test_shared_control_flight_shows_authority_and_bci(tmp_path):
    path = tmp_path / "shared.rrd"
    view = _view()
    dims = {"length_m": 60.0}
    seen_brain = []

    async def watch(feed):  # what an operator would read off the panel during the flight
        while True:
            await asyncio.sleep(0.5)
            line = view.line()
            if "authority" in line and "bci" in line:
                seen_brain.append(line)

    config = dict(
        track="line",
        track_dims=dims,
        altitude_m=5.0,
        speed_m_s=3.0,
        control="shared",
        heartbeat_timeout_s=10,
        ready_timeout_s=60,
    )
    bci = BciSpec(adapter=lambda ctx: registry.open_adapter("sim:accuracy=0.8,period=1.0,latency=0.3,seed=0", ctx))

    sink = viz.RerunSink(f"save={path}")

    async def main():
        result, flight, _ = await fly_on_mock(
            config,
            "px4",
            seed=0,
            control=SharedControlSpec("shared"),
            bci=bci,
            tasks=[viz.flight_task(sink), status.flight_task(view), watch],
        )
        return result, flight.control.controller

    try:
        result, law = clock.run(main(), speedup=float("inf"))
    finally:
        _close(sink)
    assert result.completed, result.exit_reason
    assert sink.errors == {}
    rows = _rows(path)
    received = law.filter.log.count("received")
    assert received >= 10  # ~1 decision per second for ~20 s
    assert rows["/plots/bci/confidence"] == received + 1  # every command (+ the series style row)
    assert rows["/events/bci"] >= received
    assert rows["/events/authority"] >= 1
    assert rows["/plots/authority/alpha"] > 100
    assert rows["/plots/gains/kp"] > 100
    assert seen_brain and re.search(r"authority (brain|assistant) α=\d\.\d\d", seen_brain[-1])
    assert re.search(r"bci \w+ \(\d\.\d\d\)", seen_brain[-1])
