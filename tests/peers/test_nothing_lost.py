"""Nothing lost on a crash: `brainpilot fly` killed with SIGKILL mid-flight (no handler runs, no file is
closed) leaves a tlog, a replay recording and a log file that read back up to the last second before the kill,
and the summary written before take-off says the flight did not finish and where those files are.

At --speedup 1 (tlog stamps are then wall time) against `brainpilot sim` in a subprocess."""

from __future__ import annotations

import json
import signal
import subprocess
import sys
import time
from datetime import datetime
from pathlib import Path

from pymavlink import mavutil

from bci_adapters.replay_format import load
from tests.support.ports import free_port
from tests.support.procs import SimProcess, spawned

BRAINPILOT = str(Path(sys.executable).parent / "brainpilot")


def test_sigkill_mid_flight_leaves_tlog_recording_and_log_readable_to_the_last_second(tmp_path):
    port = free_port()
    tlog, rec, logf, summary = (tmp_path / n for n in ("f.tlog", "bci.jsonl", "fly.log", "summary.json"))
    args = [
        BRAINPILOT,
        "fly",
        "--connect",
        f"udpin:127.0.0.1:{port}",
        "--control",
        "shared",
        "--bci",
        "sim:accuracy=0.9,period=0.5,latency=0.2,seed=1",
        "--track",
        "runway",
        "--duration",
        "300",
        "--speedup",
        "1",
        "--tlog",
        str(tlog),
        "--record",
        str(rec),
        "--log-file",
        str(logf),
        "--summary-json",
        str(summary),
        "--status",
        "off",
    ]
    with (
        SimProcess("--autopilot", "px4", "--mavlink", f"udpout:127.0.0.1:{port}", "--speedup", "1") as sim,
        spawned(args, stdout=subprocess.DEVNULL, stderr=subprocess.PIPE) as fly,
    ):
        assert sim.wait_for_line(r"-> OFFBOARD", 90.0), sim.output()[-2000:]
        t_track = time.time()
        time.sleep(4.0)
        t_kill = time.time()
        fly.send_signal(signal.SIGKILL)
        fly.wait(10)
    assert fly.returncode == -signal.SIGKILL

    # the summary from before take-off: not finished, and where the partial files are
    data = json.loads(summary.read_text())
    assert data["partial"] is True and data["completed"] is False
    assert "did not finish" in data["exit_reason"]
    assert data["files"] == {"tlog": str(tlog), "record": str(rec), "log": str(logf), "rerun": None}

    # the tlog reads back (pymavlink) up to within a second of the kill, setpoints from us included
    m = mavutil.mavlink_connection(str(tlog))
    last = last_setpoint = 0.0
    n = 0
    while (msg := m.recv_match()) is not None:
        n += 1
        last = msg._timestamp
        if msg.get_type() == "SET_POSITION_TARGET_LOCAL_NED":
            last_setpoint = msg._timestamp
    m.close()
    assert n > 100
    assert t_kill - 1.0 <= last <= t_kill + 0.1, (t_kill, last)
    assert t_kill - 1.0 <= last_setpoint, (t_kill, last_setpoint)

    # the replay recording parses whole (the replay reader's strict validation) and reaches the kill
    entries = load(str(rec)).entries
    assert len(entries) >= 4
    assert entries[-1].t_s >= (t_kill - t_track) - 1.5, (entries[-1].t_s, t_kill - t_track)

    # the log file: every line complete, the last within a second of the kill
    lines = logf.read_text(encoding="utf-8").splitlines()
    assert lines and all(line[:4].isdigit() for line in lines)
    t_last = datetime.strptime(lines[-1][:23], "%Y-%m-%d %H:%M:%S,%f").timestamp()
    assert t_kill - 1.0 <= t_last <= t_kill + 0.1, (t_kill, lines[-1])
