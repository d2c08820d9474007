"""`brainpilot fly --lsl-out NAME`: brainpilot's side of the experiment as two LSL outlets, recorded by a pylsl
inlet in another process (what LabRecorder does) during a shared-control flight on the mock at 1x: the marker
stream holds every authority hand-over the summary counts, and the state stream carries its channel metadata
and time stamps that match the flight's tlog (the LOCAL_POSITION_NED each sample came from) within 5 ms."""

from __future__ import annotations

import json
import subprocess
import sys
import time
import uuid
from pathlib import Path

import pytest

from gcs.sinks.lsl import STATE_CHANNELS
from tests.peers.test_e2e_bci_flights import run_flight
from tests.support.procs import end

pytestmark = pytest.mark.needs("lsl")

RECORDER = Path(__file__).resolve().parents[1] / "data" / "bci" / "lsl_recorder.py"


def _tlog_position_stamps(tlog: Path, srcsys: int = 1) -> list[float]:
    """The tlog's stamps (s, the flight's wall-time base + session time) of the vehicle's state telemetry
    (LOCAL_POSITION_NED, ATTITUDE: a state sample is stamped with the newest of them)."""
    from pymavlink import mavutil

    m = mavutil.mavlink_connection(str(tlog))
    out = []
    while (msg := m.recv_match(type=["LOCAL_POSITION_NED", "ATTITUDE"])) is not None:
        if msg.get_srcSystem() == srcsys:
            out.append(msg._timestamp)
    m.close()
    return out


def test_lsl_outlets_recorded_in_another_process_match_the_summary_and_the_tlog(tmp_path):
    name = f"bp-{uuid.uuid4().hex[:8]}"
    out = tmp_path / "rec.json"
    tlog = tmp_path / "flight.tlog"
    rec = subprocess.Popen([sys.executable, str(RECORDER), name, str(out), "120"], stdout=subprocess.PIPE, text=True)
    try:
        run = run_flight(
            [
                "--control",
                "shared",
                "--bci",
                "sim:accuracy=0.75,period=0.5,latency=0.2,seed=3",
                "--track",
                "runway",
                "--duration",
                "12",
                "--altitude",
                "2",
                "--lsl-out",
                name,
                "--tlog",
                str(tlog),
            ],
            1.0,
        )
        out_text, _ = rec.communicate(timeout=60)
    finally:
        end(rec)
    assert run.result.completed, run.result.exit_reason
    assert "ready" in out_text and "done" in out_text, out_text
    data = json.loads(out.read_text())

    # metadata: names, types, source ids, channels with labels and units
    ev, st = data["events_info"], data["state_info"]
    assert ev["type"] == "Markers" and ev["source_id"] == f"brainpilot-{name}-events" and ev["channel_count"] == 1
    assert st["source_id"] == f"brainpilot-{name}-state" and st["channel_count"] == len(STATE_CHANNELS)
    assert [(c["label"], c["unit"], c["type"]) for c in st["channels"]] == list(STATE_CHANNELS)
    assert st["nominal_srate"] > 0

    # the marker stream holds every authority hand-over the summary counts
    events = [json.loads(text) for _, text in data["events"]]
    handovers = [e for e in events if e["event"] == "authority"]
    assert run.summary["switches"] >= 2, run.summary  # the check below must not be vacuous
    assert len(handovers) == run.summary["switches"], (len(handovers), run.summary["switches"])
    assert {e["holder"] for e in handovers} <= {"brain", "assistant"}
    assert any(e["event"] == "phase" and e["phase"] == "track" for e in events)
    assert (
        sum(e["event"] == "bci" and e["action"] == "received" for e in events) == run.summary["bci_commands_received"]
    )
    assert events[-1]["event"] == "end"
    for (stamp, _text), e in zip(data["events"], events, strict=True):  # on LSL's clock at the event's time
        assert abs((stamp - data["events"][0][0]) - (e["t_s"] - events[0]["t_s"])) < 0.005, (e, stamp)

    # the state stream's stamps: each sample lines up with its LOCAL_POSITION_NED in the tlog within 5 ms
    rows = data["state"]
    assert len(rows) > 100
    t_col = [c[0] for c in STATE_CHANNELS].index("session_time")
    tlog_writer = run.flight.link.tlog
    epoch0, t0 = tlog_writer._epoch_us / 1e6, tlog_writer._t0
    positions = _tlog_position_stamps(tlog)
    assert positions
    offsets, nearest = [], []
    for stamp, row in rows:
        predicted_tlog = epoch0 + (row[t_col] - t0)  # where the tlog put the message this sample came from
        offsets.append(stamp - predicted_tlog)
        nearest.append(min(abs(p - predicted_tlog) for p in positions))
    offsets.sort()
    median = offsets[len(offsets) // 2]
    assert offsets[-1] - median < 0.005 and median - offsets[0] < 0.005, (offsets[0], median, offsets[-1])
    assert max(nearest) < 0.001, max(nearest)  # every state sample is a telemetry frame of the tlog
    # and the constant offset is just LSL's clock minus wall time (the tlog's base), nothing else
    import pylsl

    assert abs(median - (pylsl.local_clock() - time.time())) < 0.05, median
