"""gcs.sinks.rerun batching: rows collected by the worker and sent with send_columns lose nothing, keep both timelines
and their values, and the worker is woken only on close or at the queue's high-water mark."""

from __future__ import annotations

import math
import time

import pytest

from gcs.core.types import BciCommand, Intent, Setpoint, VehicleState
from gcs.sinks import rerun as viz

pytestmark = pytest.mark.needs("rerun")  # the sink writes with rerun; the tests read back with rerun.chunk

OFFSET_S = 50.0


def temporal_rows(path, entity: str) -> list[dict]:
    """Every non-static row of `entity` as a dict of column → value, sorted by session time."""
    from rerun import chunk as rerun_chunk

    reader = rerun_chunk.RrdReader(path)
    rows: list[dict] = []
    for chunk in reader.stream():
        if chunk.entity_path != entity or chunk.is_static:
            continue
        batch = chunk.to_record_batch()
        cols = {
            name: batch.column(name).to_pylist()
            for name in batch.schema.names
            if name not in (viz.VEHICLE_TIMELINE, viz.SESSION_TIMELINE)
        }
        for name in (viz.VEHICLE_TIMELINE, viz.SESSION_TIMELINE):  # durations in ns, as seconds
            cols[name] = [ns / 1e9 for ns in batch.column(name).cast("int64").to_pylist()]
        for i in range(chunk.num_rows):
            rows.append({k: v[i] for k, v in cols.items()})
    rows.sort(key=lambda r: r[viz.SESSION_TIMELINE])
    return rows


def test_n_scalars_give_n_rows_on_both_timelines(tmp_path):
    """Rows spread over several flush periods: every one arrives, with its value and both timestamps."""
    path = tmp_path / "scalars.rrd"
    n = 1234
    with viz.RerunSink(f"save={path}", flush_period_s=0.02, control_hz=0.0, authority_hz=0.0) as sink:
        sink.log_state(VehicleState(t_s=0.0, time_boot_ms=int(OFFSET_S * 1000)))  # learn the vehicle offset
        for i in range(n):
            sink.log_bci(BciCommand(t_s=0.01 * (i + 1), intent=Intent.UP, confidence=i / n, source="sim"))
            if i % 300 == 0:
                time.sleep(0.05)  # let the worker flush part of the rows on its own
    assert sink.errors == {} and sink.dropped == 0
    rows = temporal_rows(path, "/plots/bci/confidence")
    assert len(rows) == n
    for i, row in enumerate(rows):
        st = row[viz.SESSION_TIMELINE]
        vt = row[viz.VEHICLE_TIMELINE]
        assert abs(st - 0.01 * (i + 1)) < 1e-6
        assert abs(vt - st - OFFSET_S) < 1e-6
        assert row["Scalars:scalars"] == [pytest.approx(i / n)]
    events = temporal_rows(path, "/events/bci")
    assert len(events) == n
    assert events[7]["TextLog:text"] == ["up (0.01) from sim"] and events[7]["TextLog:level"] == ["INFO"]


def test_pose_points_arrows_and_gains_read_back(tmp_path):
    path = tmp_path / "kinds.rrd"
    with viz.RerunSink(f"save={path}", state_hz=1000.0, setpoint_hz=1000.0, control_hz=1000.0) as sink:
        for i in range(50):
            t = 0.01 * i
            sink.log_state(
                VehicleState(t_s=t, pos_ned_m=(float(i), 2.0, -5.0), yaw_rad=math.pi / 2, vel_ned_m_s=(1.0, 0.0, 0.0))
            )
            sink.log_setpoint(Setpoint(t_s=t, pos_ned_m=(float(i), 0.0, -5.0), vel_ned_m_s=(3.0, 0.5, 0.0)))
            # two axes, then three: rows of different widths in one batch
            gains = {"north": (1.0, 0.1, 0.2), "east": (2.0, 0.2, 0.3)}
            if i >= 25:
                gains["down"] = (3.0, 0.3, 0.4)
            sink.log_control(t, gains=gains)
    assert sink.errors == {} and sink.dropped == 0

    poses = temporal_rows(path, "/world/vehicle")
    assert len(poses) == 50
    assert poses[10]["Transform3D:translation"] == [pytest.approx([10.0, 2.0, -5.0])]
    x, y, z, w = poses[10]["Transform3D:quaternion"][0]
    assert abs(x) < 1e-6 and abs(y) < 1e-6 and z == pytest.approx(w, abs=1e-6) and z > 0

    points = temporal_rows(path, "/world/setpoint/position")
    assert len(points) == 50
    assert points[3]["Points3D:positions"] == [pytest.approx([3.0, 0.0, -5.0])]
    assert len(points[3]["Points3D:colors"]) == 1 and len(points[3]["Points3D:radii"]) == 1

    arrows = temporal_rows(path, "/world/setpoint/velocity")
    assert len(arrows) == 50
    assert arrows[4]["Arrows3D:vectors"] == [pytest.approx([3.0, 0.5, 0.0])]
    assert arrows[4]["Arrows3D:origins"] == [pytest.approx([4.0, 0.0, -5.0])]

    kp = temporal_rows(path, "/plots/gains/kp")
    assert len(kp) == 50
    assert kp[0]["Scalars:scalars"] == [1.0, 2.0]
    assert kp[49]["Scalars:scalars"] == [1.0, 2.0, 3.0]

    measured = temporal_rows(path, "/plots/velocity/north/measured")
    assert [r["Scalars:scalars"] for r in measured] == [[1.0]] * 50


def test_close_wakes_a_worker_waiting_for_a_long_flush_period(tmp_path):
    path = tmp_path / "close.rrd"
    sink = viz.RerunSink(f"save={path}", flush_period_s=600.0, state_hz=1000.0)
    for i in range(20):
        sink.log_state(VehicleState(t_s=0.01 * i, pos_ned_m=(float(i), 0.0, -5.0)))
    thread = sink._thread
    sink.close(timeout_s=30.0)
    assert not thread.is_alive()  # close() woke it: it did not sit out the 600 s period
    assert len(temporal_rows(path, "/world/vehicle")) == 20


def test_worker_wakes_early_at_the_high_water_mark(tmp_path):
    """Below the mark, rows wait for the period; past it, the worker drains the queue without waiting for it."""
    path = tmp_path / "hw.rrd"
    sink = viz.RerunSink(f"save={path}", flush_period_s=600.0, queue_max=64, state_hz=1000.0)
    try:
        for i in range(10):  # 10 of 64: under the mark, nothing wakes the worker
            sink.log_event(0.01 * i, f"e{i}")
        time.sleep(0.3)
        assert len(sink._queue) == 10
        for i in range(10, 40):  # past 32: the worker wakes and drains
            sink.log_event(0.01 * i, f"e{i}")
        deadline = time.monotonic() + 10.0
        while sink._queue and time.monotonic() < deadline:
            time.sleep(0.01)
        assert len(sink._queue) == 0
        assert sink.dropped == 0
    finally:
        sink.close(timeout_s=30.0)
    assert len(temporal_rows(path, "/events/log")) == 40


def test_flush_period_defaults_by_mode(tmp_path):
    assert viz.default_flush_period_s(viz.parse_rerun_mode("save=a.rrd")) == viz.FILE_FLUSH_PERIOD_S
    for live in ("spawn", "connect", "spawn+save=a.rrd", "connect+save=a.rrd"):
        assert viz.default_flush_period_s(viz.parse_rerun_mode(live)) == viz.LIVE_FLUSH_PERIOD_S, live
    assert viz.LIVE_FLUSH_PERIOD_S < viz.FILE_FLUSH_PERIOD_S
    with viz.RerunSink(f"save={tmp_path / 'a.rrd'}") as file_only:
        assert file_only.flush_period_s == viz.FILE_FLUSH_PERIOD_S
    assert viz.RerunSink("off", flush_period_s=0.1).flush_period_s == 0.1


@pytest.mark.filterwarnings("ignore:ScalarBatch")  # rerun warns about the bad row it keeps empty
def test_a_bad_row_costs_only_itself(tmp_path, caplog):
    """A row the columnar path cannot convert is counted and logged once; the other rows of its batch arrive."""
    import logging

    path = tmp_path / "bad_row.rrd"
    with caplog.at_level(logging.WARNING, logger="gcs.sinks.rerun"), viz.RerunSink(f"save={path}") as sink:
        for i in range(10):
            sink._emit(0.1 * i, "/plots/test/series", "scalar", float(i))
        sink._emit(1.0, "/plots/test/series", "scalar", "not a number")  # a caller bug past the checks
        for i in range(11, 20):
            sink._emit(0.1 * i, "/plots/test/series", "scalar", float(i))
    assert sink.errors["write scalar"] >= 1
    assert len([r for r in caplog.records if "write scalar failed" in r.getMessage()]) == 1
    # rerun's own non-strict mode keeps the bad row as an empty one (as the row-by-row writer always did)
    values = [r["Scalars:scalars"] for r in temporal_rows(path, "/plots/test/series")]
    assert [v for v in values if v] == [[float(i)] for i in range(20) if i != 10]
