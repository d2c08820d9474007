"""The mock's inbound flight traffic: COMMAND_LONG / COMMAND_INT, SET_MODE, setpoints and stream requests.

Owns: the commands the endpoint answers itself (SET/GET_MESSAGE_INTERVAL, REQUEST_MESSAGE,
REQUEST_AUTOPILOT_CAPABILITIES, GET_HOME_POSITION), routing every other command, SET_MODE and
SET_POSITION_TARGET_* into the autopilot, their COMMAND_ACKs (and the `CommandFaults` applied on the way:
ACKs dropped, commands ignored, mode changes refused or ignored), the sanity check on setpoint values (and the
local-frame offset on LOCAL_NED positions), and REQUEST_DATA_STREAM. Must not: decide flight behaviour (the
autopilot does) or read a clock (`ep.now_s` is the vehicle time).
"""

from __future__ import annotations

import logging
import math
from collections.abc import Callable
from typing import TYPE_CHECKING

from pymavlink.dialects.v20 import ardupilotmega as M

from sitl_mock.endpoint.faults import requested_mode
from sitl_mock.endpoint.link import SYSID, Link, for_us
from sitl_mock.endpoint.profiles import AP_STREAM_GROUPS, AUTOPILOT_VERSION, HEARTBEAT, PX4

if TYPE_CHECKING:
    from sitl_mock.endpoint.core import MavlinkEndpoint

log = logging.getLogger(__name__)

_ACCEPTED = M.MAV_RESULT_ACCEPTED
_UNSUPPORTED = M.MAV_RESULT_UNSUPPORTED
_DENIED = M.MAV_RESULT_DENIED
_FAILED = M.MAV_RESULT_FAILED
# Setpoint values beyond this are treated as garbage (no real mission goes 1000 km or 1000 m/s).
_SETPOINT_ABS_LIMIT = 1.0e6
_POS_BITS = (1, 2, 4, 8, 16, 32, 64, 128, 256, 1024, 2048)
_INVALID_TEXT_EVERY_S = 1.0

#: a command the endpoint answers itself: (link, msg, params) -> (MAV_RESULT, what to send after the ACK)
LocalCommand = Callable[[Link, object, tuple], tuple[int, Callable[[], None] | None]]


class InboundCommands:
    """Commands, modes and setpoints arriving at one `MavlinkEndpoint`."""

    def __init__(self, ep: MavlinkEndpoint) -> None:
        self.ep = ep
        self._invalid_texts: dict[str, float] = {}
        self._local: dict[int, LocalCommand] = {
            M.MAV_CMD_SET_MESSAGE_INTERVAL: self._set_message_interval,
            M.MAV_CMD_GET_MESSAGE_INTERVAL: self._get_message_interval,
            M.MAV_CMD_REQUEST_MESSAGE: self._request_message,
            M.MAV_CMD_REQUEST_AUTOPILOT_CAPABILITIES: self._request_capabilities,
            M.MAV_CMD_GET_HOME_POSITION: self._get_home_position,
        }

    # ------------------------------------------------------------------------------------- commands
    def on_command_long(self, link: Link, msg) -> None:
        if not for_us(msg.target_system, msg.target_component):
            return
        p = (msg.param1, msg.param2, msg.param3, msg.param4, msg.param5, msg.param6, msg.param7)
        self._command(link, msg, msg.command, p, None)

    def on_command_int(self, link: Link, msg) -> None:
        if not for_us(msg.target_system, msg.target_component):
            return
        p = (msg.param1, msg.param2, msg.param3, msg.param4, msg.x, msg.y, msg.z)
        self._command(link, msg, msg.command, p, msg.frame)

    def _command(self, link: Link, msg, command: int, p: tuple, frame: int | None) -> None:
        ep = self.ep
        now = ep.now_s
        faults = ep.command_faults
        if command in faults.ignore_commands:
            faults.ignored += 1
            return  # lost on the way in: neither executed nor acknowledged
        local = self._local.get(command)
        after: Callable[[], None] | None = None
        refused = None
        if command == M.MAV_CMD_DO_SET_MODE and (faults.refuse_modes or faults.ignore_modes):
            custom = ep.autopilot.firmware.custom_mode_of_command(p[1], p[2])
            refused = self._mode_fault(requested_mode(ep.personality, int(custom) & 0xFFFFFFFF))
            if refused == -1:
                return
        if refused is not None:
            result = refused
        elif local is not None:
            result, after = local(link, msg, p)
        else:
            try:
                if frame is None:
                    result = ep.autopilot.command_long(command, *p, now)
                else:
                    result = ep.autopilot.command_int(command, frame, *p, now)
            except Exception as exc:  # noqa: BLE001 - an autopilot bug answers FAILED, never kills the link
                log.warning("autopilot failed on command %s: %r", command, exc)
                result = _FAILED
            if result is None:
                result = _UNSUPPORTED
        if command in faults.drop_acks_for:
            faults.dropped_acks += 1  # executed, but the ACK is lost
        else:
            ep.ack(link, command, int(result), msg)
        if after is not None:
            after()
        ep.drain_statustexts()

    def _set_message_interval(self, link: Link, msg, p):
        ep = self.ep
        msg_id, interval_us = p[0], p[1]
        if not (math.isfinite(msg_id) and math.isfinite(interval_us)):
            return _DENIED, None
        msg_id = int(msg_id)
        if msg_id == HEARTBEAT:
            return (_ACCEPTED if interval_us in (0, 1e6) else _DENIED), None
        if msg_id not in ep.telemetry.builders or msg_id == AUTOPILOT_VERSION:
            return ep.wire.interval_refused_result, None
        if interval_us < 0:
            link.stop_stream(msg_id)
        elif interval_us == 0:
            hz = link.profile.get(msg_id)
            if hz:
                link.set_stream(msg_id, 1.0 / hz, ep.now_s)
            else:
                link.stop_stream(msg_id)
        else:
            link.set_stream(msg_id, max(interval_us * 1e-6, 0.001), ep.now_s)
        ep.reschedule(ep.now_s)
        return _ACCEPTED, None

    def _get_message_interval(self, link: Link, msg, p):
        if not math.isfinite(p[0]):
            return _DENIED, None
        msg_id = int(p[0])
        if msg_id == HEARTBEAT:
            us = 1_000_000
        elif msg_id in link.intervals_s:
            us = int(link.intervals_s[msg_id] * 1e6)
        elif msg_id in self.ep.telemetry.builders:
            us = -1  # available but not streaming
        else:
            us = 0  # not available
        return _ACCEPTED, lambda: self.ep.send(link, M.MAVLink_message_interval_message(msg_id, us))

    def _request_message(self, link: Link, msg, p):
        if not math.isfinite(p[0]):
            return _DENIED, None
        build = self.ep.telemetry.builders.get(int(p[0]))
        if build is None:
            return _UNSUPPORTED, None  # e.g. PROTOCOL_VERSION 300: answer at once [notes §6]
        m = build(self.ep.now_s)
        if m is None:
            return _FAILED, None  # e.g. POSITION_TARGET_* while nothing is flown
        return _ACCEPTED, lambda: self.ep.send(link, m)

    def _request_capabilities(self, link: Link, msg, p):
        if not (p[0] == 1 or not math.isfinite(p[0])):
            return _ACCEPTED, None  # p1 = 0: "don't send"
        m = self.ep.telemetry.autopilot_version(self.ep.now_s)
        return _ACCEPTED, lambda: self.ep.send(link, m)

    def _get_home_position(self, link: Link, msg, p):
        m = self.ep.telemetry.home_position(self.ep.now_s)
        return _ACCEPTED, lambda: self.ep.send(link, m)

    # ------------------------------------------------------------------------------------- SET_MODE
    def on_set_mode(self, link: Link, msg) -> None:
        ep = self.ep
        if msg.target_system not in (0, SYSID):
            return
        faults = ep.command_faults
        refused = self._mode_fault(requested_mode(ep.personality, msg.custom_mode))
        if refused == -1:
            return
        if refused is not None:
            result = refused
        else:
            try:
                result = ep.autopilot.set_mode(msg.base_mode, msg.custom_mode, ep.now_s)
            except Exception as exc:  # noqa: BLE001 - an autopilot bug answers FAILED, never kills the link
                log.warning("autopilot failed on SET_MODE: %r", exc)
                result = _FAILED
            if result is None:
                result = _UNSUPPORTED
        # ArduPilot answers the SET_MODE message with COMMAND_ACK(command=11) [AP:gcs]; PX4 turns it into a
        # vehicle command and acks that as DO_SET_MODE.
        if ep.wire.set_mode_ack_command in faults.drop_acks_for:
            faults.dropped_acks += 1
        else:
            ep.ack(link, ep.wire.set_mode_ack_command, int(result), msg)
        ep.drain_statustexts()

    def _mode_fault(self, mode: str | None) -> int | None:
        """A mode fault for a change to `mode`: None (none), -1 (ignored: no answer), or the refusal's MAV_RESULT
        (PX4 TEMPORARILY_REJECTED, ArduPilot FAILED, each with its STATUSTEXT)."""
        faults = self.ep.command_faults
        if mode is None:
            return None
        if mode.upper() in faults.ignore_modes:
            faults.ignored += 1
            return -1
        if mode.upper() not in faults.refuse_modes:
            return None
        faults.refused += 1
        if self.ep.personality == PX4:
            self.ep.statustext(M.MAV_SEVERITY_CRITICAL, f"Switching to {mode} is currently not possible")
            return M.MAV_RESULT_TEMPORARILY_REJECTED
        self.ep.statustext(M.MAV_SEVERITY_WARNING, f"Mode change to {mode} failed")
        return _FAILED

    # ------------------------------------------------------------------------------------ setpoints
    def _setpoint_invalid(self, name: str, values: tuple) -> bool:
        bad = any(not math.isfinite(v) or abs(v) > _SETPOINT_ABS_LIMIT for v in values)
        if bad:
            now = self.ep.now_s
            last = self._invalid_texts.get(name)
            if last is None or now - last >= _INVALID_TEXT_EVERY_S:
                self._invalid_texts[name] = now
                self.ep.statustext(M.MAV_SEVERITY_WARNING, f"{name} invalid")
        return bad

    def _fly_setpoint(self, name: str, checked: tuple[float, ...], fly: Callable[..., object], *args: object) -> None:
        """Refuse `name` if a `checked` value is invalid, else give the autopilot's `fly` the `args` and the time;
        then send the STATUSTEXTs it queued."""
        if self._setpoint_invalid(name, checked):
            return
        try:
            fly(*args, self.ep.now_s)
        except Exception as exc:  # noqa: BLE001 - an autopilot bug drops the setpoint, never kills the link
            log.warning("autopilot failed on %s: %r", name, exc)
        self.ep.drain_statustexts()

    @staticmethod
    def _used(mask: int, values: tuple[float, ...], bits: tuple[int, ...]) -> tuple[float, ...]:
        return tuple(v for v, b in zip(values, bits) if not mask & b)

    def on_position_target_local_ned(self, link: Link, m) -> None:
        ep = self.ep
        if not for_us(m.target_system, m.target_component):
            return
        x, y, z = m.x, m.y, m.z
        if m.coordinate_frame == M.MAV_FRAME_LOCAL_NED:  # absolute local position: into the sim's frame
            ox, oy, oz = ep.local_offset_ned_m
            x, y, z = x - ox, y - oy, z - oz
        vals = (x, y, z, m.vx, m.vy, m.vz, m.afx, m.afy, m.afz, m.yaw, m.yaw_rate)
        used = self._used(m.type_mask, vals, _POS_BITS)
        fly = ep.autopilot.position_target_local_ned
        self._fly_setpoint("SET_POSITION_TARGET_LOCAL_NED", used, fly, m.type_mask, m.coordinate_frame, *vals)

    def on_position_target_global_int(self, link: Link, m) -> None:
        ep = self.ep
        if not for_us(m.target_system, m.target_component):
            return
        vals = (m.lat_int, m.lon_int, m.alt, m.vx, m.vy, m.vz, m.afx, m.afy, m.afz, m.yaw, m.yaw_rate)
        bad_latlon = not m.type_mask & 3 and (abs(m.lat_int) > 900_000_000 or abs(m.lon_int) > 1_800_000_000)
        floats = self._used(m.type_mask, vals[2:], _POS_BITS[2:])
        if bad_latlon:
            floats = (*floats, math.nan)  # reported as invalid like a NaN
        fly = ep.autopilot.position_target_global_int
        self._fly_setpoint("SET_POSITION_TARGET_GLOBAL_INT", floats, fly, m.type_mask, m.coordinate_frame, *vals)

    # ------------------------------------------------------------------------------ legacy streams
    def on_request_data_stream(self, link: Link, msg) -> None:
        ep = self.ep
        if not for_us(msg.target_system, msg.target_component):
            return
        if not ep.wire.legacy_stream_requests:
            return  # PX4 ignores the legacy request
        stream = msg.req_stream_id
        groups = list(AP_STREAM_GROUPS) if stream == M.MAV_DATA_STREAM_ALL else [stream]
        rate = msg.req_message_rate
        for g in groups:
            for msg_id in AP_STREAM_GROUPS.get(g, ()):
                if msg.start_stop and rate > 0:
                    link.set_stream(msg_id, 1.0 / min(rate, 50), ep.now_s)
                else:
                    link.stop_stream(msg_id)
        ep.reschedule(ep.now_s)
