"""gcs.sinks.rerun: a synthetic flight saved to .rrd and read back with rerun's own reader; the shipped blueprint."""

from __future__ import annotations

import asyncio
import contextlib
import datetime
import json
import logging
import math
import subprocess
import sys
from collections import Counter
from pathlib import Path

import pytest

from gcs.core.errors import UserError
from gcs.core.topic import Topic
from gcs.core.types import Authority, BciCommand, Intent, Setpoint, VehicleState
from gcs.flight.safety import SafetyConfig
from gcs.sinks import rerun as viz
from tests.support.procs import spawned

pytestmark = pytest.mark.needs("rerun")  # the sink writes with rerun; the tests read back with rerun.chunk

BOOT_OFFSET_S = 100.0  # vehicle clock = session clock + 100 s in the synthetic flight


def read_rrd(path: Path) -> tuple[Counter, dict[str, list]]:
    """Rows per entity path and the chunks per entity, via rerun.chunk.RrdReader."""
    from rerun import chunk as rerun_chunk

    reader = rerun_chunk.RrdReader(path)
    assert len(reader.recordings()) == 1
    rows: Counter = Counter()
    chunks: dict[str, list] = {}
    for chunk in reader.stream():
        rows[chunk.entity_path] += chunk.num_rows
        chunks.setdefault(chunk.entity_path, []).append(chunk)
    return rows, chunks


def circle(radius_m: float = 20.0, n: int = 200, alt_m: float = 5.0) -> list[tuple[float, float, float]]:
    return [
        (radius_m * math.cos(2 * math.pi * k / n), radius_m * math.sin(2 * math.pi * k / n), -alt_m)
        for k in range(n + 1)
    ]


def fly_synthetic(sink: viz.RerunSink, duration_s: float = 20.0) -> dict[str, int]:
    """100 Hz states, 50 Hz setpoints/control/authority, 1 Hz BCI, a holder switch every 4 s."""
    sink.log_track(circle())
    sink.log_geofence(SafetyConfig(fence="cylinder", fence_radius_m=40.0, max_alt_m=15.0, min_alt_m=1.0))
    switches = bci = 0
    holder = None
    n = int(duration_s * 100)
    for i in range(n):
        t = i * 0.01
        ang = 2 * math.pi * t / duration_s
        pos = (20 * math.cos(ang), 20 * math.sin(ang), -5.0)
        vel = (-20 * math.sin(ang) * 2 * math.pi / duration_s, 20 * math.cos(ang) * 2 * math.pi / duration_s, 0.0)
        sink.log_state(
            VehicleState(
                t_s=t,
                time_boot_ms=round((t + BOOT_OFFSET_S) * 1000),
                pos_ned_m=pos,
                vel_ned_m_s=vel,
                yaw_rad=ang + math.pi / 2,
                roll_rad=0.1,
                armed=True,
                mode="OFFBOARD" if t > 1 else "AUTO.TAKEOFF",
            )
        )
        if i % 2 == 0:
            sink.log_setpoint(Setpoint(t_s=t, pos_ned_m=pos, vel_ned_m_s=vel, yaw_rad=ang))
            sink.log_control(
                t,
                gains={"north": (1.0 + 0.1 * math.sin(t), 0.1, 0.3), "east": {"kp": 1.0, "ki": 0.1, "kd": 0.3}},
                cross_track_m=0.2 * math.sin(t),
                altitude_error_m=0.05,
                vel_cmd_ned_m_s=vel,
            )
            new_holder = "brain" if int(t // 4) % 2 == 0 else "assistant"
            if new_holder != holder:
                switches += 1
                holder = new_holder
            sink.log_authority(
                Authority(t_s=t, alpha=1.0 if holder == "brain" else 0.0, holder=holder, score=0.5, reason="synthetic")
            )
        if i % 100 == 50:
            bci += 1
            sink.log_bci(BciCommand(t_s=t, intent=Intent.FORWARD, confidence=0.8, source="sim"))
    sink.log_event(duration_s, "landed")
    return {"switches": switches, "bci": bci, "states": n}


def test_synthetic_flight_saved_and_read_back(tmp_path):
    path = tmp_path / "flight.rrd"
    with viz.RerunSink(f"save={path}") as sink:
        counts = fly_synthetic(sink)
    assert sink.errors == {}
    assert sink.dropped == 0
    rows, _chunks = read_rrd(path)

    # the static scene
    for entity in (
        "/world",
        "/world/track",
        "/world/geofence",
        "/world/vehicle/glyph/arms",
        "/world/vehicle/glyph/rotors",
        "/world/vehicle/glyph/heading",
    ):
        assert rows[entity] == 1, entity
    # pose at <= 20 Hz from 100 Hz states over 20 s
    assert 395 <= rows["/world/vehicle"] <= 401
    # setpoints, control and measured velocity series, each limited to 20 Hz
    for entity in (
        "/world/setpoint/position",
        "/world/setpoint/velocity",
        "/plots/tracking/cross_track_m",
        "/plots/tracking/altitude_error_m",
        "/plots/velocity/north/measured",
        "/plots/velocity/east/setpoint",
        "/plots/velocity/down/controller",
        "/plots/gains/kp",
        "/plots/gains/ki",
        "/plots/gains/kd",
    ):
        # + 1 static SeriesLines row for the series entities
        assert 395 <= rows[entity] <= 402, (entity, rows[entity])
    # authority: 20 Hz plus an extra row at each switch; every switch is one event
    assert 395 <= rows["/plots/authority/alpha"] <= 402 + counts["switches"]
    assert rows["/events/authority"] == counts["switches"] == 5
    # every BCI command: one event and one confidence sample (+1 style row)
    assert rows["/events/bci"] == counts["bci"] == 20
    assert rows["/plots/bci/confidence"] == counts["bci"] + 1
    # mode/armed changes: AUTO.TAKEOFF then OFFBOARD
    assert rows["/events/vehicle"] == 2
    assert rows["/events/log"] == 1
    # flown path: 0.25 m decimation of a 125.7 m circle → ~500 points in segments of <= 256
    segments = sorted(e for e in rows if e.startswith("/world/flown_path/"))
    assert len(segments) >= 2
    assert all(rows[s] >= 1 for s in segments)


def test_rows_are_on_the_vehicle_clock(tmp_path):
    path = tmp_path / "clock.rrd"
    with viz.RerunSink(f"save={path}") as sink:
        fly_synthetic(sink, duration_s=6.0)
    _, chunks = read_rrd(path)
    times = []
    for chunk in chunks["/events/bci"]:
        assert set(chunk.timeline_names) == {viz.VEHICLE_TIMELINE, viz.SESSION_TIMELINE}
        batch = chunk.to_record_batch()
        vt = batch.column(viz.VEHICLE_TIMELINE).to_pylist()
        st = batch.column(viz.SESSION_TIMELINE).to_pylist()
        times += list(zip(vt, st))
    assert len(times) == 6
    for vt, st in times:
        assert isinstance(vt, datetime.timedelta)
        # BCI commands carry session time; the sink maps them onto the vehicle clock learnt from the states
        assert abs(vt.total_seconds() - st.total_seconds() - BOOT_OFFSET_S) < 0.002


def test_parse_rerun_mode():
    assert not viz.parse_rerun_mode("off").enabled
    assert viz.parse_rerun_mode("spawn") == viz.RerunMode(spawn=True)
    assert viz.parse_rerun_mode("connect").connect_url == viz.DEFAULT_CONNECT_URL
    assert viz.parse_rerun_mode("connect=rerun+http://10.0.0.2:9876/proxy").connect_url.endswith(":9876/proxy")
    m = viz.parse_rerun_mode("spawn+save=out/a.rrd")
    assert m.spawn and m.save_path == "out/a.rrd" and str(m) == "spawn+save=out/a.rrd"
    for bad in ("save", "save=", "show", "connect=localhost", "off+spawn"):
        with pytest.raises(UserError, match="--rerun"):
            viz.parse_rerun_mode(bad)


def test_demo_mode_spawns_only_with_a_display():
    assert viz.demo_mode("d.rrd", environ={}).spawn is (viz.display_available({}))
    assert viz.demo_mode("d.rrd", environ={"DISPLAY": ":0"}).spawn
    assert viz.demo_mode("d.rrd", environ={}).save_path == "d.rrd"


def test_errors_inside_the_sink_are_caught_and_logged_once(tmp_path, caplog):
    path = tmp_path / "bad.rrd"
    with caplog.at_level(logging.WARNING, logger="gcs.sinks.rerun"), viz.RerunSink(f"save={path}") as sink:
        for i in range(5):  # gains without kp/ki/kd: a caller bug, must not raise
            assert sink.log_control(i * 1.0, gains={"north": "nonsense"}) is None
        sink.log_authority()  # neither an Authority nor t_s
    assert sink.errors["log_control"] == 5
    assert sink.errors["log_authority"] == 1
    warnings = [r for r in caplog.records if "log_control failed" in r.getMessage()]
    assert len(warnings) == 1


_UNREACHABLE_SCRIPT = r"""
import json, socket, sys, time
from gcs.sinks import rerun as viz
from gcs.core.types import VehicleState
with socket.socket() as s:
    s.bind(("127.0.0.1", 0))
    port = s.getsockname()[1]
sink = viz.RerunSink(f"connect=rerun+http://127.0.0.1:{port}/proxy", queue_max=64)
t0 = time.perf_counter()
for i in range(2000):
    sink.log_state(VehicleState(t_s=i * 0.05, pos_ned_m=(i * 0.1, 0.0, -5.0)))
elapsed = time.perf_counter() - t0
dropped = sink.dropped
sink.close(timeout_s=0.2)
print(json.dumps({"elapsed": elapsed, "dropped": dropped, "enabled": sink.enabled}), flush=True)
time.sleep(60)   # rerun's exit handler would wait ~5 s for the absent viewer: the test ends us instead
"""


def test_unreachable_viewer_never_blocks_the_caller():
    """A viewer URL nobody listens on: rerun's connect blocks for seconds — in the worker, not in log_*.

    Runs in a child process because rerun's own exit handler waits for the unreachable viewer.
    """
    with spawned(
        [sys.executable, "-c", _UNREACHABLE_SCRIPT], stdout=subprocess.PIPE, stderr=subprocess.DEVNULL, text=True
    ) as proc:
        line = proc.stdout.readline()
    result = json.loads(line)
    # the worker is still stuck connecting, so the bounded queue dropped the oldest items …
    assert result["dropped"] > 0
    # … while 2000 calls returned at once, and close() gave up waiting instead of hanging
    assert result["elapsed"] < 1.0
    assert result["enabled"] is False


def test_off_sink_does_nothing():
    sink = viz.RerunSink("off")
    sink.log_state(VehicleState(t_s=0.0))
    sink.log_bci(BciCommand(t_s=0.0, intent=Intent.UP, confidence=1.0, source="sim"))
    sink.close()
    assert sink.logged == 0 and not sink.enabled


async def test_follow_topics(tmp_path):
    path = tmp_path / "follow.rrd"
    state, bci = Topic("state"), Topic("bci")
    sink = viz.RerunSink(f"save={path}")
    try:
        task = asyncio.create_task(sink.follow(state=state, bci=bci))
        for _ in range(5):  # let the follow task subscribe before anything is published
            await asyncio.sleep(0)
        for i in range(10):
            state.publish(VehicleState(t_s=i * 0.1, pos_ned_m=(float(i), 0.0, -5.0)))
            bci.publish(BciCommand(t_s=i * 0.1, intent=Intent.LEFT, confidence=0.5, source="sim"))
            await asyncio.sleep(0)
        state.close()
        bci.close()
        await asyncio.wait_for(task, 5)
    finally:
        sink.close()
    rows, _ = read_rrd(path)
    assert rows["/world/vehicle"] == 10
    assert rows["/events/bci"] == 10


def test_geofence_strips_and_quaternion():
    box = viz.geofence_strips(SafetyConfig(fence="box", fence_north_m=(-10.0, 50.0), fence_east_m=(-20.0, 20.0)))
    assert len(box) == 2 + 4
    assert {p[2] for p in box[0]} == {-1.0} and {p[2] for p in box[1]} == {-30.0}
    assert viz.geofence_strips(SafetyConfig(fence="none")) == []
    x, y, z, w = viz.quaternion_xyzw(0.0, 0.0, math.pi / 2)
    assert (round(x, 9), round(y, 9)) == (0.0, 0.0) and math.isclose(z, w) and z > 0


def test_shipped_blueprint_loads():
    path = viz.BLUEPRINT_PATH
    assert path.exists(), "regenerate with: python -m gcs.sinks.rerun"
    from rerun import chunk as rerun_chunk

    reader = rerun_chunk.RrdReader(path)
    blueprints = reader.blueprints()
    assert len(blueprints) == 1 and blueprints[0].application_id == viz.APPLICATION_ID
    views = {}
    for chunk in reader.stream(store=blueprints[0]):
        batch = chunk.to_record_batch()
        if "ViewBlueprint:display_name" in batch.schema.names:
            name = batch.column("ViewBlueprint:display_name").to_pylist()[0][0]
            views[name] = batch.column("ViewBlueprint:space_origin").to_pylist()[0][0]
    assert views["World (NED)"] == "/world"
    assert views["Tracking error (m)"] == "/plots/tracking"
    assert {"/plots/velocity/north", "/plots/gains/kp", "/plots/authority", "/plots/bci", "/events"} <= set(
        views.values()
    )


def test_save_blueprint_round_trip(tmp_path):
    path = viz.save_blueprint(tmp_path / "bp.rbl")
    from rerun import chunk as rerun_chunk

    reader = rerun_chunk.RrdReader(path)
    assert [b.application_id for b in reader.blueprints()] == [viz.APPLICATION_ID]
    assert reader.recordings() == []


def fake_feed(duration_s: float = 4.0):
    """A flight's `FlightFeed`, driven by a synthetic publisher: 50 Hz states, setpoints, tracking errors and
    control steps; the authority switches from brain to assistant half way."""
    from controllers import trajectory
    from gcs.flight.safety import SafetyEnvelope
    from gcs.flight.topics import ControlStep, FlightFeed, FlightInfo, FlightPhase, PidGains, TrackingError
    from gcs.vehicle.session import SessionEvent

    track = trajectory.make_track("line", altitude_m=5.0, length_m=40.0)
    ref_gen = trajectory.ReferenceGenerator(track, speed_m_s=3.0)
    feed = FlightFeed(
        FlightInfo("fuzzy", track, 1, SafetyConfig(), SafetyEnvelope().fence_margin_m),
        vehicle=Topic("state"),
        events=Topic("events"),
        phase=Topic("phase"),
        reference=Topic("ref"),
        tracking=Topic("tracking"),
        control=Topic("control"),
        authority=Topic("authority"),
        setpoint=Topic("sent"),
        bci=Topic("bci"),
    )
    gains = PidGains(kp=(1.1, 1.2, 1.3), ki=(0.1, 0.1, 0.1), kd=(0.2, 0.2, 0.2))

    async def drive():
        loop = asyncio.get_running_loop()
        t0 = loop.time()
        feed.phase.publish(FlightPhase.TRACK)
        await asyncio.sleep(0.01)
        feed.events.publish(SessionEvent(t_s=loop.time(), kind="mode", text="OFFBOARD"))
        while loop.time() - t0 < duration_s:
            t = loop.time()
            ref = ref_gen.at(t - t0)
            pos = (ref.pos_ned_m[0], ref.pos_ned_m[1] + 0.5, ref.pos_ned_m[2])  # 0.5 m right of the line
            feed.vehicle.publish(
                VehicleState(
                    t_s=t,
                    time_boot_ms=int((t - t0) * 1000) + 1,
                    pos_ned_m=pos,
                    vel_ned_m_s=ref.vel_ned_m_s,
                    armed=True,
                    mode="OFFBOARD",
                )
            )
            sp = Setpoint(t_s=t, pos_ned_m=ref.pos_ned_m, vel_ned_m_s=ref.vel_ned_m_s)
            feed.setpoint.publish(sp)
            feed.tracking.publish(TrackingError(t, t - t0, 0, ref.s_m, 0.5, 0.0, 0.0))
            holder = "brain" if t - t0 <= duration_s / 2 else "assistant"
            auth = Authority(t_s=t, alpha=1.0 if holder == "brain" else 0.0, holder=holder, reason="synthetic")
            feed.control.publish(ControlStep(t, sp, auth, gains))
            feed.authority.publish(auth)
            await asyncio.sleep(0.02)

    return feed, drive


def test_flight_task_logs_a_flight_from_its_topics(tmp_path):
    from gcs.core import clock

    path = tmp_path / "flight_task.rrd"
    feed, drive = fake_feed()

    async def main():
        with viz.RerunSink(f"save={path}") as sink:
            task = asyncio.create_task(viz.flight_task(sink)(feed))
            await asyncio.sleep(0)
            await drive()
            task.cancel()
            with contextlib.suppress(asyncio.CancelledError):
                await task
        return sink

    sink = clock.run(main(), speedup=float("inf"))  # virtual time: 4 s of flight, instantly
    assert sink.errors == {}
    rows, chunks = read_rrd(path)
    assert rows["/world/track"] == 1 and rows["/world/geofence"] == 1
    assert 75 <= rows["/world/vehicle"] <= 81  # 50 Hz states → 20 Hz over 4 s
    assert 75 <= rows["/world/setpoint/position"] <= 81
    assert rows["/events/log"] == 2  # the session event and phase "track"
    assert rows["/events/authority"] == 2  # brain, then the switch to assistant
    switch_times = [
        t.total_seconds()
        for c in chunks["/events/authority"]
        for t in c.to_record_batch().column(viz.SESSION_TIMELINE).to_pylist()
    ]
    assert all(0.0 < t < 4.1 for t in switch_times), switch_times
    assert 70 <= rows["/plots/gains/kp"] <= 82
    kp = [
        v
        for c in chunks["/plots/gains/kp"]
        if not c.is_static
        for v in c.to_record_batch().column("Scalars:scalars").to_pylist()
    ]
    assert kp[-1] == [1.1, 1.2, 1.3]  # north, east, down
    values = [
        v
        for c in chunks["/plots/tracking/cross_track_m"]
        if not c.is_static
        for v in c.to_record_batch().column("Scalars:scalars").to_pylist()
    ]
    assert values and all(abs(v[0] - 0.5) < 1e-6 for v in values)
    assert 70 <= rows["/plots/velocity/north/controller"] <= 82


def test_a_record_the_sink_cannot_read_is_an_error_not_an_empty_plot(tmp_path):
    """Typed records: a field the sink does not find is counted in `errors` (and fails the tests that assert
    `sink.errors == {}`), never an empty series."""
    from types import SimpleNamespace

    path = tmp_path / "bad_record.rrd"
    with viz.RerunSink(f"save={path}") as sink:
        sink.log_tracking(SimpleNamespace(t_s=1.0, cross_track=0.3, altitude_error_m=0.1))  # misnamed field
        sink.log_step(SimpleNamespace(t_s=1.0, gains=None, setpoint=None))
    assert sink.errors["log_tracking"] == 1 and sink.errors["log_step"] == 1


def test_spawn_without_a_display_still_saves(tmp_path, monkeypatch, caplog):
    """`spawn+save` on a headless machine: no viewer is started, the file is written, nothing raises."""
    monkeypatch.delenv("DISPLAY", raising=False)
    monkeypatch.delenv("WAYLAND_DISPLAY", raising=False)
    if viz.display_available():
        pytest.skip("this platform always has a display")
    path = tmp_path / "headless.rrd"
    with caplog.at_level(logging.WARNING, logger="gcs.sinks.rerun"), viz.RerunSink(f"spawn+save={path}") as sink:
        for i in range(10):
            sink.log_state(VehicleState(t_s=i * 0.1, pos_ned_m=(float(i), 0.0, -5.0)))
    assert sink.errors == {}
    assert any("no display" in r.getMessage() for r in caplog.records)
    rows, _ = read_rrd(path)
    assert rows["/world/vehicle"] == 10
