"""The mock autopilot's MAVLink face: decode what ground stations send, answer like PX4/ArduPilot, stream telemetry.

Owns: the pymavlink (ardupilotmega dialect, MAVLink 2) codec per link, routing of commands and setpoints into
`sitl_mock.autopilot.Autopilot`, COMMAND_ACKs, the parameter and (empty) mission micro-services, TIMESYNC, and
per-link telemetry scheduling (PX4 default stream profiles, ArduPilot's "nothing until asked" with
REQUEST_DATA_STREAM groups and SET_MESSAGE_INTERVAL). Must not: model physics or mode logic (sim/autopilot do),
read a clock (every entry point takes `now_s`, the vehicle's seconds since boot), or block.

Facts follow /work/shared/research/mavlink-notes.md §1-10; section numbers are cited where a choice is made.
"""
from __future__ import annotations

import logging
import math
import struct
from collections import deque
from collections.abc import Callable
from dataclasses import dataclass, field

from pymavlink.dialects.v20 import ardupilotmega as mavlink

from sitl_mock.transports import Transport

log = logging.getLogger(__name__)

SYSID = 1
COMPID = mavlink.MAV_COMP_ID_AUTOPILOT1

PX4 = "px4"
ARDUPILOT = "ardupilot"

M = mavlink
_ACCEPTED = M.MAV_RESULT_ACCEPTED
_UNSUPPORTED = M.MAV_RESULT_UNSUPPORTED
_DENIED = M.MAV_RESULT_DENIED
_FAILED = M.MAV_RESULT_FAILED
_TEMP_REJECTED = M.MAV_RESULT_TEMPORARILY_REJECTED

# Message ids we can produce on a schedule.
HEARTBEAT = M.MAVLINK_MSG_ID_HEARTBEAT
SYS_STATUS = M.MAVLINK_MSG_ID_SYS_STATUS
SYSTEM_TIME = M.MAVLINK_MSG_ID_SYSTEM_TIME
GPS_RAW_INT = M.MAVLINK_MSG_ID_GPS_RAW_INT
ATTITUDE = M.MAVLINK_MSG_ID_ATTITUDE
ATTITUDE_QUATERNION = M.MAVLINK_MSG_ID_ATTITUDE_QUATERNION
LOCAL_POSITION_NED = M.MAVLINK_MSG_ID_LOCAL_POSITION_NED
GLOBAL_POSITION_INT = M.MAVLINK_MSG_ID_GLOBAL_POSITION_INT
VFR_HUD = M.MAVLINK_MSG_ID_VFR_HUD
POSITION_TARGET_LOCAL_NED = M.MAVLINK_MSG_ID_POSITION_TARGET_LOCAL_NED
POSITION_TARGET_GLOBAL_INT = M.MAVLINK_MSG_ID_POSITION_TARGET_GLOBAL_INT
BATTERY_STATUS = M.MAVLINK_MSG_ID_BATTERY_STATUS
EKF_STATUS_REPORT = M.MAVLINK_MSG_ID_EKF_STATUS_REPORT
ESTIMATOR_STATUS = M.MAVLINK_MSG_ID_ESTIMATOR_STATUS
HOME_POSITION = M.MAVLINK_MSG_ID_HOME_POSITION
EXTENDED_SYS_STATE = M.MAVLINK_MSG_ID_EXTENDED_SYS_STATE
AUTOPILOT_VERSION = M.MAVLINK_MSG_ID_AUTOPILOT_VERSION
MISSION_CURRENT = M.MAVLINK_MSG_ID_MISSION_CURRENT

# PX4 stream profiles, Hz [notes §5, PX4:main configure_streams_to_default]. ONBOARD is used on the API link
# (udp 14540 and anything not named as the GCS port); NORMAL + SITL's 50 Hz overrides on port 14550.
PX4_ONBOARD_HZ: dict[int, float] = {
    SYS_STATUS: 5.0, SYSTEM_TIME: 1.0, GPS_RAW_INT: 10.0, ATTITUDE: 50.0, ATTITUDE_QUATERNION: 50.0,
    LOCAL_POSITION_NED: 30.0, GLOBAL_POSITION_INT: 50.0, VFR_HUD: 10.0, POSITION_TARGET_LOCAL_NED: 10.0,
    BATTERY_STATUS: 0.5, ESTIMATOR_STATUS: 1.0, HOME_POSITION: 0.5, EXTENDED_SYS_STATE: 5.0,
}
PX4_NORMAL_SITL_HZ: dict[int, float] = {
    SYS_STATUS: 1.0, GPS_RAW_INT: 5.0, ATTITUDE: 50.0, ATTITUDE_QUATERNION: 50.0, LOCAL_POSITION_NED: 50.0,
    GLOBAL_POSITION_INT: 50.0, VFR_HUD: 4.0, POSITION_TARGET_LOCAL_NED: 50.0, BATTERY_STATUS: 0.5,
    ESTIMATOR_STATUS: 0.5, HOME_POSITION: 0.5, EXTENDED_SYS_STATE: 1.0,
}
PX4_GCS_PORT = 14550

# ArduPilot legacy stream groups (REQUEST_DATA_STREAM.req_stream_id) restricted to what we produce [notes §3].
AP_STREAM_GROUPS: dict[int, tuple[int, ...]] = {
    M.MAV_DATA_STREAM_RAW_SENSORS: (),
    M.MAV_DATA_STREAM_EXTENDED_STATUS: (SYS_STATUS, GPS_RAW_INT, MISSION_CURRENT, POSITION_TARGET_GLOBAL_INT),
    M.MAV_DATA_STREAM_RC_CHANNELS: (),
    M.MAV_DATA_STREAM_POSITION: (GLOBAL_POSITION_INT, LOCAL_POSITION_NED),
    M.MAV_DATA_STREAM_EXTRA1: (ATTITUDE,),
    M.MAV_DATA_STREAM_EXTRA2: (VFR_HUD,),
    M.MAV_DATA_STREAM_EXTRA3: (SYSTEM_TIME, BATTERY_STATUS, EKF_STATUS_REPORT),
}

# AUTOPILOT_VERSION [notes §6]: PX4's 58607; ArduPilot's GCS_MAVLINK::capabilities() set for a Copter.
PX4_CAPABILITIES = 58607
AP_CAPABILITIES = (M.MAV_PROTOCOL_CAPABILITY_MAVLINK2 | M.MAV_PROTOCOL_CAPABILITY_SET_ATTITUDE_TARGET
                   | M.MAV_PROTOCOL_CAPABILITY_SET_POSITION_TARGET_LOCAL_NED
                   | M.MAV_PROTOCOL_CAPABILITY_SET_POSITION_TARGET_GLOBAL_INT
                   | M.MAV_PROTOCOL_CAPABILITY_MISSION_INT | M.MAV_PROTOCOL_CAPABILITY_COMMAND_INT
                   | M.MAV_PROTOCOL_CAPABILITY_MISSION_FLOAT | M.MAV_PROTOCOL_CAPABILITY_FTP
                   | M.MAV_PROTOCOL_CAPABILITY_FLIGHT_TERMINATION
                   | M.MAV_PROTOCOL_CAPABILITY_COMPASS_CALIBRATION
                   | M.MAV_PROTOCOL_CAPABILITY_MISSION_FENCE | M.MAV_PROTOCOL_CAPABILITY_MISSION_RALLY)


def sw_version(major: int, minor: int, patch: int, kind: int = M.FIRMWARE_VERSION_TYPE_OFFICIAL) -> int:
    """flight_sw_version encoding: major<<24 | minor<<16 | patch<<8 | type (255 = official)."""
    return (major << 24) | (minor << 16) | (patch << 8) | kind


PX4_SW_VERSION = sw_version(1, 15, 4)
AP_SW_VERSION = sw_version(4, 6, 2)

PARAM_LIST_RATE_HZ = 1000.0         # PARAM_VALUE pacing for PARAM_REQUEST_LIST, vehicle seconds
STATUSTEXT_LEN = 50
# Setpoint values beyond this are treated as garbage (no real mission goes 1000 km or 1000 m/s).
_SETPOINT_ABS_LIMIT = 1.0e6


def param_to_wire(personality: str, value: float, ptype: int) -> float:
    """PARAM_VALUE.param_value: PX4 stuffs INT32 bits into the float (byte-wise), ArduPilot C-casts [notes §7]."""
    if personality == PX4 and ptype in (M.MAV_PARAM_TYPE_INT32, M.MAV_PARAM_TYPE_UINT32,
                                        M.MAV_PARAM_TYPE_INT16, M.MAV_PARAM_TYPE_INT8,
                                        M.MAV_PARAM_TYPE_UINT8, M.MAV_PARAM_TYPE_UINT16):
        return struct.unpack("<f", struct.pack("<i", int(value)))[0]
    return float(value)


def param_from_wire(personality: str, wire: float, ptype: int) -> float:
    """Inverse of `param_to_wire` for PARAM_SET (ArduPilot ignores the sent type and C-casts)."""
    if personality == PX4 and ptype in (M.MAV_PARAM_TYPE_INT32, M.MAV_PARAM_TYPE_UINT32,
                                        M.MAV_PARAM_TYPE_INT16, M.MAV_PARAM_TYPE_INT8,
                                        M.MAV_PARAM_TYPE_UINT8, M.MAV_PARAM_TYPE_UINT16):
        return float(struct.unpack("<i", struct.pack("<f", wire))[0])
    return float(wire)


@dataclass
class Link:
    """One transport and its MAVLink state: encoder (own seq), a parser per byte stream, stream schedule."""

    transport: Transport
    mav: mavlink.MAVLink
    profile: dict[int, float]                    # default rates, Hz (empty for ArduPilot)
    intervals_s: dict[int, float] = field(default_factory=dict)
    next_due_s: dict[int, float] = field(default_factory=dict)
    parsers: dict[object, mavlink.MAVLink] = field(default_factory=dict)
    heard_peer: bool = False
    streaming: bool = False                      # PX4: started (on heartbeat, or at once on UDP)
    silent_until_heartbeat: bool = False         # PX4 on serial stays quiet until it hears one [notes §10]
    param_queue: deque = field(default_factory=deque)
    param_next_s: float = 0.0
    next_heartbeat_s: float = 0.0
    frames_in: int = 0
    bad_frames: int = 0

    def parser(self, source: object) -> mavlink.MAVLink:
        p = self.parsers.get(source)
        if p is None:
            p = mavlink.MAVLink(None, srcSystem=SYSID, srcComponent=COMPID)
            p.robust_parsing = True
            self.parsers[source] = p
        return p


class MavlinkEndpoint:
    """Speaks MAVLink 2 for one vehicle over any number of transports.

    Call `receive` from the transports (wired by `attach`), and `service(now_s)` after every physics step:
    it sends heartbeats, due telemetry, paced parameter lists and queued STATUSTEXTs. `now_s` is the vehicle
    clock (seconds since boot, = `sim.t_s`); `time_boot_ms` is derived from it.
    """

    def __init__(self, personality: str, sim, autopilot, params, *, unix_epoch_s: float = 1.7e9,
                 uid: int = 1, local_offset_ned_m: tuple[float, float, float] = (0.0, 0.0, 0.0)) -> None:
        if personality not in (PX4, ARDUPILOT):
            raise ValueError(f"personality must be px4 or ardupilot, got {personality!r}")
        off = tuple(float(v) for v in local_offset_ned_m)
        if len(off) != 3 or not all(math.isfinite(v) for v in off):
            raise ValueError(f"local_offset_ned_m must be a finite NED 3-vector, got {local_offset_ned_m!r}")
        # Where the vehicle sits in its own local frame relative to the simulation's origin: the real local
        # frame is the EKF origin (ArduPilot: first GPS fix, never moved; PX4: baro-drifting z), so a vehicle
        # carried after power-on reports LOCAL_POSITION_NED metres from 0 on the ground. Applied here, at the
        # MAVLink boundary only: local positions out (+offset), LOCAL_NED position targets in (-offset).
        self.local_offset_ned_m = off
        self.personality = personality
        self.sim = sim
        self.autopilot = autopilot
        self.params = params
        self.links: list[Link] = []
        self.unix_epoch_s = unix_epoch_s          # SYSTEM_TIME's unix time at boot (fixed: deterministic)
        self.uid = uid & 0xFFFFFFFFFFFFFFFF
        self.now_s = 0.0
        self._next_any_s = 0.0                   # earliest due time over all links (fast path in service)
        self.statustexts_sent: list[tuple[int, str]] = []
        self._statustext_id = 0
        self._warned: dict[str, float] = {}
        self._telemetry: dict[int, Callable[[float], object | None]] = {
            HEARTBEAT: self._msg_heartbeat,
            SYS_STATUS: self._msg_sys_status,
            SYSTEM_TIME: self._msg_system_time,
            GPS_RAW_INT: self._msg_gps_raw_int,
            ATTITUDE: self._msg_attitude,
            ATTITUDE_QUATERNION: self._msg_attitude_quaternion,
            LOCAL_POSITION_NED: self._msg_local_position_ned,
            GLOBAL_POSITION_INT: self._msg_global_position_int,
            VFR_HUD: self._msg_vfr_hud,
            POSITION_TARGET_LOCAL_NED: self._msg_position_target_local_ned,
            POSITION_TARGET_GLOBAL_INT: self._msg_position_target_global_int,
            BATTERY_STATUS: self._msg_battery_status,
            HOME_POSITION: self._msg_home_position,
            EXTENDED_SYS_STATE: self._msg_extended_sys_state,
            AUTOPILOT_VERSION: self._msg_autopilot_version,
            MISSION_CURRENT: self._msg_mission_current,
        }
        if personality == PX4:
            self._telemetry[ESTIMATOR_STATUS] = self._msg_estimator_status
        else:
            self._telemetry[EKF_STATUS_REPORT] = self._msg_ekf_status_report
        self._cache: dict[int, tuple[float, object | None]] = {}
        self._kin_cache: tuple[float, _Kinematics] | None = None
        self._last_home: tuple = ()               # () = not looked at yet
        self._handlers: dict[str, Callable[[Link, object, object], None]] = {
            "HEARTBEAT": self._on_heartbeat,
            "COMMAND_LONG": self._on_command_long,
            "COMMAND_INT": self._on_command_int,
            "SET_MODE": self._on_set_mode,
            "SET_POSITION_TARGET_LOCAL_NED": self._on_sptln,
            "SET_POSITION_TARGET_GLOBAL_INT": self._on_sptgi,
            "REQUEST_DATA_STREAM": self._on_request_data_stream,
            "TIMESYNC": self._on_timesync,
            "PARAM_REQUEST_LIST": self._on_param_request_list,
            "PARAM_REQUEST_READ": self._on_param_request_read,
            "PARAM_SET": self._on_param_set,
            "MISSION_REQUEST_LIST": self._on_mission_request_list,
            "MISSION_CLEAR_ALL": self._on_mission_clear_all,
            "MISSION_COUNT": self._on_mission_count,
            "PING": self._on_ping,
        }

    # ------------------------------------------------------------------ links
    def attach(self, transport: Transport) -> Link:
        """Add a transport; PX4 profile chosen per link (NORMAL+SITL on port 14550, ONBOARD otherwise)."""
        mav = mavlink.MAVLink(None, srcSystem=SYSID, srcComponent=COMPID)
        profile: dict[int, float] = {}
        if self.personality == PX4:
            spec = getattr(transport, "spec", None)
            port = getattr(spec, "port", 0)
            profile = dict(PX4_NORMAL_SITL_HZ if port == PX4_GCS_PORT else PX4_ONBOARD_HZ)
        link = Link(transport=transport, mav=mav, profile=profile)
        if self.personality == PX4:
            link.silent_until_heartbeat = transport.kind == "serial"
            # PX4 SITL streams at once on UDP; on TCP/serial it starts when it hears a heartbeat.
            if transport.datagram:
                self._start_px4_streams(link, self.now_s)
        link.next_heartbeat_s = self.now_s
        transport.set_receiver(lambda data, source, _l=link: self.receive(_l, data, source))
        if hasattr(transport, "on_client_gone"):
            transport.on_client_gone = lambda source, _l=link: _l.parsers.pop(source, None)
        self.links.append(link)
        self._next_any_s = self.now_s
        return link

    def _start_px4_streams(self, link: Link, now_s: float) -> None:
        if link.streaming:
            return
        link.streaming = True
        for msg_id, hz in link.profile.items():
            if msg_id not in link.intervals_s:
                link.intervals_s[msg_id] = 1.0 / hz
                link.next_due_s[msg_id] = now_s
        self._next_any_s = min(self._next_any_s, now_s)

    # ------------------------------------------------------------------ output
    def _send(self, link: Link, msg) -> None:
        if link.silent_until_heartbeat and not link.heard_peer:
            return
        try:
            data = msg.pack(link.mav)
        except Exception as exc:                 # a value out of range for its field must not kill the link
            self._warn_once(f"pack:{msg.get_type()}", f"cannot pack {msg.get_type()}: {exc}")
            return
        # Advance the per-link sequence number as pymavlink's `MAVLink.send` does (pack() alone does not), so
        # the receiver's loss estimate from gaps in `seq` means something.
        mav = link.mav
        mav.seq = (mav.seq + 1) % 256
        mav.total_packets_sent += 1
        mav.total_bytes_sent += len(data)
        link.transport.send(data)

    def broadcast(self, msg) -> None:
        for link in self.links:
            self._send(link, msg)

    def statustext(self, severity: int, text: str) -> None:
        """Send a STATUSTEXT on every link; long texts are chunked (id + chunk_seq) like MAVLink 2 asks."""
        self.statustexts_sent.append((severity, text))
        raw = text.encode("utf-8", "replace")
        if len(raw) <= STATUSTEXT_LEN:
            self.broadcast(M.MAVLink_statustext_message(severity, raw, 0, 0))
            return
        self._statustext_id = self._statustext_id % 65535 + 1
        chunks = [raw[i:i + STATUSTEXT_LEN] for i in range(0, len(raw), STATUSTEXT_LEN)]
        for seq, chunk in enumerate(chunks):
            self.broadcast(M.MAVLink_statustext_message(severity, chunk, self._statustext_id, seq))
        if len(chunks[-1]) == STATUSTEXT_LEN:   # a full last chunk needs an empty terminator
            self.broadcast(M.MAVLink_statustext_message(severity, b"", self._statustext_id, len(chunks)))

    def _warn_once(self, key: str, text: str, every_s: float = 5.0) -> None:
        last = self._warned.get(key)
        if last is None or self.now_s - last >= every_s:
            self._warned[key] = self.now_s
            log.debug(text)

    def _ack(self, link: Link, command: int, result: int, msg, progress: int = 0) -> None:
        src = msg.get_srcSystem(), msg.get_srcComponent()
        self._send(link, M.MAVLink_command_ack_message(command, result, progress, 0, src[0], src[1]))

    # ------------------------------------------------------------------ input
    def receive(self, link: Link, data: bytes, source: object) -> None:
        """Bytes from a transport: parse (robustly), dispatch each message. Never raises."""
        parser = link.parser(source)
        try:
            msgs = parser.parse_buffer(data) or []
        except Exception:                         # pymavlink raises on some malformed input despite robust mode
            link.bad_frames += 1
            parser.buf = bytearray()
            parser.buf_index = 0
            msgs = []
        for msg in msgs:
            self.handle(link, msg)

    def handle(self, link: Link, msg) -> None:
        mtype = msg.get_type()
        if mtype == "BAD_DATA":
            link.bad_frames += 1
            return
        if msg.get_srcSystem() == SYSID and msg.get_srcComponent() == COMPID:
            return                                # our own echo (e.g. a GCS forwarding everything)
        link.frames_in += 1
        handler = self._handlers.get(mtype)
        if handler is None:
            return                                # unknown/unused messages are ignored, as autopilots do
        try:
            handler(link, msg, None)
        except Exception as exc:                  # bad input must never crash or stall the endpoint
            log.warning("error handling %s: %r", mtype, exc)
            self._warn_once(f"handler:{mtype}", f"{mtype}: {exc!r}")

    @staticmethod
    def _for_us(target_system: int, target_component: int | None = None) -> bool:
        if target_system not in (0, SYSID):
            return False
        return target_component is None or target_component in (0, COMPID)

    def _on_heartbeat(self, link: Link, msg, _) -> None:
        link.heard_peer = True
        if self.personality == PX4:
            self._start_px4_streams(link, self.now_s)
        if msg.type == M.MAV_TYPE_GCS or msg.autopilot == M.MAV_AUTOPILOT_INVALID:
            self.autopilot.gcs_heartbeat(msg.get_srcSystem(), self.now_s)

    def _on_ping(self, link: Link, msg, _) -> None:
        if msg.target_system == 0 and msg.target_component == 0:   # a request (not a reply to someone)
            self._send(link, M.MAVLink_ping_message(msg.time_usec, msg.seq, msg.get_srcSystem(),
                                                    msg.get_srcComponent()))

    # --- commands
    def _on_command_long(self, link: Link, msg, _) -> None:
        if not self._for_us(msg.target_system, msg.target_component):
            return
        p = (msg.param1, msg.param2, msg.param3, msg.param4, msg.param5, msg.param6, msg.param7)
        self._command(link, msg, msg.command, p, None)

    def _on_command_int(self, link: Link, msg, _) -> None:
        if not self._for_us(msg.target_system, msg.target_component):
            return
        p = (msg.param1, msg.param2, msg.param3, msg.param4, msg.x, msg.y, msg.z)
        self._command(link, msg, msg.command, p, msg.frame)

    def _command(self, link: Link, msg, command: int, p: tuple, frame: int | None) -> None:
        now = self.now_s
        local = {
            M.MAV_CMD_SET_MESSAGE_INTERVAL: self._cmd_set_message_interval,
            M.MAV_CMD_GET_MESSAGE_INTERVAL: self._cmd_get_message_interval,
            M.MAV_CMD_REQUEST_MESSAGE: self._cmd_request_message,
            M.MAV_CMD_REQUEST_AUTOPILOT_CAPABILITIES: self._cmd_request_capabilities,
            M.MAV_CMD_GET_HOME_POSITION: self._cmd_get_home_position,
        }.get(command)
        after: Callable[[], None] | None = None
        if local is not None:
            result, after = local(link, msg, p)
        else:
            try:
                if frame is None:
                    result = self.autopilot.command_long(command, *p, now)
                else:
                    result = self.autopilot.command_int(command, frame, *p, now)
            except Exception as exc:
                log.warning("autopilot failed on command %s: %r", command, exc)
                result = _FAILED
            if result is None:
                result = _UNSUPPORTED
        self._ack(link, command, int(result), msg)
        if after is not None:
            after()
        self._drain_statustexts()

    def _cmd_set_message_interval(self, link: Link, msg, p):
        msg_id, interval_us = p[0], p[1]
        if not (math.isfinite(msg_id) and math.isfinite(interval_us)):
            return _DENIED, None
        msg_id = int(msg_id)
        if msg_id == HEARTBEAT:
            return (_ACCEPTED if interval_us in (0, 1e6) else _DENIED), None
        if msg_id not in self._telemetry or msg_id == AUTOPILOT_VERSION:
            return (_DENIED if self.personality == PX4 else _FAILED), None
        if interval_us < 0:
            link.intervals_s.pop(msg_id, None)
            link.next_due_s.pop(msg_id, None)
        elif interval_us == 0:
            hz = link.profile.get(msg_id)
            if hz:
                link.intervals_s[msg_id] = 1.0 / hz
                link.next_due_s[msg_id] = self.now_s
            else:
                link.intervals_s.pop(msg_id, None)
                link.next_due_s.pop(msg_id, None)
        else:
            interval_s = max(interval_us * 1e-6, 0.001)
            link.intervals_s[msg_id] = interval_s
            link.next_due_s[msg_id] = self.now_s
        self._next_any_s = min(self._next_any_s, self.now_s)
        return _ACCEPTED, None

    def _cmd_get_message_interval(self, link: Link, msg, p):
        if not math.isfinite(p[0]):
            return _DENIED, None
        msg_id = int(p[0])
        if msg_id == HEARTBEAT:
            us = 1_000_000
        elif msg_id in link.intervals_s:
            us = int(link.intervals_s[msg_id] * 1e6)
        elif msg_id in self._telemetry:
            us = -1                                   # available but not streaming
        else:
            us = 0                                    # not available
        return _ACCEPTED, lambda: self._send(link, M.MAVLink_message_interval_message(msg_id, us))

    def _cmd_request_message(self, link: Link, msg, p):
        if not math.isfinite(p[0]):
            return _DENIED, None
        msg_id = int(p[0])
        build = self._telemetry.get(msg_id)
        if build is None:
            return _UNSUPPORTED, None                 # e.g. PROTOCOL_VERSION 300: answer at once [notes §6]
        m = build(self.now_s)
        if m is None:
            return _FAILED, None                      # e.g. HOME_POSITION before home is set
        return _ACCEPTED, lambda: self._send(link, m)

    def _cmd_request_capabilities(self, link: Link, msg, p):
        if not (p[0] == 1 or not math.isfinite(p[0])):
            return _ACCEPTED, None                    # p1 = 0: "don't send"
        m = self._msg_autopilot_version(self.now_s)
        return _ACCEPTED, lambda: self._send(link, m)

    def _cmd_get_home_position(self, link: Link, msg, p):
        m = self._msg_home_position(self.now_s)
        if m is None:
            return _FAILED, None
        return _ACCEPTED, lambda: self._send(link, m)

    def _on_set_mode(self, link: Link, msg, _) -> None:
        if msg.target_system not in (0, SYSID):
            return
        try:
            result = self.autopilot.set_mode(msg.base_mode, msg.custom_mode, self.now_s)
        except Exception as exc:
            log.warning("autopilot failed on SET_MODE: %r", exc)
            result = _FAILED
        if result is None:
            result = _UNSUPPORTED
        # ArduPilot answers the SET_MODE message with COMMAND_ACK(command=11) [AP:gcs]; PX4 turns it into a
        # vehicle command and acks that as DO_SET_MODE.
        command = M.MAVLINK_MSG_ID_SET_MODE if self.personality == ARDUPILOT else M.MAV_CMD_DO_SET_MODE
        self._ack(link, command, int(result), msg)
        self._drain_statustexts()

    # --- setpoints
    def _setpoint_invalid(self, name: str, values: tuple) -> bool:
        bad = any(not math.isfinite(v) or abs(v) > _SETPOINT_ABS_LIMIT for v in values)
        if bad:
            key = f"invalid:{name}"
            last = self._warned.get(key)
            if last is None or self.now_s - last >= 1.0:
                self._warned[key] = self.now_s
                self.statustext(M.MAV_SEVERITY_WARNING, f"{name} invalid")
        return bad

    @staticmethod
    def _used(mask: int, values: tuple[float, ...], bits: tuple[int, ...]) -> tuple[float, ...]:
        return tuple(v for v, b in zip(values, bits) if not mask & b)

    _POS_BITS = (1, 2, 4, 8, 16, 32, 64, 128, 256, 1024, 2048)

    def _on_sptln(self, link: Link, m, _) -> None:
        if not self._for_us(m.target_system, m.target_component):
            return
        x, y, z = m.x, m.y, m.z
        if m.coordinate_frame == M.MAV_FRAME_LOCAL_NED:       # absolute local position: into the sim's frame
            ox, oy, oz = self.local_offset_ned_m
            x, y, z = x - ox, y - oy, z - oz
        vals = (x, y, z, m.vx, m.vy, m.vz, m.afx, m.afy, m.afz, m.yaw, m.yaw_rate)
        if self._setpoint_invalid("SET_POSITION_TARGET_LOCAL_NED",
                                  self._used(m.type_mask, vals, self._POS_BITS)):
            return
        try:
            self.autopilot.position_target_local_ned(m.type_mask, m.coordinate_frame, *vals, self.now_s)
        except Exception as exc:
            log.warning("autopilot failed on SET_POSITION_TARGET_LOCAL_NED: %r", exc)
        self._drain_statustexts()

    def _on_sptgi(self, link: Link, m, _) -> None:
        if not self._for_us(m.target_system, m.target_component):
            return
        vals = (m.lat_int, m.lon_int, m.alt, m.vx, m.vy, m.vz, m.afx, m.afy, m.afz, m.yaw, m.yaw_rate)
        bad_latlon = not m.type_mask & 3 and (abs(m.lat_int) > 900_000_000 or abs(m.lon_int) > 1_800_000_000)
        floats = self._used(m.type_mask, vals[2:], self._POS_BITS[2:])
        if bad_latlon:
            floats = floats + (math.nan,)             # reported as invalid like a NaN
        if self._setpoint_invalid("SET_POSITION_TARGET_GLOBAL_INT", floats):
            return
        try:
            self.autopilot.position_target_global_int(m.type_mask, m.coordinate_frame, *vals, self.now_s)
        except Exception as exc:
            log.warning("autopilot failed on SET_POSITION_TARGET_GLOBAL_INT: %r", exc)
        self._drain_statustexts()

    # --- streams
    def _on_request_data_stream(self, link: Link, msg, _) -> None:
        if not self._for_us(msg.target_system, msg.target_component):
            return
        if self.personality == PX4:
            return                                # PX4 ignores the legacy request
        stream = msg.req_stream_id
        groups = list(AP_STREAM_GROUPS) if stream == M.MAV_DATA_STREAM_ALL else [stream]
        rate = msg.req_message_rate
        for g in groups:
            for msg_id in AP_STREAM_GROUPS.get(g, ()):
                if msg.start_stop and rate > 0:
                    link.intervals_s[msg_id] = 1.0 / min(rate, 50)
                    link.next_due_s[msg_id] = self.now_s
                else:
                    link.intervals_s.pop(msg_id, None)
                    link.next_due_s.pop(msg_id, None)
        self._next_any_s = min(self._next_any_s, self.now_s)

    def _on_timesync(self, link: Link, msg, _) -> None:
        if msg.tc1 == 0:                          # a request: tc1 = our ns clock, ts1 mirrored [notes §6]
            self._send(link, M.MAVLink_timesync_message(int(self.now_s * 1e9) + 1, msg.ts1))

    # --- parameters
    def _param_msg(self, index: int):
        name = self.params.name_at(index)
        ptype = self.params.type_of(name)
        wire = param_to_wire(self.personality, self.params.get(name), ptype)
        return M.MAVLink_param_value_message(name.encode("ascii")[:16], wire, ptype, self.params.count, index)

    def _param_count(self) -> int:
        return int(self.params.count)

    def _on_param_request_list(self, link: Link, msg, _) -> None:
        if not self._for_us(msg.target_system, msg.target_component):
            return
        link.param_queue = deque(range(self._param_count()))
        link.param_next_s = self.now_s
        self._next_any_s = min(self._next_any_s, self.now_s)

    @staticmethod
    def _param_name(raw) -> str:
        if isinstance(raw, bytes):
            raw = raw.decode("ascii", "replace")
        return str(raw).split("\x00", 1)[0]

    def _index_of(self, name: str) -> int | None:
        try:
            return int(self.params.index_of(name))
        except (KeyError, ValueError):
            return None

    def _on_param_request_read(self, link: Link, msg, _) -> None:
        if not self._for_us(msg.target_system, msg.target_component):
            return
        if msg.param_index >= 0:
            idx = msg.param_index if msg.param_index < self._param_count() else None
        else:
            idx = self._index_of(self._param_name(msg.param_id))
        if idx is None:
            self._warn_once("param_read", f"unknown parameter {msg.param_id!r} / {msg.param_index}")
            return
        self._send(link, self._param_msg(idx))

    def _on_param_set(self, link: Link, msg, _) -> None:
        if not self._for_us(msg.target_system, msg.target_component):
            return
        name = self._param_name(msg.param_id)
        idx = self._index_of(name)
        if idx is None:
            if self.personality == PX4:
                self.statustext(M.MAV_SEVERITY_ERROR, f"[mavlink] unknown param: {name[:32]}")
            return
        ptype = self.params.type_of(name)
        sent_type = msg.param_type if self.personality == PX4 else ptype
        value = param_from_wire(self.personality, msg.param_value, sent_type)
        if math.isfinite(value):
            try:
                self.params.set(name, value)
            except (ValueError, TypeError) as exc:
                self._warn_once("param_set", f"PARAM_SET {name}: {exc}")
        self.broadcast(self._param_msg(idx))       # the resulting value, even if the write failed [notes §7]

    # --- missions (always empty)
    def _on_mission_request_list(self, link: Link, msg, _) -> None:
        if not self._for_us(msg.target_system, msg.target_component):
            return
        self._send(link, M.MAVLink_mission_count_message(msg.get_srcSystem(), msg.get_srcComponent(), 0,
                                                        msg.mission_type))

    def _on_mission_clear_all(self, link: Link, msg, _) -> None:
        if not self._for_us(msg.target_system, msg.target_component):
            return
        self._send(link, M.MAVLink_mission_ack_message(msg.get_srcSystem(), msg.get_srcComponent(),
                                                      M.MAV_MISSION_ACCEPTED, msg.mission_type))

    def _on_mission_count(self, link: Link, msg, _) -> None:
        if not self._for_us(msg.target_system, msg.target_component):
            return
        result = M.MAV_MISSION_ACCEPTED if msg.count == 0 else M.MAV_MISSION_UNSUPPORTED
        self._send(link, M.MAVLink_mission_ack_message(msg.get_srcSystem(), msg.get_srcComponent(), result,
                                                      msg.mission_type))

    # ------------------------------------------------------------------ schedule
    def service(self, now_s: float) -> None:
        """Send whatever is due at vehicle time `now_s` (cheap when nothing is)."""
        self.now_s = now_s
        self._drain_statustexts()
        if now_s < self._next_any_s:
            return
        self._cache.clear()
        next_any = math.inf
        beat = any(now_s >= link.next_heartbeat_s for link in self.links)
        if beat and self.personality == ARDUPILOT:
            self._home_on_change(now_s)
        for link in self.links:
            if now_s >= link.next_heartbeat_s:
                self._send(link, self._msg_heartbeat(now_s))
                link.next_heartbeat_s += 1.0
                if link.next_heartbeat_s <= now_s:
                    link.next_heartbeat_s = now_s + 1.0
            next_any = min(next_any, link.next_heartbeat_s)
            for msg_id, due in list(link.next_due_s.items()):
                if now_s >= due:
                    m = self._build_cached(msg_id, now_s)
                    if m is not None:
                        self._send(link, m)
                    interval = link.intervals_s[msg_id]
                    due += interval
                    if due <= now_s:               # fell behind (coarse steps): don't burst, re-phase
                        due = now_s + interval
                    link.next_due_s[msg_id] = due
                next_any = min(next_any, link.next_due_s[msg_id])
            if link.param_queue:
                # paced: PARAM_LIST_RATE_HZ per vehicle second, at least one per service call
                budget = max(1, int((now_s - link.param_next_s) * PARAM_LIST_RATE_HZ) + 1)
                for _ in range(min(budget, len(link.param_queue))):
                    self._send(link, self._param_msg(link.param_queue.popleft()))
                link.param_next_s = now_s + 1.0 / PARAM_LIST_RATE_HZ
                if link.param_queue:
                    next_any = min(next_any, link.param_next_s)
        self._next_any_s = next_any

    def _home_on_change(self, now_s: float) -> None:
        """ArduPilot sends HOME_POSITION whenever home is set or moved (checked at the heartbeat rate)."""
        home = self.autopilot.home
        if home != self._last_home:
            first = self._last_home == ()
            self._last_home = home
            m = self._msg_home_position(now_s)
            if m is not None and not first:         # home at boot is only sent on request
                self.broadcast(m)

    def _build_cached(self, msg_id: int, now_s: float):
        hit = self._cache.get(msg_id)
        if hit is not None:
            return hit[1]
        build = self._telemetry.get(msg_id)
        try:
            m = build(now_s) if build is not None else None
        except Exception as exc:
            self._warn_once(f"build:{msg_id}", f"building message {msg_id}: {exc!r}")
            m = None
        self._cache[msg_id] = (now_s, m)
        return m

    def _drain_statustexts(self) -> None:
        try:
            texts = self.autopilot.pop_statustexts()
        except Exception:
            return
        for severity, text in texts:
            self.statustext(int(severity), str(text))

    # ------------------------------------------------------------------ message builders
    def _kin(self) -> "_Kinematics":
        """What the estimator reports (`sim.measured()`: truth + noise), sampled once per physics step."""
        t = self.sim.t_s
        if self._kin_cache is not None and self._kin_cache[0] == t:
            return self._kin_cache[1]
        m = self.sim.measured()
        k = _Kinematics(tuple(map(float, m.pos_ned_m)), tuple(map(float, m.vel_ned_m_s)),
                        tuple(map(float, m.quat_wxyz)), float(m.roll_rad), float(m.pitch_rad), float(m.yaw_rad),
                        tuple(map(float, m.rates_frd_rad_s)), float(self.sim.thrust_fraction))
        self._kin_cache = (t, k)
        return k

    def _boot_ms(self, now_s: float) -> int:
        return int(now_s * 1000.0) & 0xFFFFFFFF

    def _msg_heartbeat(self, now_s: float):
        hb = self.autopilot.heartbeat
        if callable(hb):
            hb = hb(now_s)
        return M.MAVLink_heartbeat_message(hb.type, hb.autopilot, hb.base_mode, hb.custom_mode,
                                           hb.system_status, 3)

    def _msg_sys_status(self, now_s: float):
        ap = self.autopilot
        v, a, pct, _mah = _battery(ap)
        return M.MAVLink_sys_status_message(
            _u32(ap.sensors_present), _u32(ap.sensors_enabled), _u32(_health(ap, now_s)), 250,
            _clamp_int(v * 1000.0, 0, 65535), _clamp_int(a * 100.0, -1, 32767), _clamp_int(pct, -1, 100),
            0, 0, 0, 0, 0, 0)

    def _msg_system_time(self, now_s: float):
        return M.MAVLink_system_time_message(int((self.unix_epoch_s + now_s) * 1e6), self._boot_ms(now_s))

    def _msg_gps_raw_int(self, now_s: float):
        k = self._kin()
        lat, lon, alt = self.autopilot.local_to_global(k.pos_ned_m)
        vn, ve, _vd = k.vel_ned_m_s
        gs = math.hypot(vn, ve)
        cog = (math.degrees(math.atan2(ve, vn)) % 360.0) if gs > 0.2 else 0.0
        fix = 3 if self.autopilot.estimate_valid(now_s) else 0
        return M.MAVLink_gps_raw_int_message(
            int(now_s * 1e6), fix, _deg7(lat), _deg7(lon), _clamp_int(alt * 1000.0, -2**31, 2**31 - 1),
            80, 120, _clamp_int(gs * 100.0, 0, 65534), _clamp_int(cog * 100.0, 0, 35999), 14)

    def _msg_attitude(self, now_s: float):
        k = self._kin()
        return M.MAVLink_attitude_message(self._boot_ms(now_s), k.roll_rad, k.pitch_rad, k.yaw_rad,
                                          *k.rates_frd_rad_s)

    def _msg_attitude_quaternion(self, now_s: float):
        k = self._kin()
        return M.MAVLink_attitude_quaternion_message(self._boot_ms(now_s), *k.quat_wxyz, *k.rates_frd_rad_s,
                                                     [0.0, 0.0, 0.0, 0.0])

    def _msg_local_position_ned(self, now_s: float):
        k = self._kin()
        return M.MAVLink_local_position_ned_message(self._boot_ms(now_s), *self._local(k.pos_ned_m),
                                                    *k.vel_ned_m_s)

    def _local(self, pos_ned_m) -> tuple[float, float, float]:
        """A simulation-frame position in the vehicle's reported local frame."""
        ox, oy, oz = self.local_offset_ned_m
        return (pos_ned_m[0] + ox, pos_ned_m[1] + oy, pos_ned_m[2] + oz)

    def _msg_global_position_int(self, now_s: float):
        k = self._kin()
        ap = self.autopilot
        lat, lon, alt = ap.local_to_global(k.pos_ned_m)
        home = ap.home
        rel = (alt - home[2]) if home is not None else -k.pos_ned_m[2]
        vn, ve, vd = k.vel_ned_m_s
        hdg = int(round(math.degrees(k.yaw_rad) % 360.0 * 100.0)) % 36000
        return M.MAVLink_global_position_int_message(
            self._boot_ms(now_s), _deg7(lat), _deg7(lon), _clamp_int(alt * 1000.0, -2**31, 2**31 - 1),
            _clamp_int(rel * 1000.0, -2**31, 2**31 - 1), _clamp_int(vn * 100, -32768, 32767),
            _clamp_int(ve * 100, -32768, 32767), _clamp_int(vd * 100, -32768, 32767), hdg)

    def _msg_vfr_hud(self, now_s: float):
        k = self._kin()
        ap = self.autopilot
        _lat, _lon, alt = ap.local_to_global(k.pos_ned_m)
        vn, ve, vd = k.vel_ned_m_s
        gs = math.hypot(vn, ve)
        heading = int(math.degrees(k.yaw_rad) % 360.0) % 360
        throttle = _clamp_int(k.throttle * 100.0, 0, 100)
        return M.MAVLink_vfr_hud_message(gs, gs, heading, throttle, alt, -vd)

    def _msg_position_target_local_ned(self, now_s: float):
        t = _target(self.autopilot)
        if t is None:
            return None
        return M.MAVLink_position_target_local_ned_message(
            self._boot_ms(now_s), int(getattr(t, "frame", 1)), int(t.type_mask), *self._local(_nz(t.pos_ned_m)),
            *_nz(t.vel_ned_m_s),
            *_nz(t.acc_ned_m_s2), _nz1(t.yaw_rad), _nz1(t.yaw_rate_rad_s))

    def _msg_position_target_global_int(self, now_s: float):
        t = _target(self.autopilot)
        if t is None:
            return None
        lat, lon, alt = self.autopilot.local_to_global(_nz(t.pos_ned_m))
        return M.MAVLink_position_target_global_int_message(
            self._boot_ms(now_s), M.MAV_FRAME_GLOBAL_INT, int(t.type_mask), _deg7(lat), _deg7(lon), alt,
            *_nz(t.vel_ned_m_s), *_nz(t.acc_ned_m_s2), _nz1(t.yaw_rad), _nz1(t.yaw_rate_rad_s))

    def _msg_battery_status(self, now_s: float):
        v, a, pct, mah = _battery(self.autopilot)
        cells = 4
        cell_mv = _clamp_int(v * 1000.0 / cells, 0, 65534)
        voltages = [cell_mv] * cells + [65535] * 6
        return M.MAVLink_battery_status_message(
            0, M.MAV_BATTERY_FUNCTION_ALL, M.MAV_BATTERY_TYPE_LIPO, 2500, voltages,
            _clamp_int(a * 100.0, -1, 32767), _clamp_int(mah, -1, 2**31 - 1), -1, _clamp_int(pct, -1, 100),
            0, M.MAV_BATTERY_CHARGE_STATE_OK, [0, 0, 0, 0], 0, 0)

    def _msg_home_position(self, now_s: float):
        home = self.autopilot.home
        if home is None:
            return None
        lat, lon, alt = home
        hx, hy, hz = self._local(self.autopilot.home_local_ned_m)     # home in the local frame (PX4, AP >= 4.3)
        return M.MAVLink_home_position_message(_deg7(lat), _deg7(lon), _clamp_int(alt * 1000.0, -2**31, 2**31 - 1),
                                               hx, hy, hz, [1.0, 0.0, 0.0, 0.0], 0.0, 0.0, 0.0,
                                               int(now_s * 1e6))

    def _msg_extended_sys_state(self, now_s: float):
        return M.MAVLink_extended_sys_state_message(M.MAV_VTOL_STATE_UNDEFINED, int(self.autopilot.landed_state))

    def _msg_estimator_status(self, now_s: float):
        ok = self.autopilot.estimate_valid(now_s)
        return M.MAVLink_estimator_status_message(int(now_s * 1e6), _estimator_flags(self.autopilot, now_s),
                                                  0.1, 0.1 if ok else 1.0, 0.1 if ok else 1.0, 0.05, 0.0, 0.0,
                                                  0.5 if ok else 99.0, 0.8 if ok else 99.0)

    def _msg_ekf_status_report(self, now_s: float):
        ok = self.autopilot.estimate_valid(now_s)
        v = 0.05 if ok else 1.0
        return M.MAVLink_ekf_status_report_message(_estimator_flags(self.autopilot, now_s), v, v, v, 0.02, 0.0,
                                                   0.0)

    def _msg_mission_current(self, now_s: float):
        return M.MAVLink_mission_current_message(0, 0, 0, 0)

    def _msg_autopilot_version(self, now_s: float):
        if self.personality == PX4:
            caps, sw, custom = PX4_CAPABILITIES, PX4_SW_VERSION, b"5c1aa3b1"
            os_sw = sw_version(0, 0, 0, 0)
        else:
            caps, sw, custom = AP_CAPABILITIES, AP_SW_VERSION, b"9ab5d2f1"
            os_sw = 0
        return M.MAVLink_autopilot_version_message(
            caps, sw, 0, os_sw, 0, list(custom), [0] * 8, [0] * 8, 0x26AC, 0x0011, self.uid, [0] * 18)


# ---------------------------------------------------------------------- adapters to sim/autopilot values
@dataclass(frozen=True, slots=True)
class _Kinematics:
    pos_ned_m: tuple[float, float, float]
    vel_ned_m_s: tuple[float, float, float]
    quat_wxyz: tuple[float, float, float, float]
    roll_rad: float
    pitch_rad: float
    yaw_rad: float
    rates_frd_rad_s: tuple[float, float, float]
    throttle: float


def _battery(ap) -> tuple[float, float, float, float]:
    b = ap.battery
    if isinstance(b, tuple):
        return tuple(float(v) for v in b[:4])  # type: ignore[return-value]
    return (float(b.voltage_v), float(b.current_a), float(b.remaining_pct), float(b.consumed_mah))


def _health(ap, now_s: float) -> int:
    h = ap.sensors_health
    return h(now_s) if callable(h) else h


def _estimator_flags(ap, now_s: float) -> int:
    f = ap.estimator_flags
    return int(f(now_s) if callable(f) else f)


def _target(ap):
    t = ap.position_target
    return t() if callable(t) else t


def _u32(v) -> int:
    return int(v) & 0xFFFFFFFF


def _deg7(deg: float) -> int:
    return _clamp_int(deg * 1e7, -2**31, 2**31 - 1)


def _clamp_int(v: float, lo: int, hi: int) -> int:
    if not math.isfinite(v):
        return lo if v < 0 else hi
    return max(lo, min(hi, int(round(v))))


def _nz(v) -> tuple[float, float, float]:
    if v is None:
        return (0.0, 0.0, 0.0)
    return tuple(0.0 if (x is None or not math.isfinite(x)) else float(x) for x in v)  # type: ignore[return-value]


def _nz1(v) -> float:
    return 0.0 if v is None or not math.isfinite(v) else float(v)
