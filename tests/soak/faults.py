"""The soak's fault model: a seeded schedule of faults per seed, and the BCI wrapper that injects its BCI faults.

Owns: `FaultKind` (every fault type the soak injects), `Fault` (one scheduled fault: when, how long, its
parameters), `Schedule` / `draw_schedule(seed, minutes)` (the same seed always draws the same schedule) and
`ChaosBci` (a BCI adapter around the simulated operator: dropouts swallow its commands, bursts add garbage).
Must not: act on a flight (tests.soak.run does, at the times drawn here) or draw from an unseeded generator.
"""

from __future__ import annotations

import asyncio
import enum
import math
from collections import Counter
from collections.abc import AsyncIterator
from dataclasses import asdict, dataclass, field
from typing import Any

import numpy as np

from gcs.core.types import BciCommand, Intent


class FaultKind(enum.StrEnum):
    LOSS = "loss"  # independent frame loss 0..40 %, both directions
    LATENCY = "latency"  # a fixed extra delay per frame
    JITTER = "jitter"  # a random 0..jitter delay per frame (close frames overtake each other)
    REORDER = "reorder"  # a frame held back so later ones arrive first
    DUPLICATE = "duplicate"  # a frame delivered twice
    LOSS_BURST = "loss_burst"  # a run of consecutive frames lost (a fade)
    OUTAGE = "outage"  # nothing either way for 1..10 s
    GUST = "gust"  # steady wind plus gusts for a while
    WEAK_MOTOR = "weak_motor"  # one motor at 60..85 % thrust for a while
    BCI_DROPOUT = "bci_dropout"  # the decoder goes silent
    BCI_GARBAGE = "bci_garbage"  # a burst of malformed, stale, future and random commands
    REBOOT = "reboot"  # the autopilot restarts mid-flight (ends that flight)
    TAKEOVER = "takeover"  # the safety pilot's RC mode switch (ends that flight)


LINK_KINDS = (
    FaultKind.LOSS,
    FaultKind.LATENCY,
    FaultKind.JITTER,
    FaultKind.REORDER,
    FaultKind.DUPLICATE,
    FaultKind.LOSS_BURST,
)
MAX_LOSS = 0.4


@dataclass(frozen=True)
class Fault:
    """One scheduled fault: `at_s` seconds into the flight's tracking phase, lasting `duration_s`."""

    kind: FaultKind
    at_s: float
    duration_s: float = 0.0
    params: dict[str, Any] = field(default_factory=dict)

    def record(self) -> dict[str, Any]:
        return {**asdict(self), "kind": self.kind.value}


@dataclass(frozen=True)
class Schedule:
    """One seed's faults: the long flight's recoverable ones, and one short flight each ending in a reboot and
    a takeover (both end a flight: brainpilot stops commanding)."""

    seed: int
    minutes: float
    faults: tuple[Fault, ...]  # the long flight, sorted by time
    reboot: Fault
    takeover: Fault

    def of(self, kind: FaultKind) -> list[Fault]:
        return [f for f in self.faults if f.kind is kind]

    def scheduled(self) -> Counter[str]:
        """Scheduled faults per kind (a link "weather" segment counts once per kind it turns on)."""
        n: Counter[str] = Counter()
        for f in self.faults:
            if f.kind is FaultKind.LOSS:  # a weather segment: every link knob it sets
                for k, key in _WEATHER_KEYS.items():
                    if f.params.get(key, 0.0) > 0:
                        n[k.value] += 1
            else:
                n[f.kind.value] += 1
        n[FaultKind.REBOOT.value] += 1
        n[FaultKind.TAKEOVER.value] += 1
        return n


_WEATHER_KEYS = {
    FaultKind.LOSS: "loss",
    FaultKind.LATENCY: "latency_s",
    FaultKind.JITTER: "jitter_s",
    FaultKind.REORDER: "reorder",
    FaultKind.DUPLICATE: "duplicate",
    FaultKind.LOSS_BURST: "burst",
}


def _weather(rng: np.random.Generator, full: bool) -> dict[str, Any]:
    """A link weather segment's knobs; `full`: every knob on, loss in the worst third."""

    def on(p_on: float) -> bool:
        return full or bool(rng.random() < p_on)

    return {
        "loss": round(float(rng.uniform(0.25, MAX_LOSS) if full else rng.uniform(0.0, MAX_LOSS)), 3),
        "latency_s": round(float(rng.uniform(0.02, 0.15)), 3) if on(0.6) else 0.0,
        "jitter_s": round(float(rng.uniform(0.005, 0.05)), 3) if on(0.6) else 0.0,
        "reorder": round(float(rng.uniform(0.005, 0.05)), 3) if on(0.5) else 0.0,
        "duplicate": round(float(rng.uniform(0.005, 0.05)), 3) if on(0.5) else 0.0,
        "burst": round(float(rng.uniform(0.0005, 0.003)), 4) if on(0.5) else 0.0,
        # a fade of at most 15 frames: 0.75 s of 20 Hz setpoints, under PX4's 1 s COM_OF_LOSS_T on its own
        "burst_frames": int(rng.integers(5, 16)),
    }


def _spaced(rng: np.random.Generator, n: int, lo: float, hi: float, gap: float) -> list[float]:
    """`n` sorted times in [lo, hi] at least `gap` apart (fewer if they do not fit)."""
    if n <= 0 or hi <= lo:
        return []
    n = min(n, int((hi - lo) // gap) + 1)
    slack = (hi - lo) - gap * (n - 1)
    raw = np.sort(rng.uniform(0.0, max(slack, 0.0), size=n))
    return [round(float(lo + r + gap * i), 2) for i, r in enumerate(raw)]


def draw_schedule(seed: int, minutes: float) -> Schedule:
    """The faults of seed `seed` for a long flight of `minutes` on the track (reproducible: numpy's PCG64)."""
    rng = np.random.default_rng([0x50AC, int(seed)])
    total = float(minutes) * 60.0
    faults: list[Fault] = []
    # link weather: consecutive segments of 20..60 s, the first one with every knob on, some clean
    t, first = 10.0, True
    while t < total - 5.0:
        length = float(rng.uniform(20.0, 60.0))
        if first or rng.random() < 0.7:
            faults.append(Fault(FaultKind.LOSS, round(t, 2), round(min(length, total - t), 2), _weather(rng, first)))
            first = False
        t += length
    # outages 1..10 s (the first at least 2 s: longer than the 1.5 s link timeout), >= 30 s apart
    n_out = max(1, round(total / 150.0))
    for i, at in enumerate(_spaced(rng, n_out, 15.0, max(16.0, total - 25.0), 40.0)):
        dur = float(rng.uniform(2.0 if i == 0 else 1.0, 10.0))
        faults.append(Fault(FaultKind.OUTAGE, at, round(dur, 2)))
    for at in _spaced(rng, max(1, round(total / 240.0)), 5.0, max(6.0, total - 30.0), 30.0):
        wind = [round(float(v), 2) for v in rng.uniform(-4.0, 4.0, size=2)] + [0.0]
        gust = round(float(rng.uniform(0.5, 2.5)), 2)
        faults.append(Fault(FaultKind.GUST, at, round(float(rng.uniform(20.0, 60.0)), 2), {"wind": wind, "gust": gust}))
    for at in _spaced(rng, max(1, round(total / 300.0)), 20.0, max(21.0, total - 40.0), 60.0):
        params = {"motor": int(rng.integers(0, 4)), "efficiency": round(float(rng.uniform(0.6, 0.85)), 3)}
        faults.append(Fault(FaultKind.WEAK_MOTOR, at, round(float(rng.uniform(30.0, 90.0)), 2), params))
    for at in _spaced(rng, max(1, round(total / 150.0)), 8.0, max(9.0, total - 20.0), 20.0):
        faults.append(Fault(FaultKind.BCI_DROPOUT, at, round(float(rng.uniform(3.0, 15.0)), 2)))
    for at in _spaced(rng, max(1, round(total / 120.0)), 12.0, max(13.0, total - 10.0), 15.0):
        params = {"n": int(rng.integers(20, 120)), "seed": int(rng.integers(0, 2**31))}
        faults.append(Fault(FaultKind.BCI_GARBAGE, at, round(float(rng.uniform(0.5, 3.0)), 2), params))
    faults.sort(key=lambda f: (f.at_s, f.kind.value))
    reboot = Fault(
        FaultKind.REBOOT, round(float(rng.uniform(5.0, 20.0)), 2), 0.0, {"loss": round(rng.uniform(0, 0.2), 3)}
    )
    takeover = Fault(
        FaultKind.TAKEOVER,
        round(float(rng.uniform(5.0, 20.0)), 2),
        3.0,  # the pilot flies it down after this long (then it lands and disarms under the pilot)
        {"loss": round(float(rng.uniform(0.0, 0.2)), 3), "mode": "POSCTL"},
    )
    return Schedule(int(seed), float(minutes), tuple(faults), reboot, takeover)


# ---- the BCI faults ------------------------------------------------------------------------------------------
_GARBAGE_INTENTS = tuple(i for i in Intent if i is not Intent.LAND)  # a confident LAND is a real command, not garbage
GARBAGE_KINDS = ("nan_confidence", "confidence_out_of_range", "nan_time", "stale", "future", "random_intent")


def garbage_command(rng: np.random.Generator, now_s: float) -> tuple[str, BciCommand]:
    """One garbage command of a random kind (what a broken decoder or a corrupted stream delivers)."""
    kind = GARBAGE_KINDS[int(rng.integers(0, len(GARBAGE_KINDS)))]
    intent = _GARBAGE_INTENTS[int(rng.integers(0, len(_GARBAGE_INTENTS)))]
    t_s, conf = now_s, float(rng.uniform(0.0, 1.0))
    if kind == "nan_confidence":
        conf = math.nan
    elif kind == "confidence_out_of_range":
        conf = float(rng.choice([-0.5, 1.5, 1e9, -math.inf]))
    elif kind == "nan_time":
        t_s = math.nan
    elif kind == "stale":
        t_s = now_s - float(rng.uniform(5.0, 500.0))
    elif kind == "future":
        t_s = now_s + float(rng.uniform(5.0, 500.0))
    return kind, BciCommand(t_s=t_s, intent=intent, confidence=conf, source="sim", label=f"garbage:{kind}")


class ChaosBci:
    """A BCI adapter around another (the simulated operator): between `dropout(...)` calls' windows its commands
    are swallowed; `garbage(n, over_s, seed)` adds a burst of garbage commands. Counts everything it did."""

    name = "sim"

    def __init__(self, inner: Any, queue_max: int = 4096) -> None:
        self.inner = inner
        self._queue: asyncio.Queue[BciCommand] = asyncio.Queue()
        self.queue_max = queue_max
        self._silent_until = -math.inf
        self._pump: asyncio.Task | None = None
        self.delivered = 0  # commands handed to the flight (operator + garbage)
        self.swallowed = 0  # operator commands lost in a dropout
        self.garbage_sent: Counter[str] = Counter()
        self.max_depth = 0

    @property
    def depth(self) -> int:
        inner_q = getattr(self.inner, "_queue", None)
        return self._queue.qsize() + (inner_q.qsize() if inner_q is not None else 0)

    async def __aenter__(self) -> ChaosBci:
        await self.inner.__aenter__()
        return self

    async def __aexit__(self, *exc: object) -> None:
        if self._pump is not None:
            self._pump.cancel()
            await asyncio.gather(self._pump, return_exceptions=True)
        await self.inner.__aexit__(*exc)

    def dropout(self, duration_s: float) -> None:
        now = asyncio.get_running_loop().time()
        self._silent_until = max(self._silent_until, now + duration_s)

    def garbage(self, n: int, over_s: float, seed: int) -> None:
        loop = asyncio.get_running_loop()
        rng = np.random.default_rng(seed)
        for k in range(n):
            loop.call_later(over_s * k / max(1, n - 1), self._put_garbage, rng)

    def _put_garbage(self, rng: np.random.Generator) -> None:
        kind, cmd = garbage_command(rng, asyncio.get_running_loop().time())
        self.garbage_sent[kind] += 1
        self._put(cmd)

    def _put(self, cmd: BciCommand) -> None:
        if self._queue.qsize() < self.queue_max:
            self._queue.put_nowait(cmd)
        self.max_depth = max(self.max_depth, self.depth)

    async def _forward(self) -> None:
        loop = asyncio.get_running_loop()
        async for cmd in self.inner.commands():
            if loop.time() < self._silent_until:
                self.swallowed += 1
                continue
            self._put(cmd)

    async def commands(self) -> AsyncIterator[BciCommand]:
        if self._pump is None:
            self._pump = asyncio.get_running_loop().create_task(self._forward(), name="chaos-bci")
        while True:
            cmd = await self._queue.get()
            self.delivered += 1
            yield cmd
