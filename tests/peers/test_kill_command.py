"""`brainpilot kill --connect URL [--yes]` against `brainpilot sim` in a subprocess: the vehicle is armed and
climbing (by our own session, in-process), then the kill command, a separate process, force-disarms it and the
mock reports the forced disarm. Without a terminal and without --yes it sends nothing and exits 2."""

from __future__ import annotations

import asyncio
import subprocess
import sys
from pathlib import Path

from tests.support.mock import session_on
from tests.support.ports import free_port
from tests.support.procs import SimProcess

BRAINPILOT = str(Path(sys.executable).parent / "brainpilot")
SPEEDUP = 10.0


async def _arm_and_climb(url: str) -> None:
    async with session_on(url) as rig:
        s = rig.session
        await s.wait_heartbeat(30.0)
        await s.wait_ready(60.0)
        await s.arm(retry_for_s=30.0)
        await s.takeoff(5.0)
        assert s.armed and -s.state.pos_ned_m[2] > 3.0


def _kill(url: str, *extra: str, timeout: float = 60.0) -> subprocess.CompletedProcess:
    return subprocess.run(
        [BRAINPILOT, "kill", "--connect", url, *extra],
        stdin=subprocess.DEVNULL,
        capture_output=True,
        text=True,
        timeout=timeout,
    )


def test_brainpilot_kill_force_disarms_a_flying_sim_and_the_mock_reports_it():
    port = free_port()
    url = f"udpin:127.0.0.1:{port}"
    with SimProcess(
        "--autopilot", "px4", "--mavlink", f"udpout:127.0.0.1:{port}", "--speedup", str(SPEEDUP), "--seed", "1"
    ) as sim:
        asyncio.run(_arm_and_climb(url))
        refused = _kill(url, timeout=20.0)  # no tty, no --yes: nothing sent
        assert refused.returncode == 2, refused
        assert refused.stderr.strip().count("\n") == 0 and "--yes" in refused.stderr, refused.stderr
        assert sim.wait_for_line(r"forced in the air", 0.5) is None
        done = _kill(url, "--yes")
        assert done.returncode == 0, (done.stdout, done.stderr[-2000:])
        assert "killed: force disarmed" in done.stdout, done.stdout
        line = sim.wait_for_line(r"disarmed \(external command, forced in the air\)", 10.0)
    assert line is not None, sim.output()[-2000:]
