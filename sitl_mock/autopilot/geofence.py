"""The fence uploaded to the mock with the mission protocol (`mission_type` FENCE), as geometry in its local frame.

Owns: `UploadedFence` — inclusion and exclusion circles and polygons in local NED metres (north, east about the
boot position), built from the stored fence items (MAV_CMD_NAV_FENCE_*: 5001 polygon vertex inclusion, 5002
exclusion, 5003 circle inclusion, 5004 exclusion; lat/lon as deg*1e7) with their validation (the
MAV_MISSION_RESULT an upload ends with), and the breach tests of each firmware: PX4's geofence wants the
vehicle inside *any* inclusion area (src/modules/navigator/geofence.cpp), ArduPilot's AC_PolyFence_loader
inside *every* one; both want it outside every exclusion area.
Must not: talk MAVLink, read params or act on a breach (the personalities do).
"""

from __future__ import annotations

import math
from collections.abc import Callable, Sequence
from dataclasses import dataclass

POLYGON_INCLUSION = 5001
POLYGON_EXCLUSION = 5002
CIRCLE_INCLUSION = 5003
CIRCLE_EXCLUSION = 5004
FENCE_COMMANDS = frozenset((POLYGON_INCLUSION, POLYGON_EXCLUSION, CIRCLE_INCLUSION, CIRCLE_EXCLUSION))

# MAV_MISSION_RESULT codes this module returns
ACCEPTED = 0
UNSUPPORTED = 3
INVALID_PARAM1 = 6


@dataclass(frozen=True, slots=True)
class FenceItem:
    """One stored fence item, as MISSION_ITEM_INT carries it (x, y: lat, lon deg*1e7)."""

    frame: int
    command: int
    param1: float
    param2: float
    param3: float
    param4: float
    x: int
    y: int
    z: float


@dataclass(frozen=True, slots=True)
class Circle:
    north_m: float
    east_m: float
    radius_m: float
    inclusion: bool

    def inside(self, n: float, e: float) -> bool:
        return math.hypot(n - self.north_m, e - self.east_m) <= self.radius_m


@dataclass(frozen=True, slots=True)
class Polygon:
    vertices_ne_m: tuple[tuple[float, float], ...]
    inclusion: bool

    def inside(self, n: float, e: float) -> bool:
        """Even-odd ray test (a point on an edge counts as inside for practical purposes)."""
        inside = False
        v = self.vertices_ne_m
        j = len(v) - 1
        for i in range(len(v)):
            (ni, ei), (nj, ej) = v[i], v[j]
            if (ei > e) != (ej > e) and n < (nj - ni) * (e - ei) / (ej - ei) + ni:
                inside = not inside
            j = i
        return inside


@dataclass(frozen=True, slots=True)
class UploadedFence:
    areas: tuple[Circle | Polygon, ...] = ()

    @property
    def empty(self) -> bool:
        return not self.areas

    def breached(self, n: float, e: float, *, any_inclusion: bool) -> str | None:
        """The kind of area breached at local (n, e) ("polygon" or "circle"), or None. `any_inclusion`: PX4
        (inside one inclusion area is enough); otherwise ArduPilot (inside all of them)."""
        inclusions = [a for a in self.areas if a.inclusion]
        for a in self.areas:
            if not a.inclusion and a.inside(n, e):
                return _kind(a)
        if not inclusions:
            return None
        if any_inclusion:
            return None if any(a.inside(n, e) for a in inclusions) else _kind(inclusions[0])
        for a in inclusions:
            if not a.inside(n, e):
                return _kind(a)
        return None


def _kind(area: Circle | Polygon) -> str:
    return "circle" if isinstance(area, Circle) else "polygon"


def build(
    items: Sequence[FenceItem], to_local: Callable[[int, int], tuple[float, float]]
) -> tuple[int, UploadedFence | None]:
    """(MAV_MISSION_RESULT, the fence) of an uploaded item list; `to_local(lat_e7, lon_e7)` -> (north, east) m.
    A polygon is `param1` consecutive vertices of one command (at least 3); a circle's radius is `param1` > 0."""
    areas: list[Circle | Polygon] = []
    i = 0
    while i < len(items):
        it = items[i]
        if it.command not in FENCE_COMMANDS:
            return UNSUPPORTED, None
        if it.command in (CIRCLE_INCLUSION, CIRCLE_EXCLUSION):
            if not (math.isfinite(it.param1) and it.param1 > 0):
                return INVALID_PARAM1, None
            n, e = to_local(it.x, it.y)
            areas.append(Circle(n, e, float(it.param1), it.command == CIRCLE_INCLUSION))
            i += 1
            continue
        count = int(it.param1) if math.isfinite(it.param1) else 0
        group = items[i : i + count]
        if count < 3 or len(group) < count or any(g.command != it.command or int(g.param1) != count for g in group):
            return INVALID_PARAM1, None
        areas.append(Polygon(tuple(to_local(g.x, g.y) for g in group), it.command == POLYGON_INCLUSION))
        i += count
    return ACCEPTED, UploadedFence(tuple(areas))
