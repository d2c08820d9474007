"""The mock's parameter and mission micro-services, as PX4 and ArduPilot answer them.

Owns: PARAM_REQUEST_LIST (queued on the link, paced by the endpoint), PARAM_REQUEST_READ, PARAM_SET (the
write, and the resulting value broadcast even if it failed [notes §7]), PARAM_VALUE encoding per
personality, and the mission protocol: the fence store (`mission_type` FENCE, handed to the autopilot once
uploaded) and empty mission / rally lists. Must not: validate parameter values (`ParamTable` does), decide
what a fence does (the autopilot's personalities do) or fly missions.
"""

from __future__ import annotations

import math
from collections import deque
from dataclasses import dataclass, field
from typing import TYPE_CHECKING

from pymavlink.dialects.v20 import ardupilotmega as M

from sitl_mock.autopilot import geofence
from sitl_mock.autopilot.geofence import FenceItem
from sitl_mock.endpoint.link import Link, for_us

if TYPE_CHECKING:
    from sitl_mock.endpoint.core import MavlinkEndpoint


def _param_name(raw) -> str:
    if isinstance(raw, bytes):
        raw = raw.decode("ascii", "replace")
    return str(raw).split("\x00", 1)[0]


class ParamService:
    """The parameter protocol over one `MavlinkEndpoint`'s `ParamTable`."""

    def __init__(self, ep: MavlinkEndpoint) -> None:
        self.ep = ep
        self.params = ep.params

    def message(self, index: int):
        """PARAM_VALUE of the parameter at `index`."""
        name = self.params.name_at(index)
        ptype = self.params.type_of(name)
        wire = self.ep.wire.param_to_wire(self.params.get(name), ptype)
        return M.MAVLink_param_value_message(name.encode("ascii")[:16], wire, ptype, self.params.count, index)

    def _count(self) -> int:
        return int(self.params.count)

    def _index_of(self, name: str) -> int | None:
        try:
            return int(self.params.index_of(name))
        except (KeyError, ValueError):
            return None

    def on_request_list(self, link: Link, msg) -> None:
        if not for_us(msg.target_system, msg.target_component):
            return
        link.param_queue = deque(range(self._count()))
        link.param_next_s = self.ep.now_s
        self.ep.reschedule(self.ep.now_s)

    def on_request_read(self, link: Link, msg) -> None:
        if not for_us(msg.target_system, msg.target_component):
            return
        if msg.param_index >= 0:
            idx = msg.param_index if msg.param_index < self._count() else None
        else:
            idx = self._index_of(_param_name(msg.param_id))
        if idx is None:
            self.ep.warn_once("param_read", f"unknown parameter {msg.param_id!r} / {msg.param_index}")
            return
        self.ep.send(link, self.message(idx))

    def on_set(self, link: Link, msg) -> None:
        ep = self.ep
        if not for_us(msg.target_system, msg.target_component):
            return
        name = _param_name(msg.param_id)
        idx = self._index_of(name)
        if idx is None:
            if ep.wire.unknown_param_text:
                ep.statustext(M.MAV_SEVERITY_ERROR, f"[mavlink] unknown param: {name[:32]}")
            return
        value = ep.wire.param_from_wire(msg.param_value, msg.param_type)
        if math.isfinite(value):
            try:
                self.params.set(name, value)
            except (ValueError, TypeError) as exc:
                ep.warn_once("param_set", f"PARAM_SET {name}: {exc}")
        ep.broadcast(self.message(idx))  # the resulting value, even if the write failed [notes §7]


class MissionService:
    """The mission protocol [notes §7] for `mission_type` FENCE (stored; on a complete upload handed to the
    autopilot as an `UploadedFence`), and empty mission / rally lists (their uploads of items are unsupported).

    Upload: MISSION_COUNT (a new one restarts) -> MISSION_REQUEST_INT(seq) <-> MISSION_ITEM_INT (or the legacy
    MISSION_REQUEST / MISSION_ITEM) -> MISSION_ACK with the validation's result. An item other than the one
    expected is answered by re-requesting the expected one (a duplicate after a lost request, or out of order);
    the last item again after the upload ended gets the ACK again (the GCS lost it, as PX4 does); an item
    with no upload under way: MAV_MISSION_INVALID_SEQUENCE. Count over `MAX_FENCE_ITEMS`: NO_SPACE; count 0:
    cleared. Download: MISSION_REQUEST_LIST -> MISSION_COUNT, MISSION_REQUEST(_INT)(seq) -> the item, a seq
    past the end -> MISSION_ACK INVALID_SEQUENCE. MISSION_CLEAR_ALL (the type, or 255) -> MISSION_ACK."""

    MAX_FENCE_ITEMS = 64

    def __init__(self, ep: MavlinkEndpoint) -> None:
        self.ep = ep
        self.fence: list[FenceItem] = []
        self._upload: _Upload | None = None
        self._last_upload: tuple[int, int] | None = None  # (mission_type, count) of the last completed upload

    def _ack(self, link: Link, msg, result: int, mission_type: int) -> None:
        self.ep.send(
            link, M.MAVLink_mission_ack_message(msg.get_srcSystem(), msg.get_srcComponent(), result, mission_type)
        )

    def _store(self, mission_type: int) -> list[FenceItem] | None:
        return self.fence if mission_type == M.MAV_MISSION_TYPE_FENCE else None

    def _install(self, items: list[FenceItem]) -> int:
        """Validate and hand the fence to the autopilot; the MAV_MISSION_RESULT."""
        ap = self.ep.autopilot

        def to_local(lat_e7: int, lon_e7: int) -> tuple[float, float]:
            n, e, _ = ap.global_to_local(lat_e7, lon_e7, 0.0)
            return n, e

        result, fence = geofence.build(items, to_local)
        if fence is not None:
            self.fence = list(items)
            ap.set_uploaded_fence(fence)
        return result

    # -- download -------------------------------------------------------------------------------------------
    def on_request_list(self, link: Link, msg) -> None:
        if not for_us(msg.target_system, msg.target_component):
            return
        items = self._store(msg.mission_type) or []
        self.ep.send(
            link,
            M.MAVLink_mission_count_message(msg.get_srcSystem(), msg.get_srcComponent(), len(items), msg.mission_type),
        )

    def on_request(self, link: Link, msg) -> None:
        """MISSION_REQUEST_INT, or the legacy MISSION_REQUEST (answered with MISSION_ITEM, degrees as floats)."""
        if not for_us(msg.target_system, msg.target_component):
            return
        items = self._store(msg.mission_type) or []
        if not 0 <= msg.seq < len(items):
            self._ack(link, msg, M.MAV_MISSION_INVALID_SEQUENCE, msg.mission_type)
            return
        it = items[msg.seq]
        src = msg.get_srcSystem(), msg.get_srcComponent()
        args = (it.frame, it.command, 0, 1, it.param1, it.param2, it.param3, it.param4)
        if msg.get_type() == "MISSION_REQUEST":
            out = M.MAVLink_mission_item_message(*src, msg.seq, *args, it.x * 1e-7, it.y * 1e-7, it.z, msg.mission_type)
        else:
            out = M.MAVLink_mission_item_int_message(*src, msg.seq, *args, it.x, it.y, it.z, msg.mission_type)
        self.ep.send(link, out)

    # -- clear ----------------------------------------------------------------------------------------------
    def on_clear_all(self, link: Link, msg) -> None:
        if not for_us(msg.target_system, msg.target_component):
            return
        if msg.mission_type in (M.MAV_MISSION_TYPE_FENCE, M.MAV_MISSION_TYPE_ALL):
            self._install([])
        self._upload = None
        self._ack(link, msg, M.MAV_MISSION_ACCEPTED, msg.mission_type)

    # -- upload ---------------------------------------------------------------------------------------------
    def on_count(self, link: Link, msg) -> None:
        if not for_us(msg.target_system, msg.target_component):
            return
        mtype = msg.mission_type
        self._upload = None
        if msg.count == 0:
            if mtype == M.MAV_MISSION_TYPE_FENCE:
                self._install([])
            self._last_upload = None
            self._ack(link, msg, M.MAV_MISSION_ACCEPTED, mtype)
            return
        if mtype != M.MAV_MISSION_TYPE_FENCE:
            self._ack(link, msg, M.MAV_MISSION_UNSUPPORTED, mtype)
            return
        if msg.count > self.MAX_FENCE_ITEMS:
            self._ack(link, msg, M.MAV_MISSION_NO_SPACE, mtype)
            return
        self._upload = _Upload(link, msg.get_srcSystem(), msg.get_srcComponent(), mtype, msg.count)
        self._request(self._upload)

    def _request(self, up: _Upload) -> None:
        seq = len(up.items)
        if up.legacy:
            out = M.MAVLink_mission_request_message(up.sysid, up.compid, seq, up.mission_type)
        else:
            out = M.MAVLink_mission_request_int_message(up.sysid, up.compid, seq, up.mission_type)
        self.ep.send(up.link, out)

    def on_item(self, link: Link, msg) -> None:
        """MISSION_ITEM_INT, or the legacy MISSION_ITEM (lat/lon in degrees)."""
        if not for_us(msg.target_system, msg.target_component):
            return
        legacy = msg.get_type() == "MISSION_ITEM"
        up = self._upload
        if up is None or up.link is not link or up.mission_type != msg.mission_type:
            if self._last_upload == (msg.mission_type, msg.seq + 1):
                self._ack(link, msg, M.MAV_MISSION_ACCEPTED, msg.mission_type)  # our ACK was lost: again
            else:
                self._ack(link, msg, M.MAV_MISSION_INVALID_SEQUENCE, msg.mission_type)
            return
        up.legacy = legacy
        if msg.seq != len(up.items):
            self._request(up)  # a duplicate (our request was lost) or out of order: ask for the one we need
            return
        if msg.frame not in _GLOBAL_FRAMES:
            self._upload = None
            self._ack(link, msg, M.MAV_MISSION_UNSUPPORTED_FRAME, up.mission_type)
            return
        x, y = (round(msg.x * 1e7), round(msg.y * 1e7)) if legacy else (int(msg.x), int(msg.y))
        up.items.append(
            FenceItem(msg.frame, msg.command, msg.param1, msg.param2, msg.param3, msg.param4, x, y, float(msg.z))
        )
        if len(up.items) < up.count:
            self._request(up)
            return
        self._upload = None
        result = self._install(up.items)
        self._last_upload = (up.mission_type, up.count) if result == M.MAV_MISSION_ACCEPTED else None
        self._ack(link, msg, result, up.mission_type)


_GLOBAL_FRAMES = frozenset(
    (
        M.MAV_FRAME_GLOBAL,
        M.MAV_FRAME_GLOBAL_INT,
        M.MAV_FRAME_GLOBAL_RELATIVE_ALT,
        M.MAV_FRAME_GLOBAL_RELATIVE_ALT_INT,
    )
)


@dataclass
class _Upload:
    """An upload under way: who sends it, and the items so far."""

    link: Link
    sysid: int
    compid: int
    mission_type: int
    count: int
    items: list[FenceItem] = field(default_factory=list)
    legacy: bool = False
