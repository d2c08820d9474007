"""Local north/east metres about a geodetic point <-> latitude/longitude, for the fence the autopilot is sent.

Owns: the azimuthal equidistant projection on a sphere of PX4's radius (what PX4's lib/geo map projection and,
to well under a centimetre at fence distances, ArduPilot's `Location::offset` do), both ways, about a
reference (lat, lon) in degrees. Must not: know about home, frames of MAVLink messages or do I/O. (The mock
has its own copy: `sitl_mock` shares no code with the ground station, so a bug here cannot cancel out there.)
"""

from __future__ import annotations

import math

EARTH_RADIUS_M = 6371000.0


def offset_lat_lon(lat_deg: float, lon_deg: float, north_m: float, east_m: float) -> tuple[float, float]:
    """The point `north_m`, `east_m` from (lat_deg, lon_deg): (lat, lon) in degrees."""
    dist = math.hypot(north_m, east_m)
    if dist == 0.0:
        return float(lat_deg), float(lon_deg)
    # great-circle destination: angular distance c along bearing b
    c = dist / EARTH_RADIUS_M
    b = math.atan2(east_m, north_m)
    la1, lo1 = math.radians(lat_deg), math.radians(lon_deg)
    la2 = math.asin(math.sin(la1) * math.cos(c) + math.cos(la1) * math.sin(c) * math.cos(b))
    lo2 = lo1 + math.atan2(math.sin(b) * math.sin(c) * math.cos(la1), math.cos(c) - math.sin(la1) * math.sin(la2))
    return math.degrees(la2), (math.degrees(lo2) + 180.0) % 360.0 - 180.0


def north_east_of(lat_ref_deg: float, lon_ref_deg: float, lat_deg: float, lon_deg: float) -> tuple[float, float]:
    """(north, east) metres of (lat_deg, lon_deg) from the reference: the inverse of `offset_lat_lon`."""
    la1, la2 = math.radians(lat_ref_deg), math.radians(lat_deg)
    dlo = math.radians(lon_deg - lon_ref_deg)
    # distance by the haversine formula (well-conditioned at short range), bearing from the reference
    h = math.sin((la2 - la1) / 2) ** 2 + math.cos(la1) * math.cos(la2) * math.sin(dlo / 2) ** 2
    c = 2.0 * math.asin(min(1.0, math.sqrt(h)))
    if c == 0.0:
        return 0.0, 0.0
    b = math.atan2(
        math.sin(dlo) * math.cos(la2), math.cos(la1) * math.sin(la2) - math.sin(la1) * math.cos(la2) * math.cos(dlo)
    )
    dist = c * EARTH_RADIUS_M
    return dist * math.cos(b), dist * math.sin(b)
