"""The chaos soak's short version (the 30-minute one is `make soak`, seeds 0..19): for seed 0 a 2-minute
shared-control flight on the in-process mock under every recoverable fault type (loss up to 40 %, latency,
jitter, reordered and duplicated frames, loss bursts, outages, gusts, a weak motor, BCI dropouts and garbage
bursts), then a flight ending in an autopilot reboot and one ending in a pilot takeover. Virtual time, asyncio
debug checks on (tests.support.harness.run_debug). Every invariant of tests.soak.run must hold on every sample,
and every fault type must be shown to have occurred (its count, not just its schedule). A failure names the
command that reproduces it."""

from __future__ import annotations

import pytest

from tests.soak.faults import FaultKind, draw_schedule
from tests.soak.report import EVIDENCE, summarize
from tests.soak.run import INVARIANTS, run_seed
from tests.support.harness import run_debug
from tests.support.procs import load_scaled

MINUTES = 2.0


def test_a_seed_draws_the_same_schedule_and_every_fault_type():
    a, b = draw_schedule(5, MINUTES), draw_schedule(5, MINUTES)
    assert a == b and a != draw_schedule(6, MINUTES)
    assert set(a.scheduled()) == {k.value for k in FaultKind}
    assert max(f.params["loss"] for f in a.of(FaultKind.LOSS)) >= 0.25
    assert all(f.params["loss"] <= 0.4 for f in a.of(FaultKind.LOSS))
    assert all(1.0 <= f.duration_s <= 10.0 for f in a.of(FaultKind.OUTAGE))


# ~20 s of CPU; the limit only catches a hang, stretched on a loaded machine (it has taken 10x longer there)
@pytest.mark.slow
@pytest.mark.timeout(load_scaled(240.0))
@pytest.mark.parametrize("seed", [0])  # one seed in `make test`: `make soak` flies seeds 0..19 for 30 minutes each
def test_soak_short_has_no_violation_and_every_fault_occurs(seed):
    rec = run_seed(seed, MINUTES, runner=run_debug)
    summary = summarize([rec])
    assert set(rec["checks"]) == set(INVARIANTS) and all(rec["checks"][k] > 0 for k in INVARIANTS), rec["checks"]
    assert summary["total_violations"] == 0, f"{rec['examples']}\nreproduce: {rec['reproduce']}"
    assert summary["faults_missing"] == [], summary["occurred_detail"]
    assert all(summary["faults_occurred"][k.value] > 0 for k in EVIDENCE)
    assert rec["flights"]["long"]["exit_reason"] == "completed"
    assert rec["flights"]["reboot"]["exit_reason"].startswith("the autopilot rebooted")
    assert rec["flights"]["takeover"]["exit_reason"].startswith("pilot took over")


@pytest.mark.timeout(load_scaled(240.0))
def test_the_soak_catches_a_gcs_that_keeps_streaming_after_a_takeover(monkeypatch):
    """The invariants bite: with the stream's off switch broken, the takeover flight is a violation."""
    from gcs.flight.streamer import SetpointStreamer

    monkeypatch.setattr(SetpointStreamer, "disable", lambda self: None)
    rec = run_seed(3, MINUTES, legs=("takeover",))
    assert rec["violations"]["ending"] >= 1
    assert any("commanded after it" in e for e in rec["examples"]), rec["examples"]


@pytest.mark.timeout(load_scaled(120.0))
def test_a_reboot_between_heartbeats_sends_no_setpoint_to_the_new_autopilot():
    """Found by the soak (seed 1, 10 minutes): the reboot was seen on telemetry before the new autopilot's first
    HEARTBEAT, the session still said armed, and the landing chain streamed a GCS descent to a vehicle on the
    ground. A rebooted autopilot is disarmed from the moment the reboot is seen."""
    rec = run_seed(1, 10.0, legs=("reboot",))
    assert rec["violations"]["ending"] == 0, rec["examples"]
    assert rec["flights"]["reboot"]["exit_reason"].startswith("the autopilot rebooted")
