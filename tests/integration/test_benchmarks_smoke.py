"""Cheap checks of the benchmark harness (the benchmarks themselves run under `make bench`, not here)."""

from __future__ import annotations

import importlib
import pkgutil
from pathlib import Path

import pytest

import benchmarks
from benchmarks.common import spread

BENCH_DIR = Path(benchmarks.__file__).parent


def test_every_bench_module_imports_and_exposes_main():
    names = sorted(m.name for m in pkgutil.iter_modules([str(BENCH_DIR)]) if m.name.startswith("bench_"))
    for expected in (
        "bench_flight_speed",
        "bench_fuzzy",
        "bench_gcs_cost",
        "bench_latency",
        "bench_link_budget",
        "bench_mock_link",
        "bench_mock_speed",
        "bench_stream_timing",
        "bench_tracking",
    ):
        assert expected in names
    for name in names:
        mod = importlib.import_module(f"benchmarks.{name}")
        assert callable(getattr(mod, "main", None)), name
        assert mod.__doc__ and len(mod.__doc__) > 40, f"{name} must document what it measures"


def test_spread_figures():
    s = spread(range(1, 101))
    assert s["n"] == 100 and s["min"] == 1 and s["max"] == 100
    assert s["median"] == pytest.approx(50.5) and s["mean"] == pytest.approx(50.5)
    assert s["p99"] == pytest.approx(99.01)
    assert spread([]) == {"n": 0}


def test_latency_matching_takes_the_first_setpoint_with_the_new_sign():
    from benchmarks.bench_latency import analyse

    # up at 10.000 s: the 10.001 setpoint still descends (computed before the command), 10.003 climbs
    # down at 10.200 s: first descending setpoint at 10.250 (waited for a tick)
    res = {
        "outlet": {"pushes": [(10.000, "up"), (10.200, "down"), (20.0, "up")]},
        "relay": {"arrivals": [(10.001, 0, 0, 0.5), (10.003, 0, 0, -0.5), (10.050, 0, 0, -0.5), (10.250, 0, 0, 0.5)]},
        "commands": [(10.0015, "up"), (10.2012, "down")],
        "phases": [(9.9, 10.15, "immediate"), (10.15, 12.0, "next_tick")],
    }
    a = analyse(res)
    imm, nxt = a["immediate"], a["next_tick"]
    assert imm["total_ms"]["n"] == 1 and imm["total_ms"]["median"] == pytest.approx(3.0)
    assert imm["lsl_ms"]["median"] == pytest.approx(1.5) and imm["gcs_ms"]["median"] == pytest.approx(1.5)
    assert nxt["total_ms"]["median"] == pytest.approx(50.0)
    assert a["unmatched"] == 0  # the push at 20 s lies outside every phase: not counted
    # without phases: one "immediate" phase over the window; the LSL leg split where the sample left liblsl
    res = {**res, "phases": [], "window_t0": 9.9, "window_t1": 10.15, "lsl_loop": [10.0009, 10.2005]}
    one = analyse(res)["immediate"]
    assert one["total_ms"]["n"] == 1 and one["liblsl_ms"]["median"] == pytest.approx(0.9)
    assert one["handoff_ms"]["median"] == pytest.approx(0.6)


def test_radio_fit_matches_the_notes_arithmetic():
    from benchmarks.bench_link_budget import _radio_fit

    d = {
        "uplink_b_s": 1321.0,
        "downlink_b_s": 7278.0,
        "uplink_by_type": {"SET_POSITION_TARGET_LOCAL_NED": {"frame_b": 65.0, "b_s": 1300.0}},
    }
    fit = _radio_fit(d, 7278.0)
    rows = fit["scenarios"]
    # mavlink-notes §9: PX4 telemetry with ECC off leaves ~4300 B/s -> ~66 Hz; no downlink: UART-bound 88 Hz
    assert rows["px4_serial_cap_2880"]["max_setpoint_hz"] == pytest.approx((7200 - 2880 - 21) / 65)
    assert round(rows["no_downlink"]["max_setpoint_hz"]) == 88
    assert rows["measured_downlink_untrimmed"]["max_setpoint_hz"] == 0.0  # 7278 B/s leaves no air time
    assert rows["measured_downlink"]["max_setpoint_hz"] == 0.0
