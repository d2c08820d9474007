"""What the session tells a flight or a UI at once (`SessionEvent`s), and what the autopilot said (STATUSTEXT).

Owns: the event vocabulary (`EventKind`, a StrEnum: it equals its string, so sinks matching "link_lost" keep
working), the `SessionEvent` value and `announce` (stamped with the loop's clock); the autopilot's recent
STATUSTEXTs (logged, announced) and the reason a refusal carries (`StatusTexts.reason_since`).
Must not: decide what an event means for the flight, block, or read any clock but the loop's.
"""

from __future__ import annotations

import enum
import logging
from collections import deque
from dataclasses import dataclass, field
from typing import Any

from gcs.core.clock import now
from gcs.core.topic import Topic
from gcs.link import codec

log = logging.getLogger(__name__)

SEVERITY_WARNING = 4  # MAV_SEVERITY_WARNING: this and more severe are logged as warnings


class EventKind(enum.StrEnum):
    AUTOPILOT = "autopilot"  # the vehicle was found; text: px4 | ardupilot | generic
    LINK_LOST = "link_lost"
    LINK_REGAINED = "link_regained"
    MODE = "mode"  # text: the new mode; data: previous
    ARMED = "armed"  # text: armed | disarmed
    STATUSTEXT = "statustext"  # text: the autopilot's message; data: severity
    REBOOTED = "rebooted"  # data: last_ms, t_ms (time_boot_ms before and after)


@dataclass(frozen=True, slots=True)
class SessionEvent:
    """Something the flight (or a UI) should hear about at once."""

    t_s: float  # session clock, s
    kind: EventKind
    text: str
    data: dict = field(default_factory=dict)


def announce(events: Topic[SessionEvent], kind: EventKind, text: str, **data: Any) -> None:
    """Publish a `kind` event stamped now."""
    events.publish(SessionEvent(now(), kind, text, data))


class StatusTexts:
    """The vehicle's recent STATUSTEXTs: (session time, MAV_SEVERITY, text), newest last, at most 64."""

    def __init__(self, events: Topic[SessionEvent]) -> None:
        self._events = events
        self.recent: deque[tuple[float, int, str]] = deque(maxlen=64)

    def on_statustext(self, msg: Any, now_s: float) -> None:
        text = codec.statustext_text(msg)
        self.recent.append((now_s, msg.severity, text))
        (log.warning if msg.severity <= SEVERITY_WARNING else log.info)("vehicle: %s", text)
        announce(self._events, EventKind.STATUSTEXT, text, severity=msg.severity)

    def reason_since(self, t0_s: float) -> str:
        """The autopilot's most telling STATUSTEXT since t0 (warnings first), '' if none."""
        recent = [(t, sev, txt) for t, sev, txt in self.recent if t >= t0_s - 0.5]
        warn = [r for r in recent if r[1] <= SEVERITY_WARNING]
        pick = warn or recent
        return pick[-1][2] if pick else ""
