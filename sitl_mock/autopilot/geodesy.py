"""The mock's local frame on the globe: local NED metres about the boot position <-> latitude, longitude, altitude.

Owns: PX4's azimuthal equidistant map projection (lib/geo) about a fixed origin, both ways. Must not: know
about home, modes or MAVLink frames (callers pick relative or AMSL altitudes).
"""

from __future__ import annotations

import math
from collections.abc import Sequence

EARTH_RADIUS_M = 6371000.0  # PX4's CONSTANTS_RADIUS_OF_EARTH (map projection)


class LocalFrame:
    """Local NED (m) about `origin` = (lat deg, lon deg, alt m AMSL)."""

    def __init__(self, lat_deg: float, lon_deg: float, alt_m: float) -> None:
        self.origin = (lat_deg, lon_deg, alt_m)
        self._ref_lat = math.radians(lat_deg)
        self._ref_lon = math.radians(lon_deg)
        self._ref_sin_lat = math.sin(self._ref_lat)
        self._ref_cos_lat = math.cos(self._ref_lat)

    def to_global(
        self, n: float | Sequence[float], e: float | None = None, d: float | None = None
    ) -> tuple[float, float, float]:
        """Local NED -> (lat deg, lon deg, alt m AMSL). Accepts `(n, e, d)` or one 3-sequence."""
        if e is None:
            n, e, d = n  # type: ignore[misc]  # the one-3-sequence form
        x_rad = float(n) / EARTH_RADIUS_M  # type: ignore[arg-type]  # a float now: unpacked above if it was not
        y_rad = float(e) / EARTH_RADIUS_M
        c = math.hypot(x_rad, y_rad)
        if c > 1e-15:
            sin_c, cos_c = math.sin(c), math.cos(c)
            lat = math.asin(max(-1.0, min(1.0, cos_c * self._ref_sin_lat + x_rad * sin_c * self._ref_cos_lat / c)))
            lon = self._ref_lon + math.atan2(
                y_rad * sin_c, c * self._ref_cos_lat * cos_c - x_rad * self._ref_sin_lat * sin_c
            )
        else:
            lat, lon = self._ref_lat, self._ref_lon
        return (math.degrees(lat), (math.degrees(lon) + 180.0) % 360.0 - 180.0, self.origin[2] - float(d))  # type: ignore[arg-type]  # given with e, or unpacked

    def to_local(self, lat_int: float, lon_int: float, alt_m: float) -> tuple[float, float, float]:
        """(lat deg*1e7, lon deg*1e7, alt m AMSL) -> local NED m."""
        lat = math.radians(lat_int * 1e-7)
        lon = math.radians(lon_int * 1e-7)
        sin_lat, cos_lat = math.sin(lat), math.cos(lat)
        cos_d_lon = math.cos(lon - self._ref_lon)
        arg = max(-1.0, min(1.0, self._ref_sin_lat * sin_lat + self._ref_cos_lat * cos_lat * cos_d_lon))
        c = math.acos(arg)
        k = 1.0 if abs(c) < 1e-12 else c / math.sin(c)
        x = k * (self._ref_cos_lat * sin_lat - self._ref_sin_lat * cos_lat * cos_d_lon) * EARTH_RADIUS_M
        y = k * cos_lat * math.sin(lon - self._ref_lon) * EARTH_RADIUS_M
        return (x, y, self.origin[2] - float(alt_m))
