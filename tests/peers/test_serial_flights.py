"""Flights over a serial link, end to end: `brainpilot sim` on one end of a pty null-modem cable, the GCS (pyserial,
`gcs.link.serial_transport`) on the other, at 115 200 and 921 600 baud; a baud the port refuses ends
`brainpilot fly` with one line naming the port and the baud, exit 2, before anything is sent."""

from __future__ import annotations

import subprocess
import sys
from pathlib import Path

import pytest

from gcs.flight.build import build_flight
from gcs.flight.flight import FlightConfig
from tests.support.harness import run_debug
from tests.support.io import PtyCable
from tests.support.procs import SimProcess

SPEEDUP = 10.0
VENV_BIN = Path(sys.executable).parent


@pytest.mark.parametrize("autopilot,baud", [("px4", 115200), ("ardupilot", 921600)])
def test_a_flight_over_a_pty_at_high_baud(autopilot, baud):
    with PtyCable() as cable:
        vehicle_port, gcs_port = cable.paths
        with SimProcess(
            "--autopilot", autopilot, "--mavlink", f"{vehicle_port},{baud}", "--speedup", str(SPEEDUP)
        ) as sim:

            async def main():
                flight = build_flight(
                    FlightConfig(connect=f"{gcs_port},{baud}", track="hover", duration_s=3.0, heartbeat_timeout_s=60)
                )
                return await flight.run(), flight

            result, flight = run_debug(main, speedup=SPEEDUP)
            disarmed = sim.wait_for_line(r"disarmed", 10.0)
        relayed = cable.relayed
    assert result.completed, result.exit_reason
    assert result.autopilot == autopilot and disarmed is not None
    transport = flight.link.transport
    assert transport.endpoint.baud == baud and transport.hangups == 0
    assert transport.bytes_received > 10_000 and transport.bytes_sent > 1_000  # telemetry down, setpoints up
    assert relayed >= transport.bytes_received + transport.bytes_sent


def test_a_baud_the_port_refuses_ends_fly_with_one_line_and_exit_2():
    with PtyCable() as cable:
        port = cable.paths[1]
        done = subprocess.run(
            [str(VENV_BIN / "brainpilot"), "fly", "--connect", f"{port},4294967296", "--status", "off"],
            capture_output=True,
            text=True,
            timeout=60,
        )
        relayed = cable.relayed
    assert done.returncode == 2, done.stderr
    assert done.stderr.count("\n") == 1 and "Traceback" not in done.stderr, done.stderr
    assert f"{port} does not support 4294967296 baud" in done.stderr
    assert relayed == 0  # nothing reached the other end
