"""Tracks the vehicle flies and the reference that moves along them (pure geometry, no I/O, no clock).

A track is a chain of straight and circular-arc segments in the horizontal NED plane at a fixed altitude
(`down = -altitude_m`), parametrised by arc length `s_m` from its start. It answers two questions:

- `point(s_m) -> (pos_ned_m, tangent_unit, curvature_1_m)`: where the path is; curvature is signed,
  + = turning right (clockwise seen from above, heading increasing);
- `project(pos_ned_m, hint_s_m=None) -> Projection`: the nearest point, signed cross-track error (+ = the
  vehicle is right of the direction of travel), altitude error (+ = too high).

`ReferenceGenerator(track, speed_m_s, laps).at(t_s)` moves a reference point along the track: a smooth
(raised-cosine) speed ramp from rest at t = 0, cruise, and a symmetric ramp to rest at the finish, with the
centripetal acceleration on arcs and lap counting. `make_track(name, altitude_m, **dims)` builds the paper's
runway and the hover, line and square tracks. Every dimension is a parameter; nothing here reads a clock.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Protocol

from gcs.core.angles import TWO_PI
from gcs.core.types import Vec3


@dataclass(frozen=True, slots=True)
class Projection:
    """Nearest point of a track to a position.

    s_m: arc length of the nearest point (in [0, length_m); with a hint on a closed track, unwrapped to the lap
    nearest the hint, so it is comparable with `Reference.s_m`). cross_track_m: horizontal offset across the
    path, + = right of the direction of travel. along_track_m: horizontal offset along the tangent from the
    nearest point (non-zero only past the ends of an open track and on the hover point). altitude_error_m:
    vehicle altitude minus track altitude, + = too high. closest_ned_m: the nearest track point (NED, m).
    """

    s_m: float
    cross_track_m: float
    along_track_m: float
    altitude_error_m: float
    closest_ned_m: Vec3

    @property
    def horizontal_error_m(self) -> float:
        """Horizontal distance to the nearest point, m."""
        return math.hypot(self.cross_track_m, self.along_track_m)


@dataclass(frozen=True, slots=True)
class Reference:
    """Where the vehicle should be at `t_s` (seconds since the reference started).

    pos_ned_m, vel_ned_m_s, acc_ned_m_s2: NED; the acceleration is tangential (speed ramps) plus centripetal
    on arcs. yaw_rad: heading of the path tangent (NED, 0 = north, + = clockwise). s_m: distance travelled
    along the track since the start (grows across laps). lap: completed laps. done: the reference has
    finished and is at rest. yaw_rate_rad_s: rate of the path heading (speed x curvature).
    """

    t_s: float
    pos_ned_m: Vec3
    vel_ned_m_s: Vec3
    acc_ned_m_s2: Vec3
    yaw_rad: float
    s_m: float
    lap: int
    done: bool
    yaw_rate_rad_s: float = 0.0
    speed_m_s: float = 0.0
    curvature_1_m: float = 0.0


class Track(Protocol):
    name: str
    length_m: float
    closed: bool
    altitude_m: float

    def point(self, s_m: float) -> tuple[Vec3, Vec3, float]: ...

    def project(self, pos_ned_m: Vec3, hint_s_m: float | None = None) -> Projection: ...


# --- segments -------------------------------------------------------------------------------------------


@dataclass(frozen=True, slots=True)
class _Line:
    s0_m: float
    length_m: float
    start_ne: tuple[float, float]
    heading_rad: float

    def point(self, u_m: float) -> tuple[float, float, float, float, float]:
        """(n, e, tangent_n, tangent_e, curvature) at local arc length u."""
        c, s = math.cos(self.heading_rad), math.sin(self.heading_rad)
        return self.start_ne[0] + u_m * c, self.start_ne[1] + u_m * s, c, s, 0.0

    def nearest(self, n: float, e: float, lo_m: float, hi_m: float) -> float:
        """Local arc length in [lo, hi] of the nearest point."""
        c, s = math.cos(self.heading_rad), math.sin(self.heading_rad)
        u = (n - self.start_ne[0]) * c + (e - self.start_ne[1]) * s
        return min(max(u, lo_m), hi_m)


@dataclass(frozen=True, slots=True)
class _Arc:
    s0_m: float
    length_m: float
    centre_ne: tuple[float, float]
    radius_m: float
    theta0_rad: float  # angle of the start point seen from the centre (atan2(e, n))
    direction: int  # +1 = right turn (theta increasing), -1 = left turn

    def point(self, u_m: float) -> tuple[float, float, float, float, float]:
        th = self.theta0_rad + self.direction * u_m / self.radius_m
        c, s = math.cos(th), math.sin(th)
        d = self.direction
        return (
            self.centre_ne[0] + self.radius_m * c,
            self.centre_ne[1] + self.radius_m * s,
            -d * s,
            d * c,
            d / self.radius_m,
        )

    def nearest(self, n: float, e: float, lo_m: float, hi_m: float) -> float:
        dn, de = n - self.centre_ne[0], e - self.centre_ne[1]
        if dn * dn + de * de < 1e-18:
            return lo_m
        th = math.atan2(de, dn)
        u = ((th - self.theta0_rad) * self.direction) % TWO_PI * self.radius_m
        if lo_m <= u <= hi_m:
            return u
        circ = TWO_PI * self.radius_m
        d_lo = min((lo_m - u) % circ, (u - lo_m) % circ)
        d_hi = min((hi_m - u) % circ, (u - hi_m) % circ)
        return lo_m if d_lo <= d_hi else hi_m


class PathTrack:
    """A chain of line and arc segments at a fixed altitude; open (line) or closed (loop back to the start).

    Build with `PathTrack(name, start_ne_m, heading_rad, altitude_m, closed)` then `.straight(length_m)` and
    `.arc(radius_m, angle_rad, turn)`; or use `make_track`.
    """

    def __init__(
        self,
        name: str,
        start_ne_m: tuple[float, float] = (0.0, 0.0),
        heading_rad: float = 0.0,
        altitude_m: float = 5.0,
        closed: bool = True,
        window_m: float = 30.0,
        relock_m: float = 20.0,
    ) -> None:
        self.name = name
        self.altitude_m = float(altitude_m)
        self.closed = closed
        self.start_ne_m = (float(start_ne_m[0]), float(start_ne_m[1]))
        self.heading_rad = float(heading_rad)
        self.window_m = float(window_m)  # hint search half-width along the path, m
        self.relock_m = float(relock_m)  # fall back to the global nearest point when it is this much closer
        self._segments: list[_Line | _Arc] = []
        self._end_ne = self.start_ne_m
        self._end_heading = self.heading_rad
        self.length_m = 0.0

    # building
    def straight(self, length_m: float) -> PathTrack:
        if not length_m > 0:
            raise ValueError(f"track {self.name}: straight length must be > 0 m, got {length_m!r}")
        seg = _Line(self.length_m, float(length_m), self._end_ne, self._end_heading)
        self._append(seg)
        return self

    def arc(self, radius_m: float, angle_rad: float, turn: str = "right") -> PathTrack:
        if not radius_m > 0:
            raise ValueError(f"track {self.name}: arc radius must be > 0 m, got {radius_m!r}")
        if not angle_rad > 0:
            raise ValueError(f"track {self.name}: arc angle must be > 0 rad, got {angle_rad!r}")
        if turn not in ("right", "left"):
            raise ValueError(f"track {self.name}: turn must be 'right' or 'left', got {turn!r}")
        d = 1 if turn == "right" else -1
        h = self._end_heading
        # the centre lies to the right (d=+1) or left of the direction of travel
        rn, re = -math.sin(h) * d, math.cos(h) * d
        centre = (self._end_ne[0] + radius_m * rn, self._end_ne[1] + radius_m * re)
        theta0 = math.atan2(self._end_ne[1] - centre[1], self._end_ne[0] - centre[0])
        seg = _Arc(self.length_m, float(radius_m * angle_rad), centre, float(radius_m), theta0, d)
        self._append(seg)
        return self

    def _append(self, seg: _Line | _Arc) -> None:
        self._segments.append(seg)
        self.length_m += seg.length_m
        n, e, tn, te, _ = seg.point(seg.length_m)
        self._end_ne = (n, e)
        self._end_heading = math.atan2(te, tn)

    @property
    def segments(self) -> tuple[_Line | _Arc, ...]:
        return tuple(self._segments)

    # queries
    def _local(self, s_m: float) -> tuple[_Line | _Arc, float]:
        s_m = s_m % self.length_m if self.closed else min(max(s_m, 0.0), self.length_m)
        for seg in self._segments:
            if s_m <= seg.s0_m + seg.length_m:
                return seg, max(s_m - seg.s0_m, 0.0)
        seg = self._segments[-1]
        return seg, seg.length_m

    def point(self, s_m: float) -> tuple[Vec3, Vec3, float]:
        """(pos_ned_m, tangent_unit, curvature_1_m) at arc length s (wrapped on closed tracks, clamped on open)."""
        seg, u = self._local(s_m)
        n, e, tn, te, k = seg.point(u)
        return (n, e, -self.altitude_m), (tn, te, 0.0), k

    def heading_at(self, s_m: float) -> float:
        _, t, _ = self.point(s_m)
        return math.atan2(t[1], t[0])

    def sample(self, step_m: float = 1.0) -> list[Vec3]:
        """Points every ~step_m along the track (for plots), both ends included."""
        n = max(2, math.ceil(self.length_m / step_m) + 1)
        return [self.point(self.length_m * i / (n - 1))[0] for i in range(n)]

    def _candidate(
        self, seg: _Line | _Arc, n: float, e: float, lo: float, hi: float
    ) -> tuple[float, float, float, float, float, float]:
        u = seg.nearest(n, e, lo, hi)
        pn, pe, tn, te, _ = seg.point(u)
        dn, de = n - pn, e - pe
        return dn * dn + de * de, seg.s0_m + u, pn, pe, tn, te

    def project(self, pos_ned_m: Vec3, hint_s_m: float | None = None) -> Projection:
        """Nearest point of the track to pos_ned_m.

        With `hint_s_m` (e.g. the previous projection or the reference's s_m), the search is limited to
        +-window_m of arc length around the hint, so a vehicle between the two runway straights or at the
        start/finish join stays on the segment it is flying; it falls back to the global nearest point only
        when that is more than relock_m closer. On closed tracks the returned s_m is then unwrapped to the lap
        nearest the hint.
        """
        n, e, d = float(pos_ned_m[0]), float(pos_ned_m[1]), float(pos_ned_m[2])
        best = None
        for seg in self._segments:
            c = self._candidate(seg, n, e, 0.0, seg.length_m)
            if best is None or c[0] < best[0]:
                best = c
        assert best is not None
        if hint_s_m is not None and math.isfinite(hint_s_m):
            local = self._windowed(n, e, float(hint_s_m))
            if local is not None and math.sqrt(local[0]) <= math.sqrt(best[0]) + self.relock_m:
                best = local
        _dist2, s, pn, pe, tn, te = best
        dn, de = n - pn, e - pe
        cross = -te * dn + tn * de  # right normal of the tangent (tn, te) is (-te, tn)
        along = tn * dn + te * de
        if self.closed:
            s = s % self.length_m
            if hint_s_m is not None and math.isfinite(hint_s_m):
                s += round((hint_s_m - s) / self.length_m) * self.length_m
        return Projection(s, cross, along, -d - self.altitude_m, (pn, pe, -self.altitude_m))

    def _windowed(self, n: float, e: float, hint: float):
        w = self.window_m
        L = self.length_m
        if self.closed:
            h = hint % L
            ranges = [(h - w, h + w)] if 2 * w < L else [(0.0, L)]
            # split a window crossing the join into two ranges inside [0, L]
            lo, hi = ranges[0]
            if lo < 0:
                ranges = [(0.0, hi), (L + lo, L)]
            elif hi > L:
                ranges = [(lo, L), (0.0, hi - L)]
        else:
            ranges = [(max(hint - w, 0.0), min(hint + w, L))]
        best = None
        for lo, hi in ranges:
            for seg in self._segments:
                a = max(lo, seg.s0_m) - seg.s0_m
                b = min(hi, seg.s0_m + seg.length_m) - seg.s0_m
                if b < a:
                    continue
                c = self._candidate(seg, n, e, a, b)
                if best is None or c[0] < best[0]:
                    best = c
        return best


class PointTrack:
    """The hover track: one fixed point at altitude, length 0. Errors are measured in the heading's frame."""

    closed = False
    length_m = 0.0

    def __init__(
        self,
        name: str = "hover",
        point_ne_m: tuple[float, float] = (0.0, 0.0),
        heading_rad: float = 0.0,
        altitude_m: float = 5.0,
    ) -> None:
        self.name = name
        self.point_ne_m = (float(point_ne_m[0]), float(point_ne_m[1]))
        self.heading_rad = float(heading_rad)
        self.altitude_m = float(altitude_m)

    def point(self, s_m: float) -> tuple[Vec3, Vec3, float]:
        c, s = math.cos(self.heading_rad), math.sin(self.heading_rad)
        return (self.point_ne_m[0], self.point_ne_m[1], -self.altitude_m), (c, s, 0.0), 0.0

    def heading_at(self, s_m: float) -> float:
        return self.heading_rad

    def sample(self, step_m: float = 1.0) -> list[Vec3]:
        return [self.point(0.0)[0]]

    def project(self, pos_ned_m: Vec3, hint_s_m: float | None = None) -> Projection:
        c, s = math.cos(self.heading_rad), math.sin(self.heading_rad)
        dn, de = pos_ned_m[0] - self.point_ne_m[0], pos_ned_m[1] - self.point_ne_m[1]
        return Projection(
            0.0,
            -s * dn + c * de,
            c * dn + s * de,
            -pos_ned_m[2] - self.altitude_m,
            (self.point_ne_m[0], self.point_ne_m[1], -self.altitude_m),
        )


TRACK_NAMES = ("runway", "hover", "line", "square")

_DIMS: dict[str, dict[str, float | str | tuple[float, float]]] = {
    "runway": {"straight_m": 200.0, "radius_m": 50.0, "turn": "right"},
    "hover": {},
    "line": {"length_m": 100.0},
    "square": {"side_m": 50.0, "corner_radius_m": 5.0, "turn": "right"},
}
_COMMON = {"heading_rad": 0.0, "start_ne_m": (0.0, 0.0)}


def make_track(name: str, altitude_m: float = 5.0, **dims: object) -> PathTrack | PointTrack:
    """Build a named track starting at `start_ne_m` (default home) heading `heading_rad` (default north).

    runway: straight_m (200), radius_m (50; the semicircle is pi*r = 157 m), turn ("right": arc centres east
    of the first straight). hover: the start point. line: length_m (100), open. square: side_m (50),
    corner_radius_m (5; 0 = sharp corners), turn ("right").
    """
    if name not in _DIMS:
        raise ValueError(f"unknown track {name!r} (known: {', '.join(TRACK_NAMES)})")
    allowed = {**_DIMS[name], **_COMMON}
    unknown = sorted(set(dims) - set(allowed))
    if unknown:
        raise ValueError(
            f"track {name}: unknown dimension(s) {', '.join(unknown)} (known: {', '.join(sorted(allowed))})"
        )
    p: dict = {**allowed, **dims}
    if not (math.isfinite(float(altitude_m))):
        raise ValueError(f"track {name}: altitude must be finite, got {altitude_m!r}")
    start: tuple[float, float] = tuple(float(x) for x in p["start_ne_m"])  # type: ignore[assignment]  # (north, east)
    heading = float(p["heading_rad"])
    if name == "hover":
        return PointTrack("hover", start, heading, altitude_m)
    if name == "line":
        return PathTrack("line", start, heading, altitude_m, closed=False).straight(float(p["length_m"]))
    if name == "runway":
        t = PathTrack("runway", start, heading, altitude_m, closed=True)
        r = float(p["radius_m"])
        return (
            t.straight(float(p["straight_m"]))
            .arc(r, math.pi, str(p["turn"]))
            .straight(float(p["straight_m"]))
            .arc(r, math.pi, str(p["turn"]))
        )
    # square
    side, r = float(p["side_m"]), float(p["corner_radius_m"])
    if not side > 2 * r:
        raise ValueError(f"track square: side_m ({side}) must exceed 2*corner_radius_m ({2 * r})")
    if r < 0:
        raise ValueError(f"track square: corner_radius_m must be >= 0, got {r}")
    t = PathTrack("square", start, heading, altitude_m, closed=True)
    for _ in range(4):
        t.straight(side - 2 * r)
        if r > 0:
            t.arc(r, math.pi / 2, str(p["turn"]))
        else:
            t._end_heading += (math.pi / 2) * (1 if p["turn"] == "right" else -1)
    return t


# --- reference ------------------------------------------------------------------------------------------


class ReferenceGenerator:
    """A reference point moving along `track` at `speed_m_s` for `laps` laps (open tracks: once).

    Speed follows a raised-cosine ramp over `ramp_s` from rest at t = 0 (no velocity or acceleration step),
    cruises, and ramps back to rest at the finish (s = laps x length); after that `done` is True and the
    reference holds the end point. On the hover track the reference is the point at rest and never done
    (the caller decides the duration). Pure: `at(t_s)` depends on t_s only.
    """

    def __init__(
        self, track: PathTrack | PointTrack, speed_m_s: float = 3.0, laps: int = 1, ramp_s: float = 4.0
    ) -> None:
        if not speed_m_s > 0:
            raise ValueError(f"reference speed must be > 0 m/s, got {speed_m_s!r}")
        if int(laps) < 1:
            raise ValueError(f"laps must be >= 1, got {laps!r}")
        if not ramp_s > 0:
            raise ValueError(f"ramp_s must be > 0, got {ramp_s!r}")
        self.track = track
        self.laps = int(laps) if track.closed else 1
        self.total_m = track.length_m * self.laps
        self.ramp_s = float(ramp_s)
        # a track too short for a full ramp up and down at cruise speed gets a lower peak speed
        self.speed_m_s = min(float(speed_m_s), self.total_m / self.ramp_s) if self.total_m > 0 else 0.0
        v, T = self.speed_m_s, self.ramp_s
        self.cruise_s = (self.total_m - v * T) / v if v > 0 else 0.0
        self.duration_s = 2 * T + self.cruise_s if v > 0 else math.inf

    def _profile(self, t: float) -> tuple[float, float, float]:
        """(s, speed, tangential acceleration) at time t."""
        v, T = self.speed_m_s, self.ramp_s
        if v <= 0 or t <= 0:
            return 0.0, 0.0, 0.0
        w = math.pi / T
        if t < T:
            return 0.5 * v * (t - math.sin(w * t) / w), 0.5 * v * (1 - math.cos(w * t)), 0.5 * v * w * math.sin(w * t)
        if t < T + self.cruise_s:
            return 0.5 * v * T + v * (t - T), v, 0.0
        tau = t - T - self.cruise_s
        if tau < T:
            s = 0.5 * v * T + v * self.cruise_s + 0.5 * v * (tau + math.sin(w * tau) / w)
            return min(s, self.total_m), 0.5 * v * (1 + math.cos(w * tau)), -0.5 * v * w * math.sin(w * tau)
        return self.total_m, 0.0, 0.0

    def at(self, t_s: float) -> Reference:
        s, v, a_t = self._profile(float(t_s))
        done = self.speed_m_s > 0 and t_s >= self.duration_s
        if done:
            s, v, a_t = self.total_m, 0.0, 0.0
        pos, tan, k = self.track.point(s)
        tn, te = tan[0], tan[1]
        # right normal (-te, tn); centripetal acceleration v^2 k points to the right for k > 0
        a_c = v * v * k
        acc = (a_t * tn - a_c * te, a_t * te + a_c * tn, 0.0)
        L = self.track.length_m
        lap = min(self.laps, int((s + 1e-9) // L)) if L > 0 else 0
        return Reference(
            float(t_s),
            pos,
            (v * tn, v * te, 0.0),
            acc,
            math.atan2(te, tn),
            s,
            lap,
            done,
            yaw_rate_rad_s=v * k,
            speed_m_s=v,
            curvature_1_m=k,
        )
