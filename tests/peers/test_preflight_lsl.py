"""`brainpilot preflight --bci lsl:...` against a real pylsl outlet in another process: the BCI row passes with
the stream's rate while it publishes, and fails naming the stream when none matches."""

from __future__ import annotations

import json
import subprocess
import sys
import uuid
from pathlib import Path

import pytest

from tests.support.procs import SimProcess, end, spawned

pytestmark = pytest.mark.needs("lsl")

OUTLET = Path(__file__).resolve().parents[1] / "data" / "bci" / "lsl_outlet.py"


def _bci_row(port: str, spec: str) -> dict:
    cmd = [sys.executable, "-m", "gcs", "preflight", "--connect", f"tcp:127.0.0.1:{port}", "--bci", spec, "--json"]
    done = subprocess.run(cmd, stdin=subprocess.DEVNULL, capture_output=True, text=True, timeout=90)
    assert done.returncode in (0, 1), done.stderr
    (row,) = [c for c in json.loads(done.stdout)["checks"] if c["name"] == "BCI source"]
    return row


def test_preflight_bci_row_on_a_live_and_a_missing_lsl_stream():
    name = f"bp-preflight-{uuid.uuid4().hex[:10]}"  # unique: another test run may publish beside this one
    outlet = [sys.executable, str(OUTLET), "markers", name, name, "forward,hover", "0.1"]
    with (
        SimProcess("--autopilot", "ardupilot", "--mavlink", "tcpin:127.0.0.1:0", "--seed", "3") as sim,
        spawned(outlet, stdout=subprocess.PIPE, stderr=subprocess.DEVNULL, text=True) as proc,
    ):
        assert proc.stdout.readline().strip() == "ready"
        port = sim.endpoints[0].rsplit(":", 1)[1]
        live = _bci_row(port, f"lsl:name={name},timeout=5")
        end(proc, kill=True)
        missing = _bci_row(port, f"lsl:name={name}-none,timeout=0.5")
    assert live["status"] == "pass", live
    rate = float(live["found"].split()[0])
    assert 5.0 <= rate <= 12.0, live  # one marker per 0.1 s
    assert missing["status"] == "fail" and "no LSL stream matching" in missing["found"], missing
