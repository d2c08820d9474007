"""The Rerun and status observers riding along a real flight (`gcs.flight.build.build_flight`) against the
in-process mock (virtual time)."""

from __future__ import annotations

import asyncio
import io
import re

import pytest
from rich.console import Console

from gcs.core import clock
from gcs.flight.build import BciSpec, SharedControlSpec, build_flight
from gcs.flight.flight import FlightConfig
from gcs.sinks import rerun as viz
from gcs.sinks import status

runner = pytest.importorskip("sitl_mock.runner")
rerun_chunk = pytest.importorskip("rerun.chunk")
from gcs.core.loopback import loopback_pair  # noqa: E402


def test_flight_with_rerun_and_status_tasks(tmp_path):
    path = tmp_path / "mock_flight.rrd"
    a, b = loopback_pair()
    view = status.StatusView(console=Console(file=io.StringIO(), force_terminal=False, width=250), plain_period_s=3600)

    async def main():
        config = FlightConfig(
            connect=a,
            track="line",
            track_dims={"length_m": 30.0},
            altitude_m=5.0,
            speed_m_s=3.0,
            heartbeat_timeout_s=10,
            ready_timeout_s=60,
        )
        with viz.RerunSink(f"save={path}") as sink:
            async with runner.MockVehicle("px4", [b], seed=0):
                flight = build_flight(config, tasks=[viz.flight_task(sink), status.flight_task(view)])
                result = await flight.run()
        return result, sink

    result, sink = clock.run(main(), speedup=float("inf"))
    assert result.completed, result.exit_reason
    assert sink.errors == {}
    rows = {}
    for chunk in rerun_chunk.RrdReader(path).stream():
        rows[chunk.entity_path] = rows.get(chunk.entity_path, 0) + chunk.num_rows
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
    registry = pytest.importorskip("bci_adapters.registry")

    path = tmp_path / "shared.rrd"
    a, b = loopback_pair()
    view = status.StatusView(console=Console(file=io.StringIO(), force_terminal=False, width=250), plain_period_s=3600)
    dims = {"length_m": 60.0}
    seen_brain = []

    async def watch(feed):  # what an operator would read off the panel during the flight
        while True:
            await asyncio.sleep(0.5)
            line = view.line()
            if "authority" in line and "bci" in line:
                seen_brain.append(line)

    async def main():
        config = FlightConfig(
            connect=a,
            track="line",
            track_dims=dims,
            altitude_m=5.0,
            speed_m_s=3.0,
            control="shared",
            heartbeat_timeout_s=10,
            ready_timeout_s=60,
        )
        bci = BciSpec(adapter=lambda ctx: registry.open_adapter("sim:accuracy=0.8,period=1.0,latency=0.3,seed=0", ctx))
        with viz.RerunSink(f"save={path}") as sink:
            async with runner.MockVehicle("px4", [b], seed=0):
                flight = build_flight(
                    config,
                    SharedControlSpec("shared"),
                    bci=bci,
                    tasks=[viz.flight_task(sink), status.flight_task(view), watch],
                )
                result = await flight.run()
        return result, sink, flight.control.controller

    result, sink, law = clock.run(main(), speedup=float("inf"))
    assert result.completed, result.exit_reason
    assert sink.errors == {}
    rows = {}
    for chunk in rerun_chunk.RrdReader(path).stream():
        rows[chunk.entity_path] = rows.get(chunk.entity_path, 0) + chunk.num_rows
    received = law.filter.log.count("received")
    assert received >= 10  # ~1 decision per second for ~20 s
    assert rows["/plots/bci/confidence"] == received + 1  # every command (+ the series style row)
    assert rows["/events/bci"] >= received
    assert rows["/events/authority"] >= 1
    assert rows["/plots/authority/alpha"] > 100
    assert rows["/plots/gains/kp"] > 100
    assert seen_brain and re.search(r"authority (brain|assistant) α=\d\.\d\d", seen_brain[-1])
    assert re.search(r"bci \w+ \(\d\.\d\d\)", seen_brain[-1])
