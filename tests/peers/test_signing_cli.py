"""MAVLink 2 signing through the commands a user runs, against `brainpilot sim --autopilot ardupilot` with two
links (the first is its USB channel): `brainpilot signing keygen`, `signing setup --secure-link` over the first
link, then `brainpilot fly` over the second: without the key it cannot arm the vehicle, with `--signing-key`
it flies and its summary counts the signed frames."""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

import pytest

from tests.support.ports import free_port
from tests.support.procs import SimProcess, load_scaled

BRAINPILOT = str(Path(sys.executable).parent / "brainpilot")
SPEEDUP = "5"
CLI_TIMEOUT_S = load_scaled(90.0)  # a hang guard, stretched on a loaded machine
pytestmark = pytest.mark.timeout(4 * CLI_TIMEOUT_S)  # five commands, two of them flights


def _bp(*args: str, timeout: float = CLI_TIMEOUT_S) -> subprocess.CompletedProcess:
    return subprocess.run(
        [BRAINPILOT, *args], capture_output=True, text=True, timeout=timeout, stdin=subprocess.DEVNULL
    )


def test_keygen_setup_over_usb_then_only_the_signed_flight_commands_the_vehicle(tmp_path):
    key = tmp_path / "vehicle.key"
    made = _bp("signing", "keygen", str(key))
    assert made.returncode == 0 and key.stat().st_mode & 0o777 == 0o600, made.stderr
    usb, radio = free_port(), free_port()
    with SimProcess(
        "--autopilot",
        "ardupilot",
        "--mavlink",
        f"udpout:127.0.0.1:{usb}",
        "--mavlink",
        f"udpout:127.0.0.1:{radio}",
        "--speedup",
        SPEEDUP,
        "--seed",
        "1",
    ):
        refused = _bp("signing", "setup", "--connect", f"udpin:127.0.0.1:{usb}", "--key", str(key))
        assert refused.returncode == 2 and "--secure-link" in refused.stderr, refused.stderr
        done = _bp("signing", "setup", "--connect", f"udpin:127.0.0.1:{usb}", "--key", str(key), "--secure-link")
        assert done.returncode == 0, (done.stdout, done.stderr[-2000:])
        assert "signs with the key" in done.stdout
        fly = ["fly", "--connect", f"udpin:127.0.0.1:{radio}", "--track", "hover", "--duration", "3"]
        fly += ["--altitude", "3", "--speedup", SPEEDUP, "--status", "off"]
        # the heartbeat wait is in the GCS's loop time, 5x the wall's: 30 s of it was 6 wall seconds, which one
        # run at load 6 did not see a heartbeat in; a hang guard of 30 wall seconds instead
        fly += ["--heartbeat-timeout", f"{30 * float(SPEEDUP):g}"]
        unsigned = _bp(*fly)
        assert unsigned.returncode == 1, (unsigned.returncode, unsigned.stderr[-2000:])
        summary = tmp_path / "summary.json"
        signed = _bp(*fly, "--signing-key", str(key), "--summary-json", str(summary))
        assert signed.returncode == 0, signed.stderr[-2000:]
    data = json.loads(summary.read_text())
    assert data["completed"] is True
    assert data["signing"]["signed_out"] > 50 and data["signing"]["good_in"] > 50
    assert data["signing"]["rejected_in"] == 0
