"""gcs.link.codec: every setpoint field combination -> type_mask and frame per autopilot; mode tables."""

from __future__ import annotations

import itertools
import math

import pytest
from pymavlink.dialects.v20 import ardupilotmega as mavlink

from gcs.core.types import Setpoint, SetpointFrame
from gcs.link import codec
from gcs.link.codec import Autopilot, SetpointError

POS, VEL, ACC = (1.0, 2.0, -3.0), (0.5, -0.25, 0.1), (0.2, 0.3, -0.1)
FIELDS = ("pos_ned_m", "vel_ned_m_s", "acc_ned_m_s2", "yaw_rad", "yaw_rate_rad_s")
VALUES = {"pos_ned_m": POS, "vel_ned_m_s": VEL, "acc_ned_m_s2": ACC, "yaw_rad": 0.7, "yaw_rate_rad_s": -0.2}
# the MAVLink ignore bits each field owns (POSITION_TARGET_TYPEMASK, from pymavlink's generated enum)
BITS = {
    "pos_ned_m": mavlink.POSITION_TARGET_TYPEMASK_X_IGNORE
    | mavlink.POSITION_TARGET_TYPEMASK_Y_IGNORE
    | mavlink.POSITION_TARGET_TYPEMASK_Z_IGNORE,
    "vel_ned_m_s": mavlink.POSITION_TARGET_TYPEMASK_VX_IGNORE
    | mavlink.POSITION_TARGET_TYPEMASK_VY_IGNORE
    | mavlink.POSITION_TARGET_TYPEMASK_VZ_IGNORE,
    "acc_ned_m_s2": mavlink.POSITION_TARGET_TYPEMASK_AX_IGNORE
    | mavlink.POSITION_TARGET_TYPEMASK_AY_IGNORE
    | mavlink.POSITION_TARGET_TYPEMASK_AZ_IGNORE,
    "yaw_rad": mavlink.POSITION_TARGET_TYPEMASK_YAW_IGNORE,
    "yaw_rate_rad_s": mavlink.POSITION_TARGET_TYPEMASK_YAW_RATE_IGNORE,
}

CASES = [
    (ap, frame, present)
    for ap in (Autopilot.PX4, Autopilot.ARDUPILOT)
    for frame in (SetpointFrame.LOCAL_NED, SetpointFrame.BODY_NED)
    for present in itertools.product((False, True), repeat=len(FIELDS))
]


def _expected_rejection(ap: Autopilot, frame: SetpointFrame, given: set[str]) -> bool:
    if not given & {"pos_ned_m", "vel_ned_m_s", "acc_ned_m_s2"}:
        return True  # nothing to fly to
    if not given & {"yaw_rad", "yaw_rate_rad_s"}:
        return True  # autopilot would choose the heading itself
    if frame == SetpointFrame.BODY_NED and "pos_ned_m" in given:
        return True  # PX4 drops it, ArduCopter reads an offset
    # ArduCopter reads yaw as relative there
    return frame == SetpointFrame.BODY_NED and ap == Autopilot.ARDUPILOT and "yaw_rad" in given


@pytest.mark.parametrize(
    "ap,frame,present",
    CASES,
    ids=[f"{a.value}-{f.name}-{''.join('1' if p else '0' for p in pr)}" for a, f, pr in CASES],
)
def test_every_field_combination_maps_to_mask_and_frame(ap, frame, present):
    given = {name for name, on in zip(FIELDS, present) if on}
    sp = Setpoint(t_s=0.0, frame=frame, **{name: VALUES[name] for name in given})
    if _expected_rejection(ap, frame, given):
        with pytest.raises(SetpointError):
            codec.type_mask_for(sp, ap)
        return
    mask, wire_frame = codec.type_mask_for(sp, ap)
    assert wire_frame == int(frame)
    for name in FIELDS:
        ignored = (mask & BITS[name]) == BITS[name]
        assert ignored == (name not in given), (name, mask)
        assert mask & BITS[name] in (0, BITS[name])  # all three axes together, never partially
    assert not mask & mavlink.POSITION_TARGET_TYPEMASK_FORCE_SET
    # the frame really goes out on the wire: pack with pymavlink and parse it back
    fields = codec.setpoint_fields(sp, ap, time_boot_ms=1234, target_system=1, target_component=1)
    tx = mavlink.MAVLink(None, srcSystem=245, srcComponent=190)
    frame_bytes = tx.set_position_target_local_ned_encode(**fields).pack(tx)
    rx = mavlink.MAVLink(None)
    (msg,) = rx.parse_buffer(frame_bytes)
    assert (msg.type_mask, msg.coordinate_frame, msg.time_boot_ms) == (mask, int(frame), 1234)
    if "pos_ned_m" in given:
        assert (msg.x, msg.y, msg.z) == pytest.approx(POS)
    if "vel_ned_m_s" in given:
        assert (msg.vx, msg.vy, msg.vz) == pytest.approx(VEL)
    if "acc_ned_m_s2" in given:
        assert (msg.afx, msg.afy, msg.afz) == pytest.approx(ACC)
    if "yaw_rad" in given:
        assert msg.yaw == pytest.approx(0.7)
    if "yaw_rate_rad_s" in given:
        assert msg.yaw_rate == pytest.approx(-0.2)


@pytest.mark.parametrize(
    "kwargs,frame,mask",
    [
        (dict(pos_ned_m=POS, yaw_rad=0.0), SetpointFrame.LOCAL_NED, 2552),  # MAVSDK set_position_ned
        (dict(vel_ned_m_s=VEL, yaw_rad=0.0), SetpointFrame.LOCAL_NED, 2503),  # set_velocity_ned
        (dict(vel_ned_m_s=VEL, yaw_rate_rad_s=0.1), SetpointFrame.BODY_NED, 1479),  # set_velocity_body
        (dict(pos_ned_m=POS, vel_ned_m_s=VEL, yaw_rad=0.0), SetpointFrame.LOCAL_NED, 2496),  # pos + vel ff
        (dict(pos_ned_m=POS, vel_ned_m_s=VEL, acc_ned_m_s2=ACC, yaw_rad=0.0), SetpointFrame.LOCAL_NED, 2048),
    ],
)
def test_masks_match_what_mavsdk_sends(kwargs, frame, mask):
    for ap in (Autopilot.PX4, Autopilot.ARDUPILOT):
        if ap == Autopilot.ARDUPILOT and frame == SetpointFrame.BODY_NED and "yaw_rad" in kwargs:
            continue
        assert codec.type_mask_for(Setpoint(t_s=0.0, frame=frame, **kwargs), ap) == (mask, int(frame))


def test_non_finite_values_are_rejected():
    with pytest.raises(SetpointError):
        codec.type_mask_for(Setpoint(t_s=0, pos_ned_m=(math.nan, 0, 0), yaw_rad=0), Autopilot.PX4)
    with pytest.raises(SetpointError):
        codec.type_mask_for(Setpoint(t_s=0, vel_ned_m_s=(0, 0, 0), yaw_rad=math.inf), Autopilot.ARDUPILOT)


@pytest.mark.parametrize(
    "name,value",
    [
        ("MANUAL", 65536),
        ("ALTCTL", 131072),
        ("POSCTL", 196608),
        ("AUTO.TAKEOFF", 33816576),
        ("AUTO.LOITER", 50593792),
        ("AUTO.MISSION", 67371008),
        ("AUTO.RTL", 84148224),
        ("AUTO.LAND", 100925440),
        ("OFFBOARD", 393216),
        ("STABILIZED", 458752),
        ("ACRO", 327680),
    ],
)
def test_px4_custom_mode_table(name, value):
    assert codec.encode_mode(Autopilot.PX4, name) == value
    assert codec.decode_mode(Autopilot.PX4, value) == name
    p1, p2, p3 = codec.set_mode_params(Autopilot.PX4, name)
    assert int(p1) & 1 and (int(p2) << 16 | int(p3) << 24) == value


@pytest.mark.parametrize(
    "name,number",
    [("STABILIZE", 0), ("GUIDED", 4), ("LOITER", 5), ("RTL", 6), ("LAND", 9), ("BRAKE", 17), ("SMART_RTL", 21)],
)
def test_arducopter_mode_table(name, number):
    assert codec.encode_mode(Autopilot.ARDUPILOT, name) == number
    assert codec.decode_mode(Autopilot.ARDUPILOT, number) == name
    p1, p2, _ = codec.set_mode_params(Autopilot.ARDUPILOT, name, armed=True)
    assert int(p1) & mavlink.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED and int(p1) & mavlink.MAV_MODE_FLAG_SAFETY_ARMED
    assert p2 == number


def test_unknown_modes_and_autopilots():
    with pytest.raises(KeyError, match="GUIDED"):
        codec.encode_mode(Autopilot.PX4, "GUIDED")
    assert codec.decode_mode(Autopilot.ARDUPILOT, 8).startswith("UNKNOWN")
    assert Autopilot.from_heartbeat(mavlink.MAV_AUTOPILOT_PX4) == Autopilot.PX4
    assert Autopilot.from_heartbeat(mavlink.MAV_AUTOPILOT_ARDUPILOTMEGA) == Autopilot.ARDUPILOT
    assert Autopilot.from_heartbeat(mavlink.MAV_AUTOPILOT_GENERIC) == Autopilot.GENERIC
