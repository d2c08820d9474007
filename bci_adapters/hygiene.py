"""Command hygiene shared by all adapters: what counts as the operator's current command, and why not.

Owns `CommandLog` (every command received, accepted, dropped or gated, with its reason, plus counters) and
the pure `CommandFilter`. No clock is read here: callers pass `now_s` (session clock). Rules, in order:

1. malformed (non-finite time or confidence, confidence outside [0, 1]) → dropped;
2. intent outside the vocabulary, or a label that maps to no intent (`reject_label`) → dropped, counted;
3. older than `max_age_s` on arrival, or from the future → dropped;
4. confidence below `min_confidence` → gated;
5. dwell: a *new* intent becomes current only after `dwell` consecutive decisions agree → gated until then;
6. refractory: a new intent within `refractory_s` of the last change of intent → gated.
   Repeats of the current intent always pass (they refresh it), so a steady decoder stream stays fresh.

`current(now_s)` is the last accepted command while it is younger than `max_age_s`, else None: a stale
command counts as no command, so the arbiter gives authority to the assistant or holds.
"""

from __future__ import annotations

import logging
import math
from collections import Counter, deque
from collections.abc import Iterable
from dataclasses import dataclass
from typing import Any

from gcs.core.topic import Topic
from gcs.core.types import DEFAULT_VOCABULARY, BciCommand, Intent

from . import labels

log = logging.getLogger(__name__)

DEFAULT_MAX_AGE_S = 1.0
FUTURE_TOLERANCE_S = 0.1  # clock-correction jitter tolerated before a stamp counts as "from the future"

RECEIVED, ACCEPTED, DROPPED, GATED, STALE = "received", "accepted", "dropped", "gated", "stale"


@dataclass(frozen=True, slots=True)
class LogEntry:
    """One hygiene event. `action` is received|accepted|dropped|gated|stale; `reason` is a short code."""

    t_s: float  # session clock when it happened, s
    action: str
    reason: str
    source: str = ""
    label: str = ""
    intent: str = ""
    confidence: float = float("nan")
    detail: str = ""


class CommandLog:
    """Bounded log of hygiene events plus unbounded counters `(action, reason) -> n`.

    One instance can be shared by an adapter (for samples it cannot even turn into commands) and the
    `CommandFilter`; pass it to adapters as `AdapterContext.extra["command_log"]`. With `topic`, every entry
    is also published there as it is recorded (the flight's observers read it).
    """

    def __init__(self, maxlen: int = 10_000, topic: Topic[LogEntry] | None = None) -> None:
        self.entries: deque[LogEntry] = deque(maxlen=maxlen)
        self.counts: Counter[tuple[str, str]] = Counter()
        self.topic = topic

    def record(
        self,
        t_s: float,
        action: str,
        reason: str,
        *,
        source: str = "",
        label: str = "",
        intent: Intent | str | None = None,
        confidence: float = float("nan"),
        detail: str = "",
    ) -> None:
        entry = LogEntry(
            t_s,
            action,
            reason,
            source,
            label,
            intent.value if isinstance(intent, Intent) else (intent or ""),
            confidence,
            detail,
        )
        self.entries.append(entry)
        self.counts[(action, reason)] += 1
        if self.topic is not None:
            self.topic.publish(entry)
        level = logging.DEBUG if action in (RECEIVED, ACCEPTED) else logging.INFO
        log.log(level, "bci %s %s: %s %s %s", action, reason, source, label or entry.intent, detail)

    def record_command(self, t_s: float, action: str, reason: str, cmd: BciCommand, detail: str = "") -> None:
        """`record` an event about `cmd`, with its source, label, intent and confidence."""
        self.record(
            t_s,
            action,
            reason,
            source=cmd.source,
            label=cmd.label,
            intent=cmd.intent,
            confidence=cmd.confidence,
            detail=detail,
        )

    def drop_sample(
        self, t_s: float, reason: str, *, source: str, label: str, confidence: float = float("nan"), detail: str = ""
    ) -> None:
        """A sample that never became a `BciCommand`: `record` it received, then dropped for `reason`."""
        self.record(t_s, RECEIVED, "sample", source=source, label=label)
        self.record(t_s, DROPPED, reason, source=source, label=label, confidence=confidence, detail=detail)

    def count(self, action: str, reason: str | None = None) -> int:
        if reason is None:
            return sum(n for (a, _), n in self.counts.items() if a == action)
        return self.counts[(action, reason)]

    def summary(self) -> dict[str, int]:
        """Flat counters, e.g. {'received': 12, 'dropped.unknown_label': 2, 'gated.low_confidence': 3}."""
        out: dict[str, int] = {}
        for (action, reason), n in sorted(self.counts.items()):
            key = action if action in (RECEIVED, ACCEPTED) else f"{action}.{reason}"
            out[key] = out.get(key, 0) + n
        return out


class CommandFilter:
    """Decides the operator's current command from a stream of `BciCommand`s (pure; time passed in)."""

    def __init__(
        self,
        *,
        max_age_s: float = DEFAULT_MAX_AGE_S,
        min_confidence: float = 0.0,
        dwell: int = 1,
        refractory_s: float = 0.0,
        vocabulary: Iterable[Intent] | None = DEFAULT_VOCABULARY,
        log: CommandLog | None = None,
    ) -> None:
        if not max_age_s > 0:
            raise ValueError(f"max_age_s must be > 0, got {max_age_s!r}")
        if not 0.0 <= min_confidence <= 1.0:
            raise ValueError(f"min_confidence must be in [0, 1], got {min_confidence!r}")
        if int(dwell) < 1:
            raise ValueError(f"dwell must be >= 1, got {dwell!r}")
        if not refractory_s >= 0:
            raise ValueError(f"refractory_s must be >= 0, got {refractory_s!r}")
        self.max_age_s = float(max_age_s)
        self.min_confidence = float(min_confidence)
        self.dwell = int(dwell)
        self.refractory_s = float(refractory_s)
        self.vocabulary: frozenset[Intent] | None = None if vocabulary is None else frozenset(vocabulary)
        self.log = log if log is not None else CommandLog()
        self._current: BciCommand | None = None
        self._last_change_s = -math.inf
        self._candidate: Intent | None = None
        self._streak = 0
        self._was_fresh = False

    # -- input -----------------------------------------------------------------------------------
    def push(self, cmd: BciCommand, now_s: float | None = None) -> bool:
        """Offer one command (arrived at `now_s`, default `cmd.t_s`). True if it is now the current one."""
        now = cmd.t_s if now_s is None else now_s
        rec = self.log.record_command
        rec(now, RECEIVED, "sample", cmd)
        if not (
            math.isfinite(cmd.t_s)
            and isinstance(cmd.confidence, (int, float))
            and math.isfinite(cmd.confidence)
            and 0.0 <= cmd.confidence <= 1.0
        ):
            rec(now, DROPPED, "malformed", cmd, f"t_s={cmd.t_s!r} confidence={cmd.confidence!r}")
            return False
        if not isinstance(cmd.intent, Intent) or (self.vocabulary is not None and cmd.intent not in self.vocabulary):
            rec(now, DROPPED, "unknown_label", cmd, "intent not in vocabulary")
            return False
        age = now - cmd.t_s
        if age > self.max_age_s:
            rec(now, DROPPED, "stale_on_arrival", cmd, f"age {age:.3f} s > {self.max_age_s} s")
            return False
        if age < -FUTURE_TOLERANCE_S:
            rec(now, DROPPED, "future_timestamp", cmd, f"{-age:.3f} s ahead")
            return False
        if cmd.confidence < self.min_confidence:
            rec(now, GATED, "low_confidence", cmd, f"{cmd.confidence:.3f} < {self.min_confidence}")
            self._reset_streak()
            return False
        current = self._current
        if current is not None and cmd.intent == current.intent and self._is_fresh(current, now):
            self._current = cmd  # a repeat refreshes the current command
            self._candidate, self._streak = cmd.intent, self.dwell
            rec(now, ACCEPTED, "repeat", cmd)
            return True
        if cmd.intent == self._candidate:
            self._streak += 1
        else:
            self._candidate, self._streak = cmd.intent, 1
        if self._streak < self.dwell:
            rec(now, GATED, "dwell", cmd, f"{self._streak}/{self.dwell}")
            return False
        since = now - self._last_change_s
        if current is not None and self._is_fresh(current, now) and since < self.refractory_s:
            rec(now, GATED, "refractory", cmd, f"{since:.3f} s < {self.refractory_s} s")
            return False
        self._current = cmd
        self._last_change_s = now
        self._was_fresh = True
        rec(now, ACCEPTED, "new_intent", cmd)
        return True

    def push_label(
        self, t_s: float, label: str, confidence: float, source: str, now_s: float | None = None, **fields: Any
    ) -> bool:
        """Map a raw label first (unknown → dropped and counted), then `push`."""
        intent = labels.map_label(label)
        if intent is None:
            self.reject_label(t_s if now_s is None else now_s, label, source)
            return False
        return self.push(
            BciCommand(t_s=t_s, intent=intent, confidence=confidence, source=source, label=label, **fields), now_s
        )

    def reject_label(self, now_s: float, label: str, source: str, detail: str = "") -> None:
        """Count a label that maps to no intent (adapters call this through their shared `CommandLog`)."""
        self.log.drop_sample(now_s, "unknown_label", source=source, label=label, detail=detail)

    # -- output ----------------------------------------------------------------------------------
    def current(self, now_s: float) -> BciCommand | None:
        """The operator's command now, or None when there is none or it is older than `max_age_s`."""
        cmd = self._current
        if cmd is None:
            return None
        if self._is_fresh(cmd, now_s):
            return cmd
        if self._was_fresh:  # log the transition to stale once
            self._was_fresh = False
            self.log.record_command(now_s, STALE, "max_age", cmd, f"age {now_s - cmd.t_s:.3f} s > {self.max_age_s} s")
            self._reset_streak()
        return None

    def counters(self) -> dict[str, int]:
        return self.log.summary()

    def _is_fresh(self, cmd: BciCommand, now_s: float) -> bool:
        return now_s - cmd.t_s <= self.max_age_s

    def _reset_streak(self) -> None:
        self._candidate, self._streak = None, 0
