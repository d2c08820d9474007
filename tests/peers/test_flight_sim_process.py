"""Whole flights against `brainpilot sim` in a subprocess (PX4 over UDP, ArduPilot over TCP) with --speedup,
the GCS on a ScaledTimeLoop of the same speedup (or `--speedup auto`: following the sim's measured clock, so a
sim that a loaded machine slows down slows the GCS with it), in asyncio debug mode (50 ms wall slow-callback
limit) except the whole runway laps (`_fly`'s docstring says why).

The GCS here is the one `brainpilot fly` runs; nothing in it knows about the mock.
"""

from __future__ import annotations

import json
import math
import re
import signal
import socket
import subprocess
import sys
from pathlib import Path

import pytest

from gcs.core import clock
from gcs.flight.build import build_flight
from gcs.flight.flight import FlightConfig
from tests.support.contract import SUMMARY_FIELDS
from tests.support.harness import run_debug
from tests.support.io import PtyCable
from tests.support.ports import free_port
from tests.support.procs import SimProcess, spawned

SPEEDUP = 10.0
VENV_BIN = Path(sys.executable).parent


def _fly(url: str, speedup: float | str = SPEEDUP, debug: bool = True, **kw):
    """The flight as `brainpilot fly` flies it; `debug`: in asyncio debug mode with the harness's slow-callback
    check (tests/support/harness.py). The whole runway laps run without it: debug mode doubles the GCS's CPU per
    callback, and at 10x (a thousand callbacks per wall second) a GCS that shares the machine then falls seconds
    behind the vehicle's telemetry (measured beside a CPU burner: a 13 s backlog, the position-lead clamp anchoring
    setpoints to a stale position, 20-30 m RMS) where `brainpilot fly`, which never runs in debug mode, flies
    0.25 m. The slow-callback check covers the same code in every in-process test and the shorter flights here."""

    async def main():
        flight = build_flight(FlightConfig(connect=url, heartbeat_timeout_s=60.0, **kw))
        result = await flight.run()
        return result, flight.session

    if debug:
        return run_debug(main, speedup=speedup)  # (result, session)
    return clock.run(main(), speedup)


def _mavlogdump_sources(tlog: Path) -> dict[int, set[str]]:
    """Message types per source system, as pymavlink's mavlogdump.py reads the tlog."""
    out = subprocess.run(
        [
            str(VENV_BIN / "mavlogdump.py"),
            "--show-source",
            "--types",
            "HEARTBEAT,SET_POSITION_TARGET_LOCAL_NED,LOCAL_POSITION_NED",
            str(tlog),
        ],
        capture_output=True,
        text=True,
        timeout=120,
    )
    assert out.returncode == 0, out.stderr[-2000:]
    types_by_src: dict[int, set[str]] = {}
    for m in re.finditer(r"^\S+ \S+: (\w+) \{.*\} srcSystem=(\d+)", out.stdout, re.M):
        types_by_src.setdefault(int(m.group(2)), set()).add(m.group(1))
    return types_by_src


@pytest.mark.slow
def test_px4_runway_lap_over_udp_stays_on_track_lands_and_tlogs_both_sides(tmp_path):
    port = free_port()
    tlog = tmp_path / "px4.tlog"
    with SimProcess(
        "--autopilot", "px4", "--mavlink", f"udpout:127.0.0.1:{port}", "--speedup", str(SPEEDUP), "--seed", "1"
    ) as sim:
        # --speedup auto: on a loaded machine the sim cannot keep 10x, and a GCS at a fixed 10x would run ahead
        # of it (timeouts too short, the reference's setpoints leading a vehicle that lags); following the
        # sim's measured clock, the GCS slows down with it
        result, session = _fly(
            f"udpin:127.0.0.1:{port}", clock.AUTO, debug=False, track="runway", speed_m_s=5.0, tlog=tlog
        )
        disarmed = sim.wait_for_line(r"disarmed", 10.0)
    assert session.clock_follows >= 1 and session.clock_mismatch is None
    assert result.completed, result.exit_reason
    assert result.laps == 1 and result.autopilot == "px4"
    assert result.rms_cross_track_m < 0.75 and result.max_cross_track_m < 4.0, result.summary()
    assert result.rms_altitude_error_m < 0.5
    assert disarmed is not None, sim.output()[-2000:]
    assert "AUTO.LOITER" in sim.output().splitlines()[-3] or "AUTO.LOITER" in sim.output()  # hold after landing
    by_src = _mavlogdump_sources(tlog)
    assert {"HEARTBEAT", "SET_POSITION_TARGET_LOCAL_NED"} <= by_src[245]  # what we sent
    assert {"HEARTBEAT", "LOCAL_POSITION_NED"} <= by_src[1]  # what the vehicle sent
    print(f"px4 runway: {json.dumps(result.summary())}")


@pytest.mark.slow
def test_ardupilot_runway_lap_over_tcp_stays_on_track_and_lands(tmp_path):
    port = free_port(socket.SOCK_STREAM)
    with SimProcess(
        "--autopilot", "ardupilot", "--mavlink", f"tcpin:127.0.0.1:{port}", "--speedup", str(SPEEDUP), "--seed", "1"
    ) as sim:
        result, _ = _fly(f"tcp:127.0.0.1:{port}", debug=False, track="runway", speed_m_s=5.0)
        disarmed = sim.wait_for_line(r"disarmed", 10.0)
    assert result.completed, result.exit_reason
    assert result.laps == 1 and result.autopilot == "ardupilot"
    assert result.rms_cross_track_m < 0.75 and result.max_cross_track_m < 4.0, result.summary()
    assert disarmed is not None, sim.output()[-2000:]
    print(f"ardupilot runway: {json.dumps(result.summary())}")


@pytest.mark.parametrize("autopilot", ["px4", "ardupilot"])
def test_commands_survive_30_percent_packet_loss(autopilot):
    if autopilot == "px4":
        port = free_port()
        sim_url, gcs_url = f"udpout:127.0.0.1:{port}", f"udpin:127.0.0.1:{port}"
    else:
        port = free_port(socket.SOCK_STREAM)
        sim_url, gcs_url = f"tcpin:127.0.0.1:{port}", f"tcp:127.0.0.1:{port}"
    with SimProcess(
        "--autopilot", autopilot, "--mavlink", sim_url, "--speedup", str(SPEEDUP), "--loss", "0.3", "--seed", "5"
    ) as sim:
        result, _ = _fly(gcs_url, track="hover", duration_s=5.0)
        disarmed = sim.wait_for_line(r"disarmed", 10.0)
    assert result.completed, result.exit_reason  # arm, takeoff, mode changes, land all made it
    assert 0.15 < result.link_loss_fraction < 0.45  # the loss was real (sequence numbers)
    assert disarmed is not None
    # (whether a retry was needed here depends on which packets the wall-clock timing exposed to the loss;
    # tests/integration/test_flight_loss_retries.py shows the retries deterministically on virtual time)


def test_fly_command_writes_the_summary_and_exits_0_1_or_2(tmp_path):
    port = free_port()
    summary = tmp_path / "summary.json"
    with SimProcess("--autopilot", "px4", "--mavlink", f"udpout:127.0.0.1:{port}", "--speedup", str(SPEEDUP)):
        done = subprocess.run(
            [
                str(VENV_BIN / "brainpilot"),
                "fly",
                "--connect",
                f"udpin://127.0.0.1:{port}",
                "--track",
                "hover",
                "--duration",
                "3",
                "--speedup",
                str(SPEEDUP),
                "--summary-json",
                str(summary),
            ],
            capture_output=True,
            text=True,
            timeout=60,
        )
    assert done.returncode == 0, done.stderr
    data = json.loads(summary.read_text())
    for key in SUMMARY_FIELDS:
        assert key in data
    assert data["completed"] is True and data["track"] == "hover" and data["duration_s"] >= 3.0
    assert math.isfinite(data["rms_cross_track_m"])
    # nobody there: one line naming the link, non-zero exit
    silent = free_port()
    done = subprocess.run(
        [
            str(VENV_BIN / "brainpilot"),
            "fly",
            "--connect",
            f"udpin:127.0.0.1:{silent}",
            "--heartbeat-timeout",
            "2",
            "--speedup",
            "4",
        ],
        capture_output=True,
        text=True,
        timeout=30,
    )
    assert done.returncode == 1
    assert done.stderr.strip().count("\n") == 0 and "no heartbeat" in done.stderr
    # bad input: exit 2 before connecting
    done = subprocess.run(
        [str(VENV_BIN / "brainpilot"), "fly", "--connect", "udpin:127.0.0.1:1", "--control", "shared"],
        capture_output=True,
        text=True,
        timeout=30,
    )
    assert done.returncode == 2 and "--control" in done.stderr and "Traceback" not in done.stderr


def test_sigint_lands_before_exit():
    port = free_port()
    with SimProcess("--autopilot", "px4", "--mavlink", f"udpout:127.0.0.1:{port}", "--speedup", str(SPEEDUP)) as sim:
        with spawned(
            [
                str(VENV_BIN / "brainpilot"),
                "fly",
                "--connect",
                f"udpin:127.0.0.1:{port}",
                "--track",
                "line",
                "--speed",
                "3",
                "--speedup",
                str(SPEEDUP),
            ],
            stdout=subprocess.PIPE,
            stderr=subprocess.PIPE,
            text=True,
        ) as fly:
            assert sim.wait_for_line(r"-> OFFBOARD", 30.0), sim.output()[-2000:]
            assert fly.poll() is None
            fly.send_signal(signal.SIGINT)
            _, err = fly.communicate(timeout=30)
        disarmed = sim.wait_for_line(r"disarmed", 5.0)
        log = sim.output()
    assert fly.returncode == 1
    *before, last = err.strip().splitlines()
    assert last == "brainpilot fly: interrupted by SIGINT", err
    # the only other lines: the preflight audit's (`--preflight warn`, the default) failing checks on the
    # mock's PX4 defaults, one warning line each
    assert before and all("preflight: FAIL" in line for line in before), err
    assert disarmed is not None and "AUTO.LAND" in log, log[-2000:]


def test_hover_over_a_serial_pty_link():
    cable = PtyCable()
    try:
        vehicle_port, gcs_port = cable.paths
        with SimProcess(
            "--autopilot", "ardupilot", "--mavlink", f"{vehicle_port},57600", "--speedup", str(SPEEDUP)
        ) as sim:
            result, _ = _fly(f"serial://{gcs_port}:57600", track="hover", duration_s=3.0)
            disarmed = sim.wait_for_line(r"disarmed", 10.0)
    finally:
        cable.close()
    assert result.completed, result.exit_reason
    assert result.autopilot == "ardupilot" and disarmed is not None


@pytest.mark.parametrize("autopilot,pilot", [("px4", "POSCTL"), ("ardupilot", "LOITER")])
def test_rc_switch_scripted_in_sim_ends_fly_with_exit_3_and_nothing_after(tmp_path, autopilot, pilot):
    """End to end through two processes: `brainpilot sim --rc-script` flips the safety pilot's switch mid-track;
    `brainpilot fly` stops commanding, waits for the pilot to land it, writes the summary and exits 3."""
    port = free_port()
    summary = tmp_path / "summary.json"
    land = "0/0/-0.8/0" if autopilot == "px4" else None
    script = f"40:mode={pilot}," + (f"46:sticks={land}" if land else "46:mode=LAND")
    with SimProcess(
        "--autopilot",
        autopilot,
        "--mavlink",
        f"udpout:127.0.0.1:{port}",
        "--speedup",
        "5",
        "--seed",
        "1",
        "--rc-script",
        script,
    ) as sim:
        done = subprocess.run(
            [
                str(VENV_BIN / "brainpilot"),
                "fly",
                "--connect",
                f"udpin:127.0.0.1:{port}",
                "--track",
                "hover",
                "--duration",
                "300",
                "--speedup",
                "5",
                "--summary-json",
                str(summary),
            ],
            capture_output=True,
            text=True,
            timeout=120,
        )
        log = sim.output()
    assert done.returncode == 3, (done.returncode, done.stderr[-2000:])
    assert "Traceback" not in done.stderr
    data = json.loads(summary.read_text())
    assert data["exit_reason"].startswith("pilot took over") and f"to {pilot}" in data["exit_reason"], data
    assert data["completed"] is False and data["landing"] == "none"
    after = log[log.index(f"-> {pilot}") :]
    assert "disarmed" in after, log[-2000:]
    assert "-> AUTO.LAND" not in after and "-> GUIDED" not in after and "-> OFFBOARD" not in after, after[-2000:]
