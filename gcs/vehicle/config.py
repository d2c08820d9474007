"""`SessionConfig`: the timeouts, retries and telemetry rates of one vehicle session (frozen, checked).

Owns: the defaults and their rules (every period and rate > 0, a valid component id, retries >= 0).
Must not: hold state or do I/O.
"""

from __future__ import annotations

from dataclasses import dataclass

from pymavlink.dialects.v20 import ardupilotmega as mavlink


@dataclass(frozen=True, slots=True)
class SessionConfig:
    link_timeout_s: float = 1.5  # silence before the link counts as lost
    ack_timeout_s: float = 0.5  # per try (MAVSDK's 0.5 s)
    retries: int = 8  # extra tries after the first (MAVSDK 3; more to survive lossy radios)
    in_progress_timeout_s: float = 5.0  # wait after an IN_PROGRESS ack
    mode_confirm_s: float = 3.0  # a mode change must show in HEARTBEAT within this
    mode_attempts: int = 4
    telemetry_hz: float = 20.0  # LOCAL_POSITION_NED / ATTITUDE
    status_hz: float = 2.0  # SYS_STATUS, GPS, EXTENDED_SYS_STATE, estimator status
    stream_request_period_s: float = 2.0  # re-ask for missing telemetry this often
    # a wanted stream arriving below rate_floor x its rate over rate_window_s (allowing for measured loss) is
    # asked for again: another GCS on the vehicle (MAVProxy re-sends REQUEST_DATA_STREAM ALL 4 Hz every 15 s,
    # which resets ArduPilot's SET_MESSAGE_INTERVAL) silently lowers it. Re-requests back off 2x per failed
    # try up to rate_backoff_max_s (a radio that cannot carry the rate must not be nagged every window).
    rate_window_s: float = 2.0
    rate_floor: float = 0.7
    rate_backoff_max_s: float = 16.0
    # the vehicle is this component of the first system whose HEARTBEAT says autopilot (QGC and MAVSDK use
    # compid 1 too): a Remote ID module, gimbal or companion shares the autopilot's sysid and may even beat
    # with MAV_AUTOPILOT_ARDUPILOTMEGA; their traffic neither keeps the link alive nor feeds the state
    target_component: int = mavlink.MAV_COMP_ID_AUTOPILOT1
    # slow the setpoints and the telemetry we ask for as the telemetry radio's buffer fills (RADIO_STATUS.txbuf,
    # ArduPilot's law: gcs.vehicle.radio); without a radio reporting, nothing changes
    radio_adaptive: bool = True
    # high-rate messages the GCS never reads; switched off on our link only (intervals are per link on PX4 and
    # ArduPilot), which saves most of the downlink on a telemetry radio. Empty = leave the vehicle's defaults.
    unused_streams: tuple[int, ...] = (
        mavlink.MAVLINK_MSG_ID_ATTITUDE_QUATERNION,
        mavlink.MAVLINK_MSG_ID_GLOBAL_POSITION_INT,
        mavlink.MAVLINK_MSG_ID_POSITION_TARGET_LOCAL_NED,
        mavlink.MAVLINK_MSG_ID_VFR_HUD,
    )

    def __post_init__(self) -> None:
        for name in (
            "link_timeout_s",
            "ack_timeout_s",
            "in_progress_timeout_s",
            "mode_confirm_s",
            "telemetry_hz",
            "status_hz",
            "stream_request_period_s",
            "rate_window_s",
            "rate_floor",
            "rate_backoff_max_s",
        ):
            if not getattr(self, name) > 0:
                raise ValueError(f"{name} must be > 0, got {getattr(self, name)!r}")
        if not 1 <= self.target_component <= 255:
            raise ValueError(f"target_component must be 1..255, got {self.target_component!r}")
        if self.retries < 0 or self.mode_attempts < 1:
            raise ValueError("retries must be >= 0 and mode_attempts >= 1")
