"""The stop buttons typed on a pty (the operator's terminal) in a shared-control flight through `brainpilot fly`'s
path (`tests/peers/test_e2e_bci_flights.py`'s `run_flight`): a single K only warns and the flight goes on;
K K force-disarms at once ('killed by the operator'); E brakes to a hover and lands."""

from __future__ import annotations

import os

import pytest

from gcs.flight.supervision import ESTOPPED, KILLED
from tests.peers.test_e2e_bci_flights import LIVE_SPEEDUP, Sample, run_flight

SPEEDUP = str(LIVE_SPEEDUP)


@pytest.mark.parametrize("button", ["kill", "estop"])
def test_stop_buttons_from_the_keyboard_through_a_pty(button):
    master, slave = os.openpty()
    path = os.ttyname(slave)
    marks: dict[str, float] = {}

    def on_sample(s: Sample) -> None:
        if s.phase != "track":
            return
        t = s.t_s - marks.setdefault("track", s.t_s)
        if button == "kill" and t >= 3.0 and "k1" not in marks:
            marks["k1"] = t
            os.write(master, b"K")  # one press: a warning, nothing else
        elif t >= 6.0 and "press" not in marks:
            marks["press"] = t
            os.write(master, b"KK" if button == "kill" else b"E")

    try:
        run = run_flight(
            ["--control", "shared", "--bci", f"keyboard:tty={path}", "--duration", "60", "--speedup", SPEEDUP],
            LIVE_SPEEDUP,
            on_sample=on_sample,
        )
    finally:
        os.close(master)
        os.close(slave)
    r = run.result
    assert not r.completed
    assert 6.0 <= r.duration_s <= 7.5, (r.duration_s, marks)  # the single K at 3 s did not end it
    if button == "kill":
        assert r.killed and not r.estop and r.exit_reason == KILLED, r.exit_reason
        assert run.summary["killed"] is True and r.landing == "none"
    else:
        assert r.estop and not r.killed and r.exit_reason.startswith(ESTOPPED), r.exit_reason
        assert run.summary["estop"] is True and r.landing == "land_command"
        assert run.samples[-1].phase in ("landing", "landed")
    assert run.law.filter.log.count("accepted", "land") == 0  # not the BCI's land: no command at all
