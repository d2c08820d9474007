"""How PX4 and ArduPilot differ on the wire: stream profiles, acknowledgements, parameter encoding, versions.

Owns: the message ids the mock can stream, PX4's default stream rates per link [notes §5], ArduPilot's
REQUEST_DATA_STREAM groups [notes §3], AUTOPILOT_VERSION contents [notes §6], and `WireProfile`, the
endpoint's per-personality strategy (one frozen instance each: `PX4_WIRE`, `ARDUPILOT_WIRE`). Must not:
hold link state or know about modes (the autopilot's personalities do).
"""

from __future__ import annotations

import struct
from collections.abc import Mapping
from dataclasses import dataclass

from pymavlink.dialects.v20 import ardupilotmega as M

PX4 = "px4"
ARDUPILOT = "ardupilot"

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
RC_CHANNELS = M.MAVLINK_MSG_ID_RC_CHANNELS  # only sent while the simulated transmitter is on

# PX4 stream profiles, Hz [notes §5, PX4:main configure_streams_to_default]. ONBOARD is used on the API link
# (udp 14540 and anything not named as the GCS port); NORMAL + SITL's 50 Hz overrides on port 14550.
PX4_ONBOARD_HZ: dict[int, float] = {
    SYS_STATUS: 5.0,
    SYSTEM_TIME: 1.0,
    GPS_RAW_INT: 10.0,
    ATTITUDE: 50.0,
    ATTITUDE_QUATERNION: 50.0,
    LOCAL_POSITION_NED: 30.0,
    GLOBAL_POSITION_INT: 50.0,
    VFR_HUD: 10.0,
    POSITION_TARGET_LOCAL_NED: 10.0,
    BATTERY_STATUS: 0.5,
    ESTIMATOR_STATUS: 1.0,
    HOME_POSITION: 0.5,
    EXTENDED_SYS_STATE: 5.0,
    RC_CHANNELS: 20.0,
}
PX4_NORMAL_SITL_HZ: dict[int, float] = {
    SYS_STATUS: 1.0,
    GPS_RAW_INT: 5.0,
    ATTITUDE: 50.0,
    ATTITUDE_QUATERNION: 50.0,
    LOCAL_POSITION_NED: 50.0,
    GLOBAL_POSITION_INT: 50.0,
    VFR_HUD: 4.0,
    POSITION_TARGET_LOCAL_NED: 50.0,
    BATTERY_STATUS: 0.5,
    ESTIMATOR_STATUS: 0.5,
    HOME_POSITION: 0.5,
    EXTENDED_SYS_STATE: 1.0,
    RC_CHANNELS: 20.0,
}
PX4_GCS_PORT = 14550

# ArduPilot legacy stream groups (REQUEST_DATA_STREAM.req_stream_id) restricted to what we produce [notes §3].
AP_STREAM_GROUPS: dict[int, tuple[int, ...]] = {
    M.MAV_DATA_STREAM_RAW_SENSORS: (),
    M.MAV_DATA_STREAM_EXTENDED_STATUS: (SYS_STATUS, GPS_RAW_INT, MISSION_CURRENT, POSITION_TARGET_GLOBAL_INT),
    M.MAV_DATA_STREAM_RC_CHANNELS: (RC_CHANNELS,),
    M.MAV_DATA_STREAM_POSITION: (GLOBAL_POSITION_INT, LOCAL_POSITION_NED),
    M.MAV_DATA_STREAM_EXTRA1: (ATTITUDE,),
    M.MAV_DATA_STREAM_EXTRA2: (VFR_HUD,),
    M.MAV_DATA_STREAM_EXTRA3: (SYSTEM_TIME, BATTERY_STATUS, EKF_STATUS_REPORT),
}

# AUTOPILOT_VERSION [notes §6]: PX4's 58607; ArduPilot's GCS_MAVLINK::capabilities() set for a Copter.
PX4_CAPABILITIES = 58607
AP_CAPABILITIES = (
    M.MAV_PROTOCOL_CAPABILITY_MAVLINK2
    | M.MAV_PROTOCOL_CAPABILITY_SET_ATTITUDE_TARGET
    | M.MAV_PROTOCOL_CAPABILITY_SET_POSITION_TARGET_LOCAL_NED
    | M.MAV_PROTOCOL_CAPABILITY_SET_POSITION_TARGET_GLOBAL_INT
    | M.MAV_PROTOCOL_CAPABILITY_MISSION_INT
    | M.MAV_PROTOCOL_CAPABILITY_COMMAND_INT
    | M.MAV_PROTOCOL_CAPABILITY_MISSION_FLOAT
    | M.MAV_PROTOCOL_CAPABILITY_FTP
    | M.MAV_PROTOCOL_CAPABILITY_FLIGHT_TERMINATION
    | M.MAV_PROTOCOL_CAPABILITY_COMPASS_CALIBRATION
    | M.MAV_PROTOCOL_CAPABILITY_MISSION_FENCE
    | M.MAV_PROTOCOL_CAPABILITY_MISSION_RALLY
)


def sw_version(major: int, minor: int, patch: int, kind: int = M.FIRMWARE_VERSION_TYPE_OFFICIAL) -> int:
    """flight_sw_version encoding: major<<24 | minor<<16 | patch<<8 | type (255 = official)."""
    return (major << 24) | (minor << 16) | (patch << 8) | kind


PX4_SW_VERSION = sw_version(1, 15, 4)
AP_SW_VERSION = sw_version(4, 6, 2)

_INT_PARAM_TYPES = (
    M.MAV_PARAM_TYPE_INT32,
    M.MAV_PARAM_TYPE_UINT32,
    M.MAV_PARAM_TYPE_INT16,
    M.MAV_PARAM_TYPE_INT8,
    M.MAV_PARAM_TYPE_UINT8,
    M.MAV_PARAM_TYPE_UINT16,
)


@dataclass(frozen=True, slots=True)
class WireProfile:
    """One personality's MAVLink conventions, as `MavlinkEndpoint` applies them."""

    estimator_msg_id: int  # ESTIMATOR_STATUS (PX4) or EKF_STATUS_REPORT (ArduPilot)
    gcs_port_rates_hz: Mapping[int, float]  # default streams on the GCS port ...
    other_rates_hz: Mapping[int, float]  # ... and on any other link
    streams_by_default: bool  # PX4: streams per link at once (UDP) or on a heartbeat [notes §10]
    legacy_stream_requests: bool  # ArduPilot honours REQUEST_DATA_STREAM
    home_on_change: bool  # ArduPilot sends HOME_POSITION whenever home moves
    interval_refused_result: int  # SET_MESSAGE_INTERVAL for a message we cannot stream
    set_mode_ack_command: int  # the `command` of the COMMAND_ACK that answers SET_MODE [AP:gcs]
    param_int_bits_in_float: bool  # PX4 stuffs INT32 bits into PARAM_VALUE's float [notes §7]
    unknown_param_text: bool  # PX4 tells a PARAM_SET of an unknown name in a STATUSTEXT
    capabilities: int
    sw_version: int
    os_sw_version: int
    custom_version: bytes

    def stream_rates(self, port: int) -> dict[int, float]:
        """Default stream rates (Hz) of a new link on `port`."""
        return dict(self.gcs_port_rates_hz if port == PX4_GCS_PORT else self.other_rates_hz)

    def param_to_wire(self, value: float, ptype: int) -> float:
        """PARAM_VALUE.param_value: PX4 stuffs INT32 bits into the float (byte-wise), ArduPilot C-casts."""
        if self.param_int_bits_in_float and ptype in _INT_PARAM_TYPES:
            return struct.unpack("<f", struct.pack("<i", int(value)))[0]
        return float(value)

    def param_from_wire(self, wire: float, ptype: int) -> float:
        """Inverse of `param_to_wire` for PARAM_SET (ArduPilot ignores the sent type and C-casts)."""
        if self.param_int_bits_in_float and ptype in _INT_PARAM_TYPES:
            return float(struct.unpack("<i", struct.pack("<f", wire))[0])
        return float(wire)


PX4_WIRE = WireProfile(
    estimator_msg_id=ESTIMATOR_STATUS,
    gcs_port_rates_hz=PX4_NORMAL_SITL_HZ,
    other_rates_hz=PX4_ONBOARD_HZ,
    streams_by_default=True,
    legacy_stream_requests=False,
    home_on_change=False,
    interval_refused_result=M.MAV_RESULT_DENIED,
    set_mode_ack_command=M.MAV_CMD_DO_SET_MODE,
    param_int_bits_in_float=True,
    unknown_param_text=True,
    capabilities=PX4_CAPABILITIES,
    sw_version=PX4_SW_VERSION,
    os_sw_version=sw_version(0, 0, 0, 0),
    custom_version=b"5c1aa3b1",
)
ARDUPILOT_WIRE = WireProfile(
    estimator_msg_id=EKF_STATUS_REPORT,
    gcs_port_rates_hz={},
    other_rates_hz={},
    streams_by_default=False,
    legacy_stream_requests=True,
    home_on_change=True,
    interval_refused_result=M.MAV_RESULT_FAILED,
    set_mode_ack_command=M.MAVLINK_MSG_ID_SET_MODE,
    param_int_bits_in_float=False,
    unknown_param_text=False,
    capabilities=AP_CAPABILITIES,
    sw_version=AP_SW_VERSION,
    os_sw_version=0,
    custom_version=b"9ab5d2f1",
)
WIRE_PROFILES = {PX4: PX4_WIRE, ARDUPILOT: ARDUPILOT_WIRE}
