"""gcs.vehicle.events: event kinds compare equal to their old strings; STATUSTEXT history and reasons."""

from __future__ import annotations

import asyncio
import json

from pymavlink.dialects.v20 import ardupilotmega as mavlink

from gcs.core import clock
from gcs.core.topic import Topic
from gcs.vehicle.events import EventKind, SessionEvent, StatusTexts, announce


def _statustext(text: str, severity: int):
    return mavlink.MAVLink_statustext_message(severity, text.encode())


def test_event_kinds_are_their_strings_for_sinks_that_match_strings():
    assert {k.value for k in EventKind} == {
        "autopilot",
        "link_lost",
        "link_regained",
        "mode",
        "armed",
        "statustext",
        "rebooted",
    }
    assert EventKind.LINK_LOST == "link_lost" and EventKind.MODE in ("mode", "armed")
    assert f"{EventKind.REBOOTED}: x" == "rebooted: x"
    assert json.dumps({"kind": EventKind.STATUSTEXT}) == '{"kind": "statustext"}'


def test_statustexts_are_announced_and_the_reason_prefers_recent_warnings():
    async def main():
        events: Topic[SessionEvent] = Topic("events")
        got: list[SessionEvent] = []

        async def collect():
            async for ev in events.subscribe(maxsize=16):
                got.append(ev)

        task = asyncio.create_task(collect())
        await asyncio.sleep(0)
        texts = StatusTexts(events)
        loop = asyncio.get_running_loop()
        texts.on_statustext(_statustext("PreArm: old complaint", mavlink.MAV_SEVERITY_CRITICAL), loop.time())
        await asyncio.sleep(2.0)
        t0 = loop.time()
        texts.on_statustext(_statustext("PreArm: Battery low", mavlink.MAV_SEVERITY_WARNING), t0)
        texts.on_statustext(_statustext("Arming checks passed?", mavlink.MAV_SEVERITY_INFO), t0 + 0.1)
        announce(events, EventKind.LINK_LOST, "gone")
        await asyncio.sleep(0)
        task.cancel()
        return texts.reason_since(t0), texts.reason_since(t0 + 1.0), got, t0

    reason, later, got, t0 = clock.run(main(), speedup=float("inf"))
    assert reason == "PreArm: Battery low"  # a warning beats the newer info; the old one is out of range
    assert later == ""
    assert [(e.kind, e.text) for e in got] == [
        ("statustext", "PreArm: old complaint"),
        ("statustext", "PreArm: Battery low"),
        ("statustext", "Arming checks passed?"),
        ("link_lost", "gone"),
    ]
    assert all(isinstance(e.kind, EventKind) for e in got)
    assert got[1].data == {"severity": mavlink.MAV_SEVERITY_WARNING} and got[-1].t_s == t0
