"""Shared control: who commands the vehicle, the brain or the assistant, and how much.

`FlightStatus` is what the arbiter judges: deviations from the track (position and course), speed, distance
to the geofence and
the BCI stream's confidence and age. `score_status` turns it into a score: each component is scaled so 1.0
means "at its limit", and the score is the worst component (the paper's "current flight status" against the
"switching threshold").

- `SwitchingArbiter` (the paper's scheme): the brain flies while the score stays below `threshold`; above
  it the assistant takes over, and hands back only once the score has fallen below `release` (hysteresis)
  and the assistant has held for `assistant_dwell_s`. The brain also keeps authority for at least
  `brain_dwell_s` unless the stream goes bad (stale, absent, confidence below `min_confidence`) or the
  score passes `hard_threshold`: those hand over at once. With assistant_dwell_s >= 2 x brain-side hard
  hand-overs, there is at most one switch per assistant_dwell_s / 2 on average. The caller reseeds the
  controller that gains authority (bumpless hand-over).
  Two options, off by default (the paper's rule as above): `judge = predicted` judges the brain's command by
  where it takes the vehicle: the caller passes the status predicted `horizon_s` ahead under the brain's
  command (`BrainPilot.preview`), the brain loses authority when that prediction crosses `threshold` and
  gets it back when the prediction is within `release` (and the vehicle now is within `threshold`); the
  current status still hands over at once past `hard_threshold`. `handover_ramp_s > 0` moves alpha linearly
  over that time instead of jumping (the caller mixes the two commands meanwhile); a stream problem or the
  hard threshold still cut alpha to 0 at once.
  A third, off by default too: `adapt = reliability` scales the threshold and release down and the assistant's
  dwell up (and optionally the brain's down) for an operator whose recent commands led out of the corridor
  (`controllers.reliability`; the caller passes the factors to `step`).
- `BlendArbiter`: a continuous authority alpha in [0, 1] (1 = brain) from the confidence and the score,
  rate-limited upwards and cut to 0 at once on a bad stream; `blend` mixes the two velocity commands.
  A blend has no discrete switches (its Authority.holder is "blend", extra["majority"] says who leads).

Every decision is a `gcs.core.types.Authority` (alpha, holder, score, reason; extra: switched, components). Pure:
time advances only by `dt_s`; `t_s` in the Authority is the arbiter's own elapsed time.
"""

from __future__ import annotations

import enum
import math
from dataclasses import dataclass
from typing import cast

from controllers.reliability import ReliabilityConfig
from gcs.core.types import Authority, AuthorityHolder, Vec3


@dataclass(frozen=True, slots=True)
class FlightStatus:
    cross_track_m: float = 0.0
    altitude_error_m: float = 0.0
    along_track_m: float = 0.0  # vehicle ahead (+) / behind (-) of the reference, along the path
    speed_m_s: float = 0.0
    heading_error_rad: float = 0.0  # course over ground minus the path's heading (0 when slow)
    fence_margin_m: float = math.inf  # distance inside the geofence
    bci_confidence: float = 0.0  # of the command acting now, 0..1
    bci_age_s: float = math.inf  # since that command arrived (inf = none yet)


@dataclass(frozen=True, slots=True)
class ScoreConfig:
    cross_track_limit_m: float = 1.5
    altitude_limit_m: float = 1.0
    along_track_limit_m: float = 15.0
    heading_limit_rad: float = math.radians(30.0)
    speed_ok_m_s: float = 4.0  # the speed component grows from 0 here ...
    speed_limit_m_s: float = 7.0  # ... to 1 here
    fence_near_m: float = 20.0  # the fence component grows from 0 here to 1 at the fence
    stale_s: float = 1.25  # no command for this long = stale: the hygiene max age (1 s) + 25 % jitter
    min_confidence: float = 0.3  # below this the brain never holds authority


def score_components(s: FlightStatus, c: ScoreConfig) -> dict[str, float]:
    fence = 0.0 if not math.isfinite(s.fence_margin_m) else max(0.0, 1.0 - s.fence_margin_m / c.fence_near_m)
    return {
        "cross_track": abs(s.cross_track_m) / c.cross_track_limit_m,
        "altitude": abs(s.altitude_error_m) / c.altitude_limit_m,
        "along_track": abs(s.along_track_m) / c.along_track_limit_m,
        "heading": abs(s.heading_error_rad) / c.heading_limit_rad,
        "speed": max(0.0, s.speed_m_s - c.speed_ok_m_s) / max(c.speed_limit_m_s - c.speed_ok_m_s, 1e-9),
        "fence": fence,
    }


def score_status(s: FlightStatus, c: ScoreConfig) -> tuple[float, str, dict[str, float]]:
    """(score, worst component's name, all components)."""
    comp = score_components(s, c)
    name = max(comp, key=lambda k: comp[k])
    value = comp[name]
    if value != value:  # NaN in the status: treat as the worst case
        value = math.inf
    return value, name, comp


def stream_problem(s: FlightStatus, c: ScoreConfig) -> str:
    """'' if the BCI stream may hold authority, else why not."""
    if not math.isfinite(s.bci_age_s):
        return "no BCI command"
    if s.bci_age_s > c.stale_s:
        return "BCI stale"
    conf = s.bci_confidence
    if conf != conf or conf <= 0.0 or conf < c.min_confidence:
        return "BCI confidence low"
    return ""


# --- switching --------------------------------------------------------------------------------------------


class SwitchJudge(enum.StrEnum):
    """What the switching arbiter judges: the flight status now (the paper's rule) or where the brain's
    command takes the vehicle `horizon_s` ahead."""

    CURRENT = "current"
    PREDICTED = "predicted"


class SwitchAdapt(enum.StrEnum):
    """Whether the switching arbiter adapts to the operator: off (the settings as configured) or to how
    reliable the operator's recent commands were (`controllers.reliability`)."""

    OFF = "off"
    RELIABILITY = "reliability"


@dataclass(frozen=True, slots=True)
class SwitchingConfig:
    score: ScoreConfig = ScoreConfig(cross_track_limit_m=1.0)  # take over at 1 m off the track
    threshold: float = 1.0  # score at which the assistant takes over
    release: float = 0.35  # score below which the brain may have it back (hysteresis)
    hard_threshold: float = 1.5  # score that overrides the brain's dwell
    brain_dwell_s: float = 2.0
    assistant_dwell_s: float = 4.0
    judge: SwitchJudge = SwitchJudge.CURRENT  # predicted: judge the brain's command by where it takes the vehicle
    horizon_s: float = 1.5  # judge = predicted: how far ahead
    response_tau_s: float = 0.4  # judge = predicted: the vehicle's velocity lag the prediction assumes
    handover_ramp_s: float = 0.0  # > 0: alpha ramps over this time instead of jumping (0 = the paper's switch)
    adapt: SwitchAdapt = (
        SwitchAdapt.OFF
    )  # reliability: lower threshold, longer assistant dwell for an unreliable operator
    reliability: ReliabilityConfig = ReliabilityConfig()  # adapt = reliability: the estimate and the adaptation

    def __post_init__(self) -> None:
        if not 0 <= self.release < self.threshold <= self.hard_threshold:
            raise ValueError("switching needs 0 <= release < threshold <= hard_threshold")
        if self.brain_dwell_s < 0 or self.assistant_dwell_s < 0:
            raise ValueError("dwell times must be >= 0")
        if not (self.horizon_s >= 0 and self.response_tau_s >= 0 and self.handover_ramp_s >= 0):
            raise ValueError("horizon_s, response_tau_s and handover_ramp_s must be >= 0")


@dataclass(frozen=True, slots=True)
class ArbiterState:
    holder: AuthorityHolder = AuthorityHolder.ASSISTANT  # BRAIN | ASSISTANT (BLEND for the blend arbiter)
    since_switch_s: float = 0.0  # time since the last switch (the start counts as one)
    t_s: float = 0.0  # arbiter's elapsed time
    switches: int = 0
    alpha: float = 0.0  # blend only


class SwitchingArbiter:
    """Discrete hand-over between brain and assistant with hysteresis and minimum dwell."""

    def __init__(self, config: SwitchingConfig = SwitchingConfig()) -> None:
        self.config = config

    def initial_state(self) -> ArbiterState:
        return ArbiterState()

    def step(
        self,
        state: ArbiterState,
        status: FlightStatus,
        dt_s: float,
        predicted: FlightStatus | None = None,
        scales: tuple[float, float, float] | None = None,
    ) -> tuple[ArbiterState, Authority]:
        """One decision; `predicted` (judge = predicted) is the status `horizon_s` ahead under the brain's
        command: without it (or with judge = current) the current status is judged, the paper's rule.
        `scales` (adapt = reliability): (threshold and release factor, assistant dwell factor, brain dwell
        factor); None = as configured."""
        cfg = self.config
        threshold, release = cfg.threshold, cfg.release
        assistant_dwell_s, brain_dwell_s = cfg.assistant_dwell_s, cfg.brain_dwell_s
        if scales is not None:
            threshold, release = threshold * scales[0], release * scales[0]
            assistant_dwell_s, brain_dwell_s = assistant_dwell_s * scales[1], brain_dwell_s * scales[2]
        t = state.t_s + dt_s
        since = state.since_switch_s + dt_s
        score, worst, comp = score_status(status, cfg.score)
        problem = stream_problem(status, cfg.score)
        judged, judged_worst, where = score, worst, ""
        if predicted is not None and cfg.judge is SwitchJudge.PREDICTED:
            judged, judged_worst, _ = score_status(predicted, cfg.score)
            where = f" in {cfg.horizon_s:g} s"
        holder, reason, cut = state.holder, "", False
        if state.holder == AuthorityHolder.BRAIN:
            if problem:
                holder, reason, cut = AuthorityHolder.ASSISTANT, problem, True
            elif score >= cfg.hard_threshold:
                holder, reason, cut = AuthorityHolder.ASSISTANT, f"{worst} {score:.2f} >= hard threshold", True
            elif judged >= threshold and since >= brain_dwell_s:
                holder, reason = AuthorityHolder.ASSISTANT, f"{judged_worst}{where} {judged:.2f} >= threshold"
            else:
                reason = "brain holds"
        else:
            if problem:
                reason, cut = problem, True
            elif judged <= release and score < threshold and since >= assistant_dwell_s:
                holder, reason = AuthorityHolder.BRAIN, f"score{where} {judged:.2f} <= release"
            else:
                reason = "assistant holds"
        switched = holder != state.holder
        on_prediction = False  # a switch the current status alone would not have made: the prediction decided it
        if switched and not cut and where:
            on_prediction = score < threshold if holder == AuthorityHolder.ASSISTANT else score > release
        target = 1.0 if holder == AuthorityHolder.BRAIN else 0.0
        if cfg.handover_ramp_s > 0 and not cut:
            step_a = dt_s / cfg.handover_ramp_s
            alpha = min(target, state.alpha + step_a) if target > state.alpha else max(target, state.alpha - step_a)
        else:
            alpha = target
        new = ArbiterState(holder, 0.0 if switched else since, t, state.switches + int(switched), alpha)
        extra: dict = {"switched": switched, "components": comp, "switches": new.switches}
        if where:
            extra["predicted_score"] = judged
            extra["on_prediction"] = on_prediction
        auth = Authority(t, new.alpha, holder, score, reason, extra)
        return new, auth


# --- blending ---------------------------------------------------------------------------------------------


@dataclass(frozen=True, slots=True)
class BlendConfig:
    score: ScoreConfig = ScoreConfig()
    full_authority_score: float = 0.3  # at or below this score the brain may have full authority
    zero_authority_score: float = 1.0  # at or above it, none
    alpha_max: float = 0.8  # the assistant always keeps some say
    rise_per_s: float = 0.5  # alpha rises at most this fast (falls instantly)


class BlendArbiter:
    """Continuous authority: alpha = alpha_max * confidence factor * (1 - normalised score)."""

    def __init__(self, config: BlendConfig = BlendConfig()) -> None:
        self.config = config

    def initial_state(self) -> ArbiterState:
        return ArbiterState(holder=AuthorityHolder.BLEND)

    def step(self, state: ArbiterState, status: FlightStatus, dt_s: float) -> tuple[ArbiterState, Authority]:
        cfg = self.config
        t = state.t_s + dt_s
        score, worst, comp = score_status(status, cfg.score)
        problem = stream_problem(status, cfg.score)
        if problem:
            target, reason = 0.0, problem
        else:
            lo, hi = cfg.full_authority_score, cfg.zero_authority_score
            s_factor = 1.0 if score <= lo else (0.0 if score >= hi else (hi - score) / (hi - lo))
            m = cfg.score.min_confidence
            c_factor = min(1.0, max(0.0, (status.bci_confidence - m) / (1.0 - m))) if m < 1 else 0.0
            c_factor = math.sqrt(c_factor)
            target = cfg.alpha_max * s_factor * c_factor
            reason = f"{worst} {score:.2f}, confidence {status.bci_confidence:.2f}"
        target = min(max(target, 0.0), 1.0)
        alpha = target if target <= state.alpha else min(target, state.alpha + cfg.rise_per_s * dt_s)
        alpha = min(max(alpha, 0.0), 1.0)
        majority = AuthorityHolder.BRAIN if alpha >= 0.5 else AuthorityHolder.ASSISTANT
        # a blend never switches: authority moves continuously (switches stays 0)
        new = ArbiterState(AuthorityHolder.BLEND, state.since_switch_s + dt_s, t, state.switches, alpha)
        auth = Authority(
            t,
            alpha,
            AuthorityHolder.BLEND,
            score,
            reason,
            {"switched": False, "components": comp, "majority": majority, "switches": new.switches},
        )
        return new, auth


def blend(alpha: float, brain: Vec3, assistant: Vec3) -> Vec3:
    """alpha * brain + (1 - alpha) * assistant, alpha clipped to [0, 1]."""
    a = min(max(float(alpha), 0.0), 1.0)
    return cast(Vec3, tuple(a * b + (1.0 - a) * s for b, s in zip(brain, assistant)))
