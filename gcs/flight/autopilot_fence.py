"""The autopilot's own geofence: brainpilot's fence, enlarged by a margin, installed on the vehicle before arming.

Owns: `fence_for` (the safety envelope's fence around the take-off point -> a `GeoFence`: a cylinder is an
inclusion circle, a box a 4-vertex inclusion polygon, both enlarged by `autopilot_fence_margin_m`; the
ceiling max_alt_m + margin), `install` (upload with the mission protocol -> enable by parameters -> download
-> compare; any mismatch or refusal is an `AutopilotFenceError`), `read_back` and `clear`. The parameters:
PX4 GF_ACTION (+ GF_MAX_VER_DIST for the ceiling: PX4 enforces an uploaded fence whenever GF_ACTION is not
0); ArduPilot FENCE_ACTION, FENCE_ALT_MAX, FENCE_TYPE (|= 1 altitude, 4 polygon/circle areas), FENCE_ENABLE 1.
Must not: encode MAVLink (gcs.link.mission, gcs.link.params do) or decide when to install (the Flight and
`brainpilot fence` do).
"""

from __future__ import annotations

import logging

from gcs.core.errors import FlightError
from gcs.flight.safety import SafetyConfig
from gcs.link.codec import Autopilot
from gcs.link.mavlink_link import MavlinkLink
from gcs.link.mission import FENCE, MissionError, download, upload
from gcs.link.mission import clear as clear_mission
from gcs.link.params import read_one, write_param
from gcs.vehicle.fence import GeoFence, box_around, circle_around, describe, from_items, same_items

log = logging.getLogger(__name__)

PX4_GF_ACTION = {"warn": 1, "hold": 2, "rtl": 3, "terminate": 4, "land": 5}
# ArduPilot FENCE_ACTION: 0 report only, 1 RTL or land, 2 always land, 4 brake or land
ARDUPILOT_FENCE_ACTION = {"warn": 0, "rtl": 1, "land": 2, "hold": 4}
ARDUPILOT_TYPE_ALT_MAX = 1
ARDUPILOT_TYPE_POLYGON = 4  # the uploaded inclusion/exclusion polygons and circles


class AutopilotFenceError(FlightError):
    """The autopilot's fence could not be installed as asked (refused, lost, or read back different)."""


def fence_for(
    safety: SafetyConfig, lat_deg: float, lon_deg: float, origin_ne_m: tuple[float, float] = (0.0, 0.0)
) -> GeoFence | None:
    """The autopilot fence of `safety` around the take-off point, `origin_ne_m` (north, east m) from the point
    (lat_deg, lon_deg) (home); None when brainpilot's fence is "none"."""
    m = safety.autopilot_fence_margin_m
    alt = safety.max_alt_m + m
    on, oe = origin_ne_m
    if safety.fence == "cylinder":
        return circle_around(lat_deg, lon_deg, on, oe, safety.fence_radius_m + m, alt)
    if safety.fence == "box":
        (s, n), (w, e) = safety.fence_north_m, safety.fence_east_m
        return box_around(lat_deg, lon_deg, (on + s - m, on + n + m), (oe + w - m, oe + e + m), alt)
    return None


async def _set(link: MavlinkLink, ts: int, tc: int, name: str, value: float, *, bytewise: bool, tries: int) -> None:
    current = await read_one(link, ts, tc, name, bytewise=bytewise, tries=tries)
    if current is None:
        raise AutopilotFenceError(f"autopilot fence: the vehicle has no parameter {name} (or did not answer)")
    if current.value == value:
        return
    echo = await write_param(link, ts, tc, name, value, current.ptype, bytewise=bytewise, tries=tries)
    if echo is None or abs(echo.value - value) > 1e-3 * max(1.0, abs(value)):
        got = "no answer" if echo is None else f"it kept {echo.value:g}"
        raise AutopilotFenceError(f"autopilot fence: could not set {name} = {value:g} ({got})")


async def _enable(
    link: MavlinkLink, ts: int, tc: int, autopilot: Autopilot, fence: GeoFence, action: str, tries: int
) -> None:
    if autopilot == Autopilot.PX4:
        await _set(link, ts, tc, "GF_ACTION", PX4_GF_ACTION[action], bytewise=True, tries=tries)
        if fence.max_alt_m is not None:
            await _set(link, ts, tc, "GF_MAX_VER_DIST", fence.max_alt_m, bytewise=True, tries=tries)
        return
    if action not in ARDUPILOT_FENCE_ACTION:
        raise AutopilotFenceError(f"autopilot fence: ArduPilot has no fence action {action!r} (FENCE_ACTION)")
    await _set(link, ts, tc, "FENCE_ACTION", ARDUPILOT_FENCE_ACTION[action], bytewise=False, tries=tries)
    ftype = ARDUPILOT_TYPE_POLYGON
    if fence.max_alt_m is not None:
        await _set(link, ts, tc, "FENCE_ALT_MAX", fence.max_alt_m, bytewise=False, tries=tries)
        ftype |= ARDUPILOT_TYPE_ALT_MAX
    current = await read_one(link, ts, tc, "FENCE_TYPE", bytewise=False, tries=tries)
    if current is None:
        raise AutopilotFenceError("autopilot fence: the vehicle has no parameter FENCE_TYPE (or did not answer)")
    await _set(link, ts, tc, "FENCE_TYPE", int(current.value) | ftype, bytewise=False, tries=tries)
    await _set(link, ts, tc, "FENCE_ENABLE", 1, bytewise=False, tries=tries)


async def install(
    link: MavlinkLink,
    target_system: int,
    target_component: int,
    autopilot: Autopilot,
    fence: GeoFence,
    action: str,
    *,
    tries: int = 5,
) -> None:
    """Upload `fence`, enable it with breach action `action`, download it and compare: returns when the
    vehicle holds exactly this fence, enabled; AutopilotFenceError otherwise."""
    items = fence.items()
    try:
        await upload(link, target_system, target_component, items, FENCE, retries=tries)
        await _enable(link, target_system, target_component, autopilot, fence, action, tries)
        back = await download(link, target_system, target_component, FENCE, retries=tries)
    except MissionError as exc:
        raise AutopilotFenceError(f"autopilot fence: {exc}") from None
    if not same_items(items, back):
        raise AutopilotFenceError(
            f"autopilot fence: read back {len(back)} item(s) different from the {len(items)} uploaded"
        )
    log.info("autopilot fence installed (%s on breach): %s", action, describe(fence))


async def read_back(
    link: MavlinkLink, target_system: int, target_component: int, autopilot: Autopilot, *, tries: int = 5
) -> GeoFence | None:
    """The vehicle's fence (None: no areas uploaded), with its altitude limit if one is enabled."""
    try:
        items = await download(link, target_system, target_component, FENCE, retries=tries)
    except MissionError as exc:
        raise AutopilotFenceError(f"autopilot fence: {exc}") from None
    px4 = autopilot == Autopilot.PX4
    alt = await read_one(
        link, target_system, target_component, "GF_MAX_VER_DIST" if px4 else "FENCE_ALT_MAX", bytewise=px4, tries=tries
    )
    max_alt = alt.value if alt is not None and alt.value > 0 else None
    try:
        return from_items(items, max_alt)
    except ValueError as exc:
        raise AutopilotFenceError(f"autopilot fence: {exc}") from None


async def clear(link: MavlinkLink, target_system: int, target_component: int, *, tries: int = 5) -> None:
    """Remove every fence area from the vehicle (MISSION_CLEAR_ALL of the fence list)."""
    try:
        await clear_mission(link, target_system, target_component, FENCE, retries=tries)
    except MissionError as exc:
        raise AutopilotFenceError(f"autopilot fence: {exc}") from None
