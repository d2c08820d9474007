"""The vehicle's clock measured against ours: `VehicleClock`, a pure estimator over `time_boot_ms`.

Owns: fitting the vehicle's `time_boot_ms` (the session feeds LOCAL_POSITION_NED's, the control's clock) against
the session clock over a sliding window, giving `rate` (vehicle seconds per session second: 1 when the vehicle runs
at our `--speedup`, 0.2 for a 1x SITL under `--speedup 5`) once the window spans `min_span_s`, and
`vehicle_time_s(t)`.
The fit is the lower convex hull of (vehicle time, arrival time), the skew estimate of clock-synchronisation
practice: a sample can arrive late (link jitter, a sender that batches, a receiver that was busy or queued it)
but never early, so the line under the least-delayed samples is the clock, and a backlog or a burst of late
samples does not bend it the way it bends a least-squares line. Lost samples only thin it.
A sample no newer than the newest is a duplicate or reordered frame and is ignored; `time_boot_ms` stepping back
further than `REBOOT_BACKSTEP_MS` is a reboot: the fit starts again from that sample.
Must not: read any clock (callers pass the session time), do I/O, log, or decide what a mismatch means
(`gcs.vehicle.session` warns and, on a `--speedup auto` loop, retunes the loop).
"""

from __future__ import annotations

from collections import deque
from dataclasses import dataclass

REBOOT_BACKSTEP_MS = 5000  # the same rule as gcs.vehicle.telemetry's reboot detection


@dataclass(frozen=True, slots=True)
class ClockReading:
    """One fit: `rate` vehicle seconds per session second over `span_s` session seconds of `samples` samples."""

    rate: float
    span_s: float
    samples: int


class VehicleClock:
    """Feed `add(time_boot_ms, now_s)` per sample; read `reading()` / `rate` / `vehicle_time_s(now_s)`."""

    def __init__(self, window_s: float = 10.0, min_span_s: float = 2.0, min_samples: int = 8) -> None:
        if not (window_s > 0 and 0 < min_span_s <= window_s and min_samples >= 2):
            raise ValueError("need window_s >= min_span_s > 0 and min_samples >= 2")
        self.window_s = window_s
        self.min_span_s = min_span_s
        self.min_samples = min_samples
        self.resets = 0  # reboots seen (and explicit resets)
        self._points: deque[tuple[float, float]] = deque()  # (session s, vehicle s), newest last
        self._last_ms: int | None = None
        self.received = 0  # samples taken (a counter that only grows: "has the vehicle spoken since?")
        self._version = 0  # bumped whenever the points change: the fit of a version is computed once
        self._fitted: tuple[int, tuple[float, tuple[float, float]]] | None = None

    def reset(self) -> None:
        """Forget the fit (the vehicle rebooted, or our own clock changed its rate)."""
        self._points.clear()
        self._last_ms = None
        self._version += 1
        self.resets += 1

    def add(self, time_boot_ms: int, now_s: float) -> bool:
        """One sample stamped `time_boot_ms` by the vehicle, received at session time `now_s`. False when
        ignored (not newer than the newest: duplicate/reordered)."""
        last = self._last_ms
        if last is not None and time_boot_ms <= last:
            if last - time_boot_ms <= REBOOT_BACKSTEP_MS:
                return False
            self.reset()  # a reboot: a new clock
        self._last_ms = time_boot_ms
        self.received += 1
        pts = self._points
        pts.append((now_s, time_boot_ms / 1000.0))
        while now_s - pts[0][0] > self.window_s:
            pts.popleft()
        self._version += 1
        return True

    @property
    def samples(self) -> int:
        return len(self._points)

    @property
    def span_s(self) -> float:
        """Session seconds the window covers."""
        return self._points[-1][0] - self._points[0][0] if self._points else 0.0

    def reading(self, min_span_s: float | None = None) -> ClockReading | None:
        """The fit, or None until the window spans `min_span_s` (default: the estimator's) with enough
        samples."""
        pts = self._points
        span = self.span_s
        if len(pts) < self.min_samples or span < (self.min_span_s if min_span_s is None else min_span_s):
            return None
        rate, _ = self._fit()
        return ClockReading(rate, span, len(pts))

    @property
    def rate(self) -> float | None:
        """Vehicle seconds per session second; None while not measured."""
        r = self.reading()
        return r.rate if r is not None else None

    def vehicle_time_s(self, now_s: float) -> float | None:
        """The vehicle's clock (seconds since its boot) at session time `now_s` as the least-delayed samples
        place it (less the link's smallest delay); with too few samples for a fit, the newest sample's time
        advanced at rate 1. None before any sample."""
        pts = self._points
        if not pts:
            return None
        if self.reading() is None:
            t, v = pts[-1]
            return v + (now_s - t)
        rate, (t, v) = self._fit()
        return v + (now_s - t) * rate

    def delay_s(self) -> float | None:
        """How much later than the least-delayed samples the newest one arrived (session seconds; None
        without a fit): a growing queue between the vehicle's clock and us (a receiver that cannot keep up,
        a congested link)."""
        if self.reading() is None:
            return None
        rate, (t, v) = self._fit()
        t_new, v_new = self._points[-1]
        return max(0.0, t_new - (t + (v_new - v) / rate)) if rate > 0 else None

    def _fit(self) -> tuple[float, tuple[float, float]]:
        """(rate, a point on the line): the edge of the lower hull of (vehicle s, session s) under the middle
        of the window's vehicle time, and that edge's later end. Computed once per set of points (a clock
        check reads it three times)."""
        fitted = self._fitted
        if fitted is not None and fitted[0] == self._version:
            return fitted[1]
        fit = self._hull_fit()
        self._fitted = (self._version, fit)
        return fit

    def _hull_fit(self) -> tuple[float, tuple[float, float]]:
        hull: list[tuple[float, float]] = []  # (vehicle s, session s), lower hull, by vehicle time
        for t, v in self._points:
            while len(hull) >= 2:
                (v1, t1), (v2, t2) = hull[-2], hull[-1]
                if (v2 - v1) * (t - t1) - (t2 - t1) * (v - v1) <= 0:  # (v2,t2) not below the chord: drop it
                    hull.pop()
                else:
                    break
            hull.append((v, t))
        mid = (hull[0][0] + hull[-1][0]) / 2.0
        i = next(i for i in range(1, len(hull)) if hull[i][0] >= mid)  # the last point is always >= mid
        (v1, t1), (v2, t2) = hull[i - 1], hull[i]
        dt = t2 - t1
        rate = (v2 - v1) / dt if dt > 0 else 1.0
        return rate, (t2, v2)
