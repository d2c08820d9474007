"""The autopilot's own geofence as brainpilot sends it: geometry, its mission items, and the read-back check.

Owns: `GeoFence` (one inclusion area — a circle or a polygon, lat/lon degrees — plus the altitude limit that
goes to parameters), its items (`FenceItem` = gcs.link.mission.MissionItem, one MISSION_ITEM_INT of
`mission_type` FENCE: MAV_CMD_NAV_FENCE_CIRCLE_INCLUSION 5003 with param1 = radius, or
MAV_CMD_NAV_FENCE_POLYGON_VERTEX_INCLUSION 5001 with param1 = vertex count; x/y = lat/lon deg*1e7, frame
MAV_FRAME_GLOBAL_INT), the encoding both ways, `same_items` (a download equals an
upload: identical integers, the float32 radius within its rounding) and `describe`. Builders from a local
shape around a geodetic point (`circle_around`, `box_around`). Must not: do I/O or know brainpilot's
safety envelope (gcs.flight.autopilot_fence maps it here).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

from gcs.link.mission import MissionItem as FenceItem
from gcs.vehicle.geodesy import north_east_of, offset_lat_lon

CIRCLE_INCLUSION = 5003  # MAV_CMD_NAV_FENCE_CIRCLE_INCLUSION
POLYGON_VERTEX_INCLUSION = 5001  # MAV_CMD_NAV_FENCE_POLYGON_VERTEX_INCLUSION
CIRCLE_EXCLUSION = 5004
POLYGON_VERTEX_EXCLUSION = 5002
__all__ = ["FenceItem", "GeoFence", "box_around", "circle_around", "describe", "from_items", "same_items"]


@dataclass(frozen=True, slots=True)
class GeoFence:
    """An inclusion circle (`center_lat_lon_deg`, `radius_m`) or polygon (`vertices_lat_lon_deg`), and the
    altitude limit above home (`max_alt_m`, set by parameters; None = leave it). Exactly one area."""

    center_lat_lon_deg: tuple[float, float] | None = None
    radius_m: float | None = None
    vertices_lat_lon_deg: tuple[tuple[float, float], ...] = ()
    max_alt_m: float | None = None

    def __post_init__(self) -> None:
        circle = self.center_lat_lon_deg is not None
        if circle == bool(self.vertices_lat_lon_deg):
            raise ValueError("a fence is one circle or one polygon")
        if circle and not (self.radius_m is not None and math.isfinite(self.radius_m) and self.radius_m > 0):
            raise ValueError(f"fence radius must be a positive number of metres, got {self.radius_m!r}")
        if not circle and len(self.vertices_lat_lon_deg) < 3:
            raise ValueError("a fence polygon needs at least 3 vertices")
        if self.max_alt_m is not None and not (math.isfinite(self.max_alt_m) and self.max_alt_m > 0):
            raise ValueError(f"fence altitude must be a positive number of metres, got {self.max_alt_m!r}")

    @property
    def kind(self) -> str:
        return "circle" if self.center_lat_lon_deg is not None else "polygon"

    def items(self) -> list[FenceItem]:
        """The mission items of this fence, in upload order."""
        if self.center_lat_lon_deg is not None:
            lat, lon = self.center_lat_lon_deg
            return [FenceItem(CIRCLE_INCLUSION, float(self.radius_m or 0.0), _e7(lat), _e7(lon))]
        n = len(self.vertices_lat_lon_deg)
        return [
            FenceItem(POLYGON_VERTEX_INCLUSION, float(n), _e7(lat), _e7(lon)) for lat, lon in self.vertices_lat_lon_deg
        ]


def _e7(deg: float) -> int:
    return round(deg * 1e7)


def circle_around(
    lat_deg: float, lon_deg: float, north_m: float, east_m: float, radius_m: float, max_alt_m: float | None
) -> GeoFence:
    """An inclusion circle of `radius_m` centred `north_m`, `east_m` from (lat_deg, lon_deg)."""
    return GeoFence(
        center_lat_lon_deg=offset_lat_lon(lat_deg, lon_deg, north_m, east_m), radius_m=radius_m, max_alt_m=max_alt_m
    )


def box_around(
    lat_deg: float,
    lon_deg: float,
    north_m: tuple[float, float],
    east_m: tuple[float, float],
    max_alt_m: float | None,
) -> GeoFence:
    """A 4-vertex inclusion polygon: the box `north_m` x `east_m` (min, max metres) about (lat_deg, lon_deg),
    corners in clockwise order seen from above (south-west, north-west, north-east, south-east)."""
    (s, n), (w, e) = north_m, east_m
    corners = ((s, w), (n, w), (n, e), (s, e))
    return GeoFence(
        vertices_lat_lon_deg=tuple(offset_lat_lon(lat_deg, lon_deg, a, b) for a, b in corners), max_alt_m=max_alt_m
    )


def from_items(items: list[FenceItem], max_alt_m: float | None = None) -> GeoFence | None:
    """The fence of downloaded items (one inclusion circle or polygon), or None for an empty list.
    ValueError for anything else (exclusion areas, several areas, unknown commands): not one of ours."""
    if not items:
        return None
    first = items[0]
    if first.command == CIRCLE_INCLUSION and len(items) == 1:
        return GeoFence(center_lat_lon_deg=(first.x * 1e-7, first.y * 1e-7), radius_m=first.param1, max_alt_m=max_alt_m)
    if first.command == POLYGON_VERTEX_INCLUSION and all(
        it.command == POLYGON_VERTEX_INCLUSION and int(it.param1) == len(items) for it in items
    ):
        return GeoFence(vertices_lat_lon_deg=tuple((it.x * 1e-7, it.y * 1e-7) for it in items), max_alt_m=max_alt_m)
    raise ValueError(
        f"a fence of {len(items)} items that brainpilot does not write (commands {sorted({i.command for i in items})})"
    )


def same_items(a: list[FenceItem], b: list[FenceItem]) -> bool:
    """`b` (downloaded) is `a` (uploaded): same commands, frames and lat/lon integers; the float params equal
    within float32 rounding (MISSION_ITEM_INT carries them as float32)."""
    if len(a) != len(b):
        return False
    for x, y in zip(a, b, strict=True):
        if (x.command, x.x, x.y) != (y.command, y.x, y.y) or x.frame != y.frame:
            return False
        for p, q in ((x.param1, y.param1), (x.param2, y.param2), (x.param3, y.param3), (x.param4, y.param4)):
            if not math.isclose(p, q, rel_tol=1e-6, abs_tol=1e-6):
                return False
    return True


def local_vertices(fence: GeoFence, lat_ref_deg: float, lon_ref_deg: float) -> list[tuple[float, float]]:
    """The polygon's vertices (or the circle's centre) as (north, east) metres from the reference."""
    pts = [fence.center_lat_lon_deg] if fence.center_lat_lon_deg is not None else list(fence.vertices_lat_lon_deg)
    return [north_east_of(lat_ref_deg, lon_ref_deg, lat, lon) for lat, lon in pts]


def describe(fence: GeoFence | None) -> str:
    """One line: what the fence is."""
    if fence is None:
        return "no fence"
    alt = "" if fence.max_alt_m is None else f", max altitude {fence.max_alt_m:g} m"
    if fence.center_lat_lon_deg is not None:
        lat, lon = fence.center_lat_lon_deg
        return f"circle inclusion: centre {lat:.7f}, {lon:.7f}, radius {fence.radius_m:g} m{alt}"
    pts = " ".join(f"{lat:.7f},{lon:.7f}" for lat, lon in fence.vertices_lat_lon_deg)
    return f"polygon inclusion: {len(fence.vertices_lat_lon_deg)} vertices {pts}{alt}"
