"""A simulated BCI operator: a skilled pilot watching the vehicle and the track, seen through a decoder.

Pure model (no clock, no I/O): `SimOperator.decide(k, vehicle, track)` returns decision number k:
1. the pilot's intent: altitude error beyond `alt_tol_m` -> up/down; else the heading error to a look-ahead
   point `lookahead_m` further along the track beyond `heading_tol_rad` -> left/right; else forward (hover
   on the hover track or when there is no track);
2. the decoder: with probability `accuracy` the intent is decoded correctly, otherwise as one of the other
   N - 1 classes uniformly (or per a given confusion matrix); a confidence is drawn from a Beta
   distribution whose mean is higher for correct decodes (the two overlap, as in real decoders), and the
   class probabilities are filled in around it.
Decision k uses its own generator seeded from (seed, k), so a run is reproducible whatever the timing of
the calls. Timing (one decision per `period_s`, emitted `latency_s` after the observation) belongs to the
adapter, `bci_adapters.sim`. `itr_bits_per_min` is Wolpaw's information transfer rate.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np

from gcs.core.angles import wrap_pi
from gcs.core.types import DEFAULT_VOCABULARY, Intent

Vec3 = tuple[float, float, float]


def itr_bits_per_decision(n_classes: int, accuracy: float) -> float:
    """Wolpaw: B = log2 N + P log2 P + (1 - P) log2((1 - P) / (N - 1)); 0 at or below chance."""
    n, p = int(n_classes), float(accuracy)
    if n < 2:
        return 0.0
    if not 0.0 <= p <= 1.0:
        raise ValueError(f"accuracy must be in [0, 1], got {accuracy!r}")
    if p <= 1.0 / n:
        return 0.0
    b = math.log2(n) + p * math.log2(p)
    if p < 1.0:
        b += (1.0 - p) * math.log2((1.0 - p) / (n - 1))
    return b


def itr_bits_per_min(n_classes: int, accuracy: float, decisions_per_min: float) -> float:
    """Wolpaw bits per decision times decisions per minute."""
    return itr_bits_per_decision(n_classes, accuracy) * float(decisions_per_min)


@dataclass(frozen=True, slots=True)
class OperatorConfig:
    accuracy: float = 0.8
    period_s: float = 1.0
    latency_s: float = 0.3
    seed: int = 0
    vocabulary: tuple[Intent, ...] = DEFAULT_VOCABULARY
    lookahead_m: float = 12.0
    heading_tol_rad: float = math.radians(6.0)
    alt_tol_m: float = 0.4
    correct_confidence: tuple[float, float] = (6.0, 2.5)  # Beta(a, b): mean 0.71
    wrong_confidence: tuple[float, float] = (3.5, 3.5)  # Beta(a, b): mean 0.50
    confusion: tuple[tuple[float, ...], ...] | None = None  # rows: intended, cols: decoded (vocabulary order)

    def __post_init__(self) -> None:
        if not 0.0 <= self.accuracy <= 1.0:
            raise ValueError(f"accuracy must be in [0, 1], got {self.accuracy!r}")
        if not self.period_s > 0:
            raise ValueError(f"period must be > 0 s, got {self.period_s!r}")
        if not self.latency_s >= 0:
            raise ValueError(f"latency must be >= 0 s, got {self.latency_s!r}")
        if len(self.vocabulary) < 2:
            raise ValueError("the vocabulary needs at least two classes")
        if self.confusion is not None:
            m = np.asarray(self.confusion, dtype=float)
            n = len(self.vocabulary)
            if m.shape != (n, n) or (m < 0).any() or not np.allclose(m.sum(axis=1), 1.0):
                raise ValueError(f"confusion must be a {n}x{n} row-stochastic matrix")

    @property
    def itr_bits_per_min(self) -> float:
        return itr_bits_per_min(len(self.vocabulary), self.accuracy, 60.0 / self.period_s)


@dataclass(frozen=True, slots=True)
class Decision:
    k: int
    intended: Intent
    decoded: Intent
    correct: bool
    confidence: float
    probabilities: tuple[tuple[str, float], ...]
    heading_error_rad: float = 0.0
    altitude_error_m: float = 0.0
    cross_track_m: float = 0.0
    s_m: float | None = None  # where the pilot saw the vehicle on the track (a hint for the next)


def _has(vocab: Sequence[Intent], intent: Intent) -> bool:
    return intent in vocab


class SimOperator:
    """Decisions of a skilled pilot through a noisy N-class decoder; deterministic given the seed."""

    def __init__(self, config: OperatorConfig = OperatorConfig()) -> None:
        self.config = config

    def intended(
        self, pos_ned_m: Vec3, vel_ned_m_s: Vec3, yaw_rad: float, track, hint_s_m: float | None = None
    ) -> tuple[Intent, float, float, float, float | None]:
        """(intent, heading error, altitude error, cross-track, track s) a skilled pilot would choose now.

        Pass the previous decision's `s_m` as `hint_s_m` to keep the projection on the segment being flown.
        """
        cfg = self.config
        vocab = cfg.vocabulary
        if track is None:
            return (Intent.HOVER if _has(vocab, Intent.HOVER) else vocab[0]), 0.0, 0.0, 0.0, None
        pr = track.project(pos_ned_m, hint_s_m=hint_s_m)
        alt_err = pr.altitude_error_m  # + = too high
        speed = math.hypot(vel_ned_m_s[0], vel_ned_m_s[1])
        heading = math.atan2(vel_ned_m_s[1], vel_ned_m_s[0]) if speed > 0.5 else yaw_rad
        if track.length_m > 0:
            target, _, _ = track.point(pr.s_m + cfg.lookahead_m)
            bearing = math.atan2(target[1] - pos_ned_m[1], target[0] - pos_ned_m[0])
            herr = wrap_pi(bearing - heading)  # + = target is to the right
        else:
            herr = 0.0
        if abs(alt_err) > cfg.alt_tol_m and _has(vocab, Intent.UP) and _has(vocab, Intent.DOWN):
            return (Intent.DOWN if alt_err > 0 else Intent.UP), herr, alt_err, pr.cross_track_m, pr.s_m
        if track.length_m <= 0:  # the hover track: hold still
            return (
                (Intent.HOVER if _has(vocab, Intent.HOVER) else Intent.FORWARD),
                0.0,
                alt_err,
                pr.cross_track_m,
                pr.s_m,
            )
        if abs(herr) > cfg.heading_tol_rad:
            return (Intent.RIGHT if herr > 0 else Intent.LEFT), herr, alt_err, pr.cross_track_m, pr.s_m
        return Intent.FORWARD, herr, alt_err, pr.cross_track_m, pr.s_m

    def decode(self, k: int, intended: Intent) -> tuple[Intent, bool, float, tuple[tuple[str, float], ...]]:
        """Pass an intent through the decoder model (decision k's own random stream)."""
        cfg = self.config
        vocab = list(cfg.vocabulary)
        rng = np.random.default_rng([int(cfg.seed) & 0xFFFFFFFF, int(k)])
        n = len(vocab)
        if intended not in vocab:
            intended = vocab[0]
        i = vocab.index(intended)
        if cfg.confusion is not None:
            row = np.asarray(cfg.confusion[i], dtype=float)
            j = int(rng.choice(n, p=row / row.sum()))
        elif rng.random() < cfg.accuracy:
            j = i
        else:
            j = int(rng.integers(n - 1))
            j = j if j < i else j + 1
        correct = j == i
        a, b = cfg.correct_confidence if correct else cfg.wrong_confidence
        conf = float(rng.beta(a, b))
        rest = rng.dirichlet(np.full(n - 1, 2.0)) * (1.0 - conf)  # the decoder's posterior over the others
        probs, r = [], 0
        for c in range(n):
            if c == j:
                probs.append((vocab[c].value, conf))
            else:
                probs.append((vocab[c].value, float(rest[r])))
                r += 1
        return vocab[j], correct, conf, tuple(probs)

    def decide(
        self, k: int, pos_ned_m: Vec3, vel_ned_m_s: Vec3, yaw_rad: float, track, hint_s_m: float | None = None
    ) -> Decision:
        """Decision k from what the pilot sees now (the caller emits it `latency_s` later)."""
        intent, herr, aerr, xt, s = self.intended(pos_ned_m, vel_ned_m_s, yaw_rad, track, hint_s_m)
        decoded, correct, conf, probs = self.decode(k, intent)
        return Decision(k, intent, decoded, correct, conf, probs, herr, aerr, xt, s)
