"""How reliable the BCI operator has been lately, and how much the switching arbiter should adapt to it.

Owns: `OperatorReliability`, a pure estimator of the share of the operator's recent commands that did not lead
out of the corridor, and the adaptation level it implies (0 = a reliable operator: the arbiter's settings as
configured; 1 = an unreliable one: the switching threshold and release scaled down by `threshold_scale`, the
assistant's dwell scaled up by `dwell_scale`, the brain's dwell scaled by `brain_dwell_scale`; linear in between).
Must not: decide who holds authority (`controllers.arbiter` does, with the settings `adapted` returns), read a
clock or do I/O.

The estimate `r` is an exponentially weighted mean over the operator's commands (a command is new when its
`t_s` changes) of a judgement of each, by where its command leads (`horizon_s` ahead,
`ControlLaw.predicted_status`), on the evidence chosen (`Evidence`):
- `leads_out` (default): *good* (1) unless the status it leads to scores at or above the arbiter's configured
  threshold *and* worse than the status now (a command that leads further out of the corridor: a wrong turn, a
  climb off the altitude, ...);
- `agrees`: *good* when it leads about as well as the best command of the vocabulary would (forward, left,
  right, up, down, hover: each previewed from the same tick): its score at most `margin` above the best one's.
  This counts the operator's wrong decisions that do no harm yet too (a hover on a straight), so it follows the
  decoder's accuracy more closely.
Each command moves `r` by 1 / `memory` of the way to its judgement; `r` starts at 1 (the configured settings until
the operator shows otherwise). The adaptation level is `(reliable - r) / (reliable - unreliable)` clipped to
[0, 1]. Time (`dt_s`) only advances the estimator's own clock (`t_s`): it adapts per command, not per tick.
"""

from __future__ import annotations

import enum
import math
from dataclasses import dataclass


class Evidence(enum.StrEnum):
    """What makes an operator's command good: it does not lead out of the corridor, or it agrees with the best
    command of the vocabulary."""

    LEADS_OUT = "leads_out"
    AGREES = "agrees"


@dataclass(frozen=True, slots=True)
class ReliabilityConfig:
    memory: float = 20.0  # commands: each moves the estimate 1/memory of the way to its judgement
    reliable: float = 0.8  # estimate at or above: adaptation 0 (the configured settings)
    unreliable: float = 0.6  # estimate at or below: adaptation 1
    threshold_scale: float = 0.75  # adaptation 1: threshold and release times this
    dwell_scale: float = 2.0  # adaptation 1: the assistant's dwell times this
    brain_dwell_scale: float = 1.0  # adaptation 1: the brain's dwell times this (<= 1: it loses command sooner)
    evidence: Evidence = Evidence.LEADS_OUT  # how a command is judged
    margin: float = 0.1  # evidence = agrees: a command scoring at most this above the best one agrees

    def __post_init__(self) -> None:
        if not (math.isfinite(self.memory) and self.memory >= 1.0):
            raise ValueError(f"reliability memory must be >= 1 command, got {self.memory!r}")
        if not 0.0 <= self.unreliable < self.reliable <= 1.0:
            raise ValueError("reliability needs 0 <= unreliable < reliable <= 1")
        if not 0.0 < self.threshold_scale <= 1.0:
            raise ValueError(f"reliability threshold_scale must be in (0, 1], got {self.threshold_scale!r}")
        if not (math.isfinite(self.dwell_scale) and self.dwell_scale >= 1.0):
            raise ValueError(f"reliability dwell_scale must be >= 1, got {self.dwell_scale!r}")
        if not 0.0 <= self.brain_dwell_scale <= 1.0:
            raise ValueError(f"reliability brain_dwell_scale must be in [0, 1], got {self.brain_dwell_scale!r}")
        if not (math.isfinite(self.margin) and self.margin >= 0.0):
            raise ValueError(f"reliability margin must be >= 0, got {self.margin!r}")


@dataclass(frozen=True, slots=True)
class ReliabilityState:
    estimate: float = 1.0  # share of recent commands judged good
    commands: int = 0  # commands judged so far
    bad: int = 0  # of them judged bad
    last_command_t_s: float | None = None  # the last judged command's t_s (a command counts once)
    t_s: float = 0.0  # the estimator's own elapsed time


@dataclass(frozen=True, slots=True)
class Judgement:
    """What one new command's effect looked like when it arrived."""

    command_t_s: float
    predicted_score: float  # the status its command leads to, scored
    current_score: float  # the status now, scored
    threshold: float  # the arbiter's configured switching threshold
    best_score: float = math.nan  # evidence = agrees: the lowest predicted score of the vocabulary's commands


def leads_out(j: Judgement) -> bool:
    """A bad command: it leads past the threshold and further out than the vehicle is now."""
    p = j.predicted_score
    return bool(p != p or (p >= j.threshold and p > j.current_score))


def disagrees(j: Judgement, margin: float) -> bool:
    """A bad command: it leads worse than the best command would, by more than `margin`."""
    p, b = j.predicted_score, j.best_score
    return bool(p != p or b != b or p > b + margin)


class OperatorReliability:
    def __init__(self, config: ReliabilityConfig = ReliabilityConfig()) -> None:
        self.config = config

    def initial_state(self) -> ReliabilityState:
        return ReliabilityState()

    def step(self, state: ReliabilityState, dt_s: float, judgement: Judgement | None) -> ReliabilityState:
        """Advance by `dt_s`; `judgement` is this tick's command (None, or a command already judged: no change)."""
        if not dt_s >= 0:
            raise ValueError(f"reliability dt_s must be >= 0, got {dt_s!r}")
        t = state.t_s + dt_s
        if judgement is None or judgement.command_t_s == state.last_command_t_s:
            return ReliabilityState(state.estimate, state.commands, state.bad, state.last_command_t_s, t)
        c = self.config
        bad = disagrees(judgement, c.margin) if c.evidence is Evidence.AGREES else leads_out(judgement)
        good = 0.0 if bad else 1.0
        est = state.estimate + (good - state.estimate) / self.config.memory
        return ReliabilityState(est, state.commands + 1, state.bad + int(bad), judgement.command_t_s, t)

    def adaptation(self, state: ReliabilityState) -> float:
        """0 (reliable: the configured settings) .. 1 (unreliable: fully adapted)."""
        c = self.config
        u = (c.reliable - state.estimate) / (c.reliable - c.unreliable)
        return min(1.0, max(0.0, u))

    def scales(self, state: ReliabilityState) -> tuple[float, float, float]:
        """(threshold and release factor, assistant dwell factor, brain dwell factor) at this state's adaptation."""
        c = self.config
        u = self.adaptation(state)
        return (
            1.0 - u * (1.0 - c.threshold_scale),
            1.0 + u * (c.dwell_scale - 1.0),
            1.0 - u * (1.0 - c.brain_dwell_scale),
        )
