"""`brainpilot preflight` as a real command against `brainpilot sim` (ArduPilot personality) in a subprocess:
the default failsafes fail (exit 1), `--fix` without a terminal and without `--yes` changes nothing (exit 2, one
line), `--fix --yes` sets them (exit 0), and `--json` then says ok."""

from __future__ import annotations

import json
import subprocess
import sys

import pytest

from tests.support.procs import SimProcess, load_scaled

pytestmark = pytest.mark.timeout(load_scaled(240.0))  # hang guards, stretched on a loaded machine


def _preflight(port: str, *extra: str) -> subprocess.CompletedProcess:
    cmd = [sys.executable, "-m", "gcs", "preflight", "--connect", f"tcp:127.0.0.1:{port}", "--timeout", "10"]
    return subprocess.run(
        [*cmd, *extra], stdin=subprocess.DEVNULL, capture_output=True, text=True, timeout=load_scaled(90.0)
    )


def test_preflight_cli_fails_on_defaults_fix_needs_yes_then_passes():
    with SimProcess("--autopilot", "ardupilot", "--mavlink", "tcpin:127.0.0.1:0", "--seed", "2") as sim:
        port = sim.endpoints[0].rsplit(":", 1)[1]
        done = _preflight(port)
        assert done.returncode == 1, done.stderr
        failing = [line.split()[1] for line in done.stdout.splitlines() if line.startswith("FAIL")]
        assert failing == ["FS_GCS_ENABLE", "FENCE_ENABLE"], done.stdout
        assert "no GCS failsafe" in done.stdout
        refused = _preflight(port, "--fix")
        assert refused.returncode == 2, refused.stderr
        assert refused.stderr.strip().splitlines()[-1].startswith("brainpilot preflight: error: --fix: stdin is not")
        assert "FS_GCS_ENABLE 0 -> 5" in refused.stderr
        again = _preflight(port, "--json")
        assert again.returncode == 1 and not json.loads(again.stdout)["ok"]  # nothing was changed
        fixed = _preflight(port, "--fix", "--yes")
        assert fixed.returncode == 0, fixed.stdout + fixed.stderr
        assert "FS_GCS_ENABLE: 0 -> 5" in fixed.stderr and "FENCE_ENABLE: 0 -> 1" in fixed.stderr
        doc = json.loads(_preflight(port, "--json").stdout)
        assert doc["ok"] is True and doc["autopilot"] == "ardupilot" and doc["counts"]["fail"] == 0
