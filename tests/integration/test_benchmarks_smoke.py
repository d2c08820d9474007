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
    from benchmarks.bench_latency import GUARD_S, analyse

    # up at 10.000 s: the 10.001 setpoint still descends (computed before the command), 10.003 climbs
    # down at 10.350 s: first descending setpoint at 10.400 (waited for a tick)
    # arrivals: (the kernel's stamp, vx, vy, vz, the relay's wake-up)
    res = {
        "outlet": {"pushes": [(10.000, "up"), (10.250, "down"), (10.350, "down"), (20.0, "up")]},
        "relay": {
            "arrivals": [
                (10.001, 0, 0, 0.5, 10.0012),
                (10.003, 0, 0, -0.5, 10.0034),
                (10.050, 0, 0, -0.5, 10.0502),
                (10.400, 0, 0, 0.5, 10.4010),
            ]
        },
        "commands": [(10.0015, "up"), (10.3512, "down")],
        "phases": [(9.8, 10.2, "immediate"), (10.2, 12.0, "next_tick")],
    }
    a = analyse(res)
    imm, nxt = a["immediate"], a["next_tick"]
    assert imm["total_ms"]["n"] == 1 and imm["total_ms"]["median"] == pytest.approx(3.0)  # the kernel's stamp
    assert imm["wakeup_total_ms"]["median"] == pytest.approx(3.4)  # the relay's wake-up, alongside
    assert imm["raw_total_ms"] == [pytest.approx(3.0)]
    assert imm["lsl_ms"]["median"] == pytest.approx(1.5) and imm["gcs_ms"]["median"] == pytest.approx(1.5)
    # the push at 10.25 s lies within GUARD_S of its block's start (the path changed under it): left out
    assert GUARD_S > 10.25 - 10.2 and nxt["total_ms"]["n"] == 1
    assert nxt["total_ms"]["median"] == pytest.approx(50.0)
    assert a["unmatched"] == 0  # the push at 20 s lies outside every phase: not counted
    # without phases: one "immediate" phase over the window; the LSL leg split where the sample left liblsl
    res = {**res, "phases": [], "window_t0": 9.8, "window_t1": 10.2, "lsl_loop": [10.0009, 10.3505]}
    one = analyse(res)["immediate"]
    assert one["total_ms"]["n"] == 1 and one["liblsl_ms"]["median"] == pytest.approx(0.9)
    assert one["handoff_ms"]["median"] == pytest.approx(0.6)
    # the GCS leg split where the control task's wake-up step began (the loop passes / the step and the send)
    res = {**res, "wake_steps": [10.0005, 10.0019, 10.3520]}  # one before the command: not its step
    one = analyse(res)["immediate"]
    assert one["wake_ms"]["median"] == pytest.approx(0.4) and one["step_ms"]["median"] == pytest.approx(1.1)
    # the wake-up steps' own parts (probe_step): one that sent nothing (2 stamps) is left out
    res = {**res, "step_parts": [[10.0019, 10.0021, 10.0024, 10.0025], [10.1, 10.1002]]}
    parts = analyse(res)["immediate"]["wake_step_parts"]
    assert parts["law_ms"]["n"] == 1 and parts["law_ms"]["median"] == pytest.approx(0.2)
    assert parts["streamer_ms"]["median"] == pytest.approx(0.3) and parts["sendto_ms"]["median"] == pytest.approx(0.1)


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


def test_the_relay_reads_the_kernel_receive_stamp_in_the_monotonic_clock():
    """SO_TIMESTAMPNS on a loopback datagram: the stamp, converted to CLOCK_MONOTONIC, lies between the send and
    the receive (the instant the datagram reached the socket, before the reader woke)."""
    import socket
    import time

    from benchmarks.rig import _TIMESPEC, SO_TIMESTAMPNS, _kernel_stamp, _monotonic_minus_realtime

    rx = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    tx = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    try:
        rx.bind(("127.0.0.1", 0))
        rx.setsockopt(socket.SOL_SOCKET, SO_TIMESTAMPNS, 1)
        t_send = time.monotonic()
        tx.sendto(b"x", rx.getsockname())
        time.sleep(0.3)  # the reader is late: the stamp must not be
        _, ancdata, _, _ = rx.recvmsg(64, socket.CMSG_SPACE(_TIMESPEC.size))
        t_recv = time.monotonic()
        stamp = _kernel_stamp(ancdata)
        assert stamp is not None
        t_kernel = stamp + _monotonic_minus_realtime()
        assert t_send - 1e-3 <= t_kernel <= t_recv - 0.3 + 1e-3  # before the sleep that followed the send
        assert _kernel_stamp([]) is None
    finally:
        rx.close()
        tx.close()


def test_path_switch_puts_each_piece_of_the_previous_path_back_and_takes_it_away_again():
    import sys
    import time
    from types import SimpleNamespace

    from benchmarks.rig import PREVIOUS_SWITCH_INTERVAL_S, PathSwitch
    from gcs.core import clock
    from gcs.flight.control import ControlTask
    from gcs.flight.pipeline import BCI_SWITCH_INTERVAL_S

    control = ControlTask.__new__(ControlTask)  # only its methods are switched here
    receivers: list[object] = []
    adapter = SimpleNamespace(deliver_to=receivers.append)
    pump = SimpleNamespace(wake=control.wake, adapter=adapter, deliver=print)  # print: the pump's receiver
    paths = PathSwitch(SimpleNamespace(control=control, bci=pump))
    wait_io, before = clock._wait_io, sys.getswitchinterval()
    try:
        paths.set("previous")  # the start of this session (2beff34): only the adapter's queue is put back
        assert receivers == [None] and pump.wake == control.wake and not {"_wait", "_step"} & set(vars(control))
        assert clock._wait_io is wait_io and sys.getswitchinterval() == BCI_SWITCH_INTERVAL_S
        paths.set("new")
        assert receivers == [None, print]  # the pump's direct receiver again
        paths.set("55a9b53")  # every piece as it was
        assert receivers[-1] is None
        assert {"_wait", "_step"} <= set(vars(control)) and pump.wake != control.wake
        assert clock._wait_io is not wait_io and sys.getswitchinterval() == PREVIOUS_SWITCH_INTERVAL_S
        t0 = time.monotonic()
        clock._wait_io(None, 0.01)  # the blind sleep: no descriptors looked at
        assert time.monotonic() - t0 >= 0.01
        paths.set("new")
        assert not {"_wait", "_step"} & set(vars(control)) and pump.wake == control.wake
        assert clock._wait_io is wait_io and sys.getswitchinterval() == BCI_SWITCH_INTERVAL_S
        assert receivers[-1] is print
        paths.set("new-gil")  # one piece only
        assert sys.getswitchinterval() == PREVIOUS_SWITCH_INTERVAL_S and clock._wait_io is wait_io
        assert pump.wake == control.wake and receivers[-1] is print
        paths.set("new-wake-sleep")
        assert "_wait" in vars(control) and clock._wait_io is not wait_io
        assert sys.getswitchinterval() == BCI_SWITCH_INTERVAL_S
        pump.deliver = None  # the pump is not running (or reads through a recorder): nothing to switch
        paths.set("previous")
        assert receivers[-1] is print
        with pytest.raises(ValueError):
            paths.set("new-turbo")
    finally:
        paths.set("new")
        sys.setswitchinterval(before)
    assert clock._wait_io is wait_io
