"""The mock's parameter and mission micro-services, as PX4 and ArduPilot answer them.

Owns: PARAM_REQUEST_LIST (queued on the link, paced by the endpoint), PARAM_REQUEST_READ, PARAM_SET (the
write, and the resulting value broadcast even if it failed [notes §7]), PARAM_VALUE encoding per
personality, and an always-empty mission store (MISSION_REQUEST_LIST / CLEAR_ALL / COUNT). Must not: validate
parameter values (`ParamTable` does) or fly missions.
"""

from __future__ import annotations

import math
from collections import deque
from typing import TYPE_CHECKING

from pymavlink.dialects.v20 import ardupilotmega as M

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
    """An empty mission store: uploads of zero items are accepted, anything else is not supported."""

    def __init__(self, ep: MavlinkEndpoint) -> None:
        self.ep = ep

    def on_request_list(self, link: Link, msg) -> None:
        if not for_us(msg.target_system, msg.target_component):
            return
        self.ep.send(
            link, M.MAVLink_mission_count_message(msg.get_srcSystem(), msg.get_srcComponent(), 0, msg.mission_type)
        )

    def on_clear_all(self, link: Link, msg) -> None:
        if not for_us(msg.target_system, msg.target_component):
            return
        self.ep.send(
            link,
            M.MAVLink_mission_ack_message(
                msg.get_srcSystem(), msg.get_srcComponent(), M.MAV_MISSION_ACCEPTED, msg.mission_type
            ),
        )

    def on_count(self, link: Link, msg) -> None:
        if not for_us(msg.target_system, msg.target_component):
            return
        result = M.MAV_MISSION_ACCEPTED if msg.count == 0 else M.MAV_MISSION_UNSUPPORTED
        self.ep.send(
            link, M.MAVLink_mission_ack_message(msg.get_srcSystem(), msg.get_srcComponent(), result, msg.mission_type)
        )
