"""`brainpilot fly --speedup auto` against `brainpilot sim --speedup 7` (both CLIs, real UDP): the GCS measures the
sim's clock from time_boot_ms, runs its own loop at that pace, and flies a lap with the tracking of the same lap
flown in-process at 1x (virtual time); and a GCS at 5x against a 1x sim says so, by name, once."""

from __future__ import annotations

import asyncio
import json
import logging
import subprocess
import sys
from pathlib import Path

import pytest

from gcs.core import clock
from tests.support.harness import run_debug
from tests.support.mock import fly_on_mock, session_on
from tests.support.ports import free_port
from tests.support.procs import SimProcess, load_scaled

pytestmark = pytest.mark.timeout(load_scaled(240.0))  # hang guards, stretched on a loaded machine

VENV_BIN = Path(sys.executable).parent
SIM_SPEEDUP = 7.0
TRACK = dict(straight_m=60.0, radius_m=20.0)  # a short runway: 246 m, ~50 s at 5 m/s (7 s of wall at 7x)
CONFIG = """
[track]
name = "runway"
speed_m_s = 5.0
[track.runway]
straight_m = 60.0
radius_m = 20.0
[rerun]
mode = "off"
"""


def _fly_cli(tmp_path: Path, port: int, speedup: str, *extra: str, timeout_s: float = load_scaled(90.0)):
    config = tmp_path / "brainpilot.toml"
    config.write_text(CONFIG)
    summary = tmp_path / f"summary-{speedup}.json"
    done = subprocess.run(
        [
            str(VENV_BIN / "brainpilot"),
            "fly",
            "--connect",
            f"udpin:127.0.0.1:{port}",
            "--config",
            str(config),
            "--speedup",
            speedup,
            "--status",
            "off",
            "--summary-json",
            str(summary),
            "-v",
            *extra,
        ],
        capture_output=True,
        text=True,
        timeout=timeout_s,
    )
    return done, (json.loads(summary.read_text()) if summary.exists() else None)


@pytest.mark.slow
def test_speedup_auto_flies_a_lap_against_a_7x_sim_with_the_tracking_of_1x(tmp_path):
    async def reference():
        result, _, _ = await fly_on_mock(dict(track="runway", speed_m_s=5.0, track_dims=TRACK), "px4", seed=1)
        return result

    at_1x = clock.run(reference(), float("inf"))  # in-process, virtual time: the vehicle at our pace exactly
    assert at_1x.completed, at_1x.exit_reason
    port = free_port()
    sim_args = ("--autopilot", "px4", "--mavlink", f"udpout:127.0.0.1:{port}", "--seed", "1")
    with SimProcess(*sim_args, "--speedup", str(SIM_SPEEDUP)) as sim:
        done, summary = _fly_cli(tmp_path, port, "auto")
        sim_output = sim.output()
    assert done.returncode == 0, done.stderr[-3000:]
    assert summary is not None and summary["completed"] and summary["laps"] == 1
    assert summary["rms_cross_track_m"] == pytest.approx(at_1x.rms_cross_track_m, abs=0.25), (summary, at_1x)
    assert summary["max_cross_track_m"] < at_1x.max_cross_track_m + 1.0
    # the GCS locked on the sim's clock (fly -v logs it)
    assert "--speedup auto: the vehicle's clock runs at" in done.stderr, done.stderr[-3000:]
    locked = float(done.stderr.split("--speedup auto: the vehicle's clock runs at ")[1].split("x")[0])
    if "the machine cannot keep up" not in sim_output:  # a loaded machine slows the sim, and us with it
        assert locked == pytest.approx(SIM_SPEEDUP, rel=0.05)
    assert "use --speedup" not in done.stderr  # following the clock: no mismatch to warn about


def test_a_gcs_at_5x_against_a_1x_sim_says_so_once_by_name_and_blames_no_other_gcs(caplog):
    """The issue's case: `sim` at 1x, the GCS at `--speedup 5` (here its session, on the ScaledTimeLoop that `fly
    --speedup 5` runs). Telemetry arrives at a fifth of the asked rate per GCS second: that is the clock, which
    time_boot_ms shows; one warning names both rates and the fix, and the rate watch does not blame another GCS
    (it used to, ~75 times a flight)."""
    caplog.set_level(logging.WARNING)
    port = free_port()

    async def main():
        async with session_on(f"udpin:127.0.0.1:{port}") as rig:
            await rig.session.wait_heartbeat(5.0 * 5)
            await asyncio.sleep(12.0 * 5)  # 12 s of wall
            return rig.session.vclock.rate, rig.session.clock_mismatch, rig.session.rate_rerequests

    with SimProcess("--autopilot", "px4", "--mavlink", f"udpout:127.0.0.1:{port}", "--speedup", "1"):
        rate, mismatch, rerequests = run_debug(main, speedup=5.0)
    warnings = [r.getMessage() for r in caplog.records if r.levelno >= logging.WARNING]
    assert rate == pytest.approx(0.2, rel=0.05)
    assert mismatch is not None and warnings.count(mismatch) == 1, warnings
    assert "the vehicle's clock runs at 1.0x real time (measured over" in mismatch, mismatch
    assert "brainpilot at 5.0x (--speedup 5): use --speedup 1 or --speedup auto" in mismatch
    assert not any("another GCS" in w for w in warnings), warnings
    assert rerequests == 0
