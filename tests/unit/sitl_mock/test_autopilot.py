"""The mock autopilot's flight logic, driven purely: `MockAutopilot` + `Simulator` in a for-loop with a fixed dt.

Each test states the real PX4 / ArduCopter behaviour it reproduces (mavlink-notes §1-4 and its "Observed on
real SITLs" table). No event loop, no sockets, no wall clock.
"""

from __future__ import annotations

import math

import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st
from pymavlink.dialects.v20 import ardupilotmega as M

from sitl_mock.autopilot import MockAutopilot, px4_custom_mode
from sitl_mock.params import ParamTable, Personality
from sitl_mock.sim import Simulator

NAN = float("nan")
OFFBOARD = px4_custom_mode(6)
HOLD = px4_custom_mode(4, 3)
POSCTL = px4_custom_mode(3)
VEL_ONLY = 0xDC7  # velocity, yaw and yaw rate ignored
POS_ONLY = 0xDF8
GUIDED, LOITER, RTL, LAND, STABILIZE = 4, 5, 6, 9, 0


class Flight:
    """An autopilot on a simulator, stepped at the physics rate; `hook(t)` runs before every tick."""

    def __init__(self, personality: str, boot_s: float = 0.3, **params: float) -> None:
        self.sim = Simulator(seed=3)
        self.params = ParamTable(personality)
        for k, v in params.items():
            self.params.set(k, v)
        self.ap = MockAutopilot(personality, self.sim, self.params, boot_s=boot_s)
        self.texts: list[tuple[int, str]] = []
        self.events: list[str] = []
        self.hooks: list = []

    @property
    def t(self) -> float:
        return self.sim.t_s

    @property
    def pos(self) -> tuple[float, float, float]:
        return self.sim.state().pos_ned_m

    @property
    def vel(self) -> tuple[float, float, float]:
        return self.sim.state().vel_ned_m_s

    def run(self, secs: float, until=None) -> bool:
        """Fly `secs` seconds (or until `until()` is true: returns whether it became true)."""
        for _ in range(round(secs / self.sim.dt_s)):
            for h in self.hooks:
                h(self.sim.t_s)
            self.ap.tick(self.sim.t_s)
            self.sim.step(1)
            if until is not None and until():
                self.collect()
                return True
        self.collect()
        return False

    def collect(self) -> None:
        self.texts += self.ap.pop_statustexts()
        self.events += self.ap.pop_events()

    def event_seen(self, fragment: str) -> bool:
        self.collect()
        return any(fragment in e for e in self.events)

    def texts_with(self, fragment: str) -> list[str]:
        self.collect()
        return [t for _s, t in self.texts if fragment in t]

    def cmd(self, command: int, *p: float) -> int | None:
        p = tuple(p) + (0.0,) * (7 - len(p))
        return self.ap.command_long(command, *p, now_s=self.t)

    def arm(self, force: bool = False) -> int | None:
        return self.cmd(M.MAV_CMD_COMPONENT_ARM_DISARM, 1, 21196 if force else 0)

    def stream_velocity(self, vel=(0.0, 0.0, 0.0), hz: float = 20.0, frame: int = 1, mask: int = VEL_ONLY):
        """Start sending a velocity setpoint at `hz`; returns a function that stops it."""
        period = 1.0 / hz
        state = {"next": self.t, "on": True}

        def hook(t: float) -> None:
            if state["on"] and t >= state["next"] - 1e-9:
                state["next"] += period
                self.ap.position_target_local_ned(mask, frame, 0, 0, 0, *state["vel"], 0, 0, 0, 0, 0, t)

        state["vel"] = vel
        self.hooks.append(hook)

        def stop() -> None:
            state["on"] = False

        stop.state = state  # type: ignore[attr-defined]  # a function attribute: the tests read the hook's schedule
        return stop

    def px4_takeoff(self) -> None:
        self.run(0.5)
        assert self.arm() == M.MAV_RESULT_ACCEPTED
        assert self.cmd(M.MAV_CMD_NAV_TAKEOFF, NAN, 0, 0, NAN, NAN, NAN, NAN) == M.MAV_RESULT_ACCEPTED
        assert self.run(15.0, until=lambda: self.ap.mode_name == "AUTO.LOITER")
        self.run(3.0)

    def ap_takeoff(self, alt: float = 5.0) -> None:
        self.run(0.5)
        assert self.ap.set_mode(1, GUIDED, self.t) == M.MAV_RESULT_ACCEPTED
        assert self.arm() == M.MAV_RESULT_ACCEPTED
        assert self.cmd(M.MAV_CMD_NAV_TAKEOFF, 0, 0, 0, 0, 0, 0, alt) == M.MAV_RESULT_ACCEPTED
        assert self.run(15.0, until=lambda: self.ap.landed_state == M.MAV_LANDED_STATE_IN_AIR)
        self.run(2.0)


# --------------------------------------------------------------------------------------------- parameters
@pytest.mark.parametrize("personality", ["px4", "ardupilot"])
def test_param_table_is_ordered_typed_and_validated(personality):
    a, b = ParamTable(personality), ParamTable(Personality.parse(personality))
    assert a.names() == b.names() and a.count == len(a.names()) == len(set(a.names()))
    for i, name in enumerate(a.names()):
        assert a.index_of(name) == i and a.name_at(i) == name and len(name) <= 16
    name = "MPC_XY_VEL_MAX" if personality == "px4" else "WPNAV_SPEED"
    assert a.type_of(name) == M.MAV_PARAM_TYPE_REAL32
    lo, hi = a.spec(name).min, a.spec(name).max
    assert a.set(name, hi * 10) == hi and a.get(name) == hi  # clamped to the range
    assert a.set(name, NAN) == hi  # non-finite refused: unchanged
    assert a.set(name, lo) == lo
    with pytest.raises(KeyError):
        a.set("NO_SUCH_PARAM", 1.0)
    int_name = "COM_OBL_RC_ACT" if personality == "px4" else "FS_GCS_ENABLE"
    assert a.type_of(int_name) in (M.MAV_PARAM_TYPE_INT32, M.MAV_PARAM_TYPE_INT8)
    assert a.set(int_name, 2.6) == 3.0  # integers are rounded
    if personality == "px4":
        assert {b.type_of(n) for n in b.names()} <= {M.MAV_PARAM_TYPE_INT32, M.MAV_PARAM_TYPE_REAL32}
        assert b.get("MIS_TAKEOFF_ALT") == 2.5 and b.get("COM_OF_LOSS_T") == 1.0 and b.get("NAV_DLL_ACT") == 0
    else:
        assert b.get("GUID_TIMEOUT") == 3.0 and b.get("FS_GCS_ENABLE") == 0 and b.get("SYSID_MYGCS") == 255


def test_param_set_maps_into_simulator_limits_and_gains():
    f = Flight("px4")
    f.params.set("MPC_TILTMAX_AIR", 30.0)
    assert f.sim.limits.max_tilt_rad == pytest.approx(math.radians(30.0))
    f.params.set("MPC_XY_P", 0.5)
    assert f.sim.gains.pos_p_xy == pytest.approx(0.5)
    g = Flight("ardupilot")
    g.params.set("WPNAV_SPEED", 500.0)
    assert g.sim.limits.max_vel_xy_m_s == pytest.approx(5.0)


def test_px4_xy_vel_max_limits_offboard_speed():
    """Parameter write changes behaviour: a 10 m/s offboard request flies at MPC_XY_VEL_MAX."""
    speeds = {}
    for vmax in (12.0, 3.0):
        f = Flight("px4", MPC_XY_VEL_MAX=vmax)
        f.px4_takeoff()
        f.stream_velocity((10.0, 0.0, 0.0))
        f.run(0.3)
        assert f.ap.set_mode(1, OFFBOARD, f.t) == M.MAV_RESULT_ACCEPTED
        f.run(6.0)
        speeds[vmax] = math.hypot(*f.vel[:2])
    assert speeds[3.0] == pytest.approx(3.0, abs=0.25)
    assert speeds[12.0] > 8.0


# --------------------------------------------------------------------------------------------- heartbeat
def test_heartbeat_encodings_match_the_real_firmware():
    f = Flight("px4")
    hb = f.ap.heartbeat
    assert (hb.type, hb.autopilot, hb.custom_mode) == (2, 12, 196608)  # POSCTL at boot
    assert hb.base_mode & M.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED and not hb.base_mode & 128
    assert hb.system_status == M.MAV_STATE_STANDBY
    g = Flight("ardupilot")
    g.run(0.5)
    hb = g.ap.heartbeat
    assert (hb.autopilot, hb.custom_mode, hb.base_mode) == (3, 0, 81)  # STABILIZE, 64|16|1
    assert g.ap.set_mode(1, LAND, g.t) == M.MAV_RESULT_ACCEPTED
    assert (g.ap.heartbeat.base_mode, g.ap.heartbeat.custom_mode) == (81, 9)  # as in pymavlink issue #372
    assert g.ap.set_mode(1, GUIDED, g.t) == M.MAV_RESULT_ACCEPTED
    assert g.ap.heartbeat.base_mode == 81 | M.MAV_MODE_FLAG_GUIDED_ENABLED
    assert g.ap.set_mode(0, GUIDED, g.t) == M.MAV_RESULT_UNSUPPORTED  # no CUSTOM_MODE_ENABLED


# --------------------------------------------------------------------------------------------- arming
@pytest.mark.parametrize(
    "personality,result,fragment",
    [
        ("px4", M.MAV_RESULT_TEMPORARILY_REJECTED, "heading estimate not stable"),
        ("ardupilot", M.MAV_RESULT_FAILED, "PreArm"),
    ],
)
def test_arm_refused_before_estimate_valid_with_reason(personality, result, fragment):
    f = Flight(personality, boot_s=2.0)
    f.run(0.5)
    assert not f.ap.estimate_valid(f.t) and not f.ap.prearm_ok(f.t)
    assert not f.ap.sensors_health(f.t) & M.MAV_SYS_STATUS_PREARM_CHECK
    assert f.arm() == result
    assert f.texts_with(fragment) and not f.ap.armed
    f.run(2.0)
    assert f.ap.estimate_valid(f.t) and f.ap.prearm_ok(f.t)
    health = f.ap.sensors_health(f.t)
    assert health & M.MAV_SYS_STATUS_PREARM_CHECK and health & M.MAV_SYS_STATUS_SENSOR_GPS
    assert f.ap.estimator_flags(f.t) & M.ESTIMATOR_POS_HORIZ_ABS
    assert f.arm() == M.MAV_RESULT_ACCEPTED and f.ap.armed and f.sim.motors_armed
    assert f.ap.heartbeat.base_mode & M.MAV_MODE_FLAG_SAFETY_ARMED


def test_force_arm_skips_checks_and_force_disarm_works_in_air():
    f = Flight("px4", boot_s=5.0)
    assert f.arm(force=True) == M.MAV_RESULT_ACCEPTED and f.ap.armed
    g = Flight("px4")
    g.px4_takeoff()
    assert g.cmd(M.MAV_CMD_COMPONENT_ARM_DISARM, 0) == M.MAV_RESULT_TEMPORARILY_REJECTED
    assert g.texts_with("Disarming denied! Not landed") and g.ap.armed
    assert g.cmd(M.MAV_CMD_COMPONENT_ARM_DISARM, 0, 21196) == M.MAV_RESULT_ACCEPTED
    assert not g.ap.armed and not g.sim.motors_armed


@pytest.mark.parametrize(
    "personality,param,delay", [("px4", "COM_DISARM_PRFLT", 10.0), ("ardupilot", "DISARM_DELAY", 10.0)]
)
def test_auto_disarm_when_no_takeoff_follows_arming(personality, param, delay):
    f = Flight(personality)
    f.run(0.5)
    assert f.arm() == M.MAV_RESULT_ACCEPTED
    armed_at = f.t
    assert f.run(delay + 2.0, until=lambda: not f.ap.armed)
    assert f.t - armed_at == pytest.approx(delay, abs=0.2)


# --------------------------------------------------------------------------------------------- PX4 takeoff / land
def test_px4_nan_takeoff_climbs_to_mis_takeoff_alt_then_holds():
    f = Flight("px4")
    f.run(0.5)
    assert f.arm() == M.MAV_RESULT_ACCEPTED
    assert f.cmd(M.MAV_CMD_NAV_TAKEOFF, NAN, 0, 0, NAN, NAN, NAN, NAN) == M.MAV_RESULT_ACCEPTED
    assert f.ap.mode_name == "AUTO.TAKEOFF" and f.ap.custom_mode == px4_custom_mode(4, 2)
    max_vz = [0.0]
    f.hooks.append(lambda t: max_vz.__setitem__(0, max(max_vz[0], -f.vel[2])))
    f.run(1.5)
    assert f.ap.landed_state == M.MAV_LANDED_STATE_TAKEOFF
    # a duplicate of the running takeoff is acknowledged the same way
    assert f.cmd(M.MAV_CMD_NAV_TAKEOFF, NAN, 0, 0, NAN, NAN, NAN, NAN) == M.MAV_RESULT_ACCEPTED
    assert f.run(10.0, until=lambda: f.ap.mode_name == "AUTO.LOITER")
    f.run(4.0)
    assert -f.pos[2] == pytest.approx(2.5, abs=0.1)
    assert max_vz[0] == pytest.approx(1.5, abs=0.25)  # MPC_TKO_SPEED
    assert math.hypot(*f.pos[:2]) < 0.3 and math.hypot(*f.vel) < 0.1
    assert f.ap.landed_state == M.MAV_LANDED_STATE_IN_AIR
    assert f.texts_with("Takeoff detected")


def test_px4_takeoff_p7_is_amsl():
    f = Flight("px4")
    f.run(0.5)
    f.arm()
    home_alt = f.ap.home[2]
    assert f.cmd(M.MAV_CMD_NAV_TAKEOFF, NAN, 0, 0, NAN, NAN, NAN, home_alt + 6.0) == M.MAV_RESULT_ACCEPTED
    assert f.run(15.0, until=lambda: f.ap.mode_name == "AUTO.LOITER")
    f.run(3.0)
    assert -f.pos[2] == pytest.approx(6.0, abs=0.15)
    g = Flight("px4")
    g.run(0.5)
    g.arm()
    assert g.cmd(M.MAV_CMD_NAV_TAKEOFF, NAN, 0, 0, NAN, NAN, NAN, 1.0) == M.MAV_RESULT_ACCEPTED  # below home
    assert g.texts_with("Using minimum takeoff altitude")
    assert g.run(15.0, until=lambda: g.ap.mode_name == "AUTO.LOITER")
    g.run(3.0)
    assert -g.pos[2] == pytest.approx(2.5, abs=0.15)


def test_px4_land_disarms_and_returns_to_the_mode_before_land():
    f = Flight("px4")
    f.px4_takeoff()
    assert f.cmd(M.MAV_CMD_NAV_LAND, 0, 0, 0, NAN, NAN, NAN, NAN) == M.MAV_RESULT_ACCEPTED
    assert f.ap.mode_name == "AUTO.LAND" and f.ap.landed_state == M.MAV_LANDED_STATE_LANDING
    assert f.run(20.0, until=lambda: f.ap.landed_state == M.MAV_LANDED_STATE_ON_GROUND)
    landed_at = f.t
    assert f.ap.armed
    assert f.run(5.0, until=lambda: not f.ap.armed)
    assert f.t - landed_at == pytest.approx(2.0, abs=0.2)  # COM_DISARM_LAND
    assert f.texts_with("Landing detected") and f.texts_with("Disarmed by landing")
    assert f.ap.mode_name == "AUTO.LOITER"  # the mode before LAND


def test_px4_after_offboard_landing_next_arm_is_denied():
    """Observed on PX4 SITL: land from OFFBOARD, auto-disarm, back in OFFBOARD, next arm denied."""
    f = Flight("px4")
    f.px4_takeoff()
    stop = f.stream_velocity((0.0, 0.0, 0.0))
    f.run(0.3)
    assert f.ap.set_mode(1, OFFBOARD, f.t) == M.MAV_RESULT_ACCEPTED
    f.run(1.0)
    stop()
    assert f.cmd(M.MAV_CMD_NAV_LAND) == M.MAV_RESULT_ACCEPTED
    assert f.run(25.0, until=lambda: not f.ap.armed)
    assert f.ap.mode_name == "OFFBOARD"
    assert f.arm() == M.MAV_RESULT_TEMPORARILY_REJECTED
    assert f.texts_with("no offboard signal") and not f.ap.armed


def test_px4_mode_change_while_landing_is_accepted_and_noted():
    f = Flight("px4")
    f.px4_takeoff()
    f.cmd(M.MAV_CMD_NAV_LAND)
    f.run(0.5)
    assert f.ap.set_mode(1, HOLD, f.t) == M.MAV_RESULT_ACCEPTED
    f.run(2.0)
    assert f.ap.mode_name == "AUTO.LOITER" and f.ap.armed and -f.pos[2] > 1.0
    assert any("while landing" in e for e in f.events)


# --------------------------------------------------------------------------------------------- PX4 offboard
def test_px4_offboard_refused_before_streaming_and_accepted_after():
    f = Flight("px4")
    f.px4_takeoff()
    assert f.ap.set_mode(1, OFFBOARD, f.t) == M.MAV_RESULT_TEMPORARILY_REJECTED
    assert f.cmd(M.MAV_CMD_DO_SET_MODE, 1, 6, 0) == M.MAV_RESULT_TEMPORARILY_REJECTED
    assert f.texts_with("No offboard signal") and f.ap.mode_name == "AUTO.LOITER"
    f.stream_velocity((0.0, 0.0, 0.0), hz=10.0)
    f.run(0.5)
    assert f.cmd(M.MAV_CMD_DO_SET_MODE, 1 | 4 | 8 | 16, 6, 0) == M.MAV_RESULT_ACCEPTED
    assert f.ap.mode_name == "OFFBOARD" and f.ap.heartbeat.custom_mode == 393216


def test_px4_offboard_loss_failsafe_within_com_of_loss_t():
    f = Flight("px4")
    f.px4_takeoff()
    stop = f.stream_velocity((1.0, 0.0, 0.0))
    f.run(0.5)
    assert f.ap.set_mode(1, OFFBOARD, f.t) == M.MAV_RESULT_ACCEPTED
    f.run(2.0)
    assert f.ap.mode_name == "OFFBOARD" and f.vel[0] > 0.7
    last_sp = stop.state["next"] - 0.05
    stop()
    assert f.run(3.0, until=lambda: f.ap.mode_name != "OFFBOARD")
    lost_after = f.t - last_sp
    assert 1.0 <= lost_after <= 1.0 + 0.05  # COM_OF_LOSS_T + one logic tick
    assert f.ap.mode_name == "AUTO.LOITER" and f.ap.in_failsafe
    assert f.texts_with("Offboard lost, switching to Hold")
    assert f.ap.heartbeat.system_status == M.MAV_STATE_CRITICAL
    f.run(4.0)
    assert math.hypot(*f.vel) < 0.2  # holding
    # PX4's no-RC fallback clears when the setpoints come back: offboard resumes
    f.stream_velocity((0.0, 0.0, 0.0))
    assert f.run(0.5, until=lambda: f.ap.mode_name == "OFFBOARD")
    assert not f.ap.in_failsafe


def test_px4_offboard_loss_action_land_from_com_obl_rc_act():
    f = Flight("px4", COM_OBL_RC_ACT=4)
    f.px4_takeoff()
    stop = f.stream_velocity((0.0, 0.0, 0.0))
    f.run(0.5)
    f.ap.set_mode(1, OFFBOARD, f.t)
    f.run(0.5)
    stop()
    assert f.run(1.2, until=lambda: f.ap.mode_name == "AUTO.LAND")  # a mode fallback: not deferred
    assert f.texts_with("Offboard lost, switching to Land")
    f.run(1.0)
    assert f.ap.landed_state == M.MAV_LANDED_STATE_LANDING
    f.stream_velocity((0.0, 0.0, 0.0))  # setpoints back: offboard resumes
    assert f.run(0.5, until=lambda: f.ap.mode_name == "OFFBOARD")


def test_px4_gcs_loss_rtl_is_deferred_by_com_fail_act_t_and_kept_after_link_regained():
    f = Flight("px4", NAV_DLL_ACT=2, COM_DL_LOSS_T=5, RTL_RETURN_ALT=5, RTL_DESCEND_ALT=3)
    hb = {"on": True}
    f.hooks.append(lambda t: f.ap.gcs_heartbeat(255, t) if hb["on"] and abs(t % 1.0) < 1e-6 else None)
    f.px4_takeoff()
    hb["on"] = False
    assert f.run(7.0, until=lambda: f.ap.in_failsafe)
    t_fs = f.t
    assert f.ap.mode_name == "AUTO.LOITER"  # Hold first ...
    assert f.run(6.0, until=lambda: f.ap.mode_name == "AUTO.RTL")
    assert f.t - t_fs == pytest.approx(5.0, abs=0.1)  # ... for COM_FAIL_ACT_T
    hb["on"] = True
    f.run(2.0)
    assert f.texts_with("Data link regained")
    assert f.ap.mode_name == "AUTO.RTL" and f.ap.in_failsafe  # RTL clears on a mode change only
    assert f.ap.set_mode(1, HOLD, f.t) == M.MAV_RESULT_ACCEPTED and not f.ap.in_failsafe


def test_px4_frame_9_rejected_with_statustext_and_frame_8_rotated_by_heading():
    f = Flight("px4")
    f.px4_takeoff()
    ok = f.ap.position_target_local_ned(VEL_ONLY, 9, 0, 0, 0, 1, 0, 0, 0, 0, 0, 0, 0, f.t)
    assert ok is False and f.texts_with("coordinate frame 9 unsupported")
    assert f.ap.set_mode(1, OFFBOARD, f.t) == M.MAV_RESULT_TEMPORARILY_REJECTED  # no proof of life
    assert not f.ap.position_target_local_ned(VEL_ONLY | 512, 1, 0, 0, 0, 1, 0, 0, 0, 0, 0, 0, 0, f.t)
    # frame 8 positions are discarded: a position-only body setpoint is invalid
    assert not f.ap.position_target_local_ned(POS_ONLY, 8, 5, 0, 0, 0, 0, 0, 0, 0, 0, 0, 0, f.t)
    assert f.texts_with("SET_POSITION_TARGET_LOCAL_NED invalid")

    # turn to face east, then fly "forward" in BODY_NED: the vehicle goes east
    def face_east(t):
        f.ap.position_target_local_ned(0x9F8, 1, 0, 0, -2.5, 0, 0, 0, 0, 0, 0, math.pi / 2, 0, t)

    f.hooks.append(face_east)
    f.run(0.2)
    assert f.ap.set_mode(1, OFFBOARD, f.t) == M.MAV_RESULT_ACCEPTED
    f.run(4.0)
    assert f.sim.state().yaw_rad == pytest.approx(math.pi / 2, abs=0.05)
    f.hooks.pop()
    f.stream_velocity((2.0, 0.0, 0.0), frame=8)
    f.run(4.0)
    vn, ve, _ = f.vel
    assert ve > 1.5 and abs(vn) < 0.3


def test_px4_horizontal_offboard_setpoints_wait_for_the_takeoff_climb():
    f = Flight("px4")
    f.run(0.5)

    def climb_and_go(t):
        f.ap.position_target_local_ned(0xDF8, 1, 10.0, 0, -5.0, 0, 0, 0, 0, 0, 0, 0, 0, t)

    f.hooks.append(climb_and_go)
    f.run(0.3)
    assert f.ap.set_mode(1, OFFBOARD, f.t) == M.MAV_RESULT_ACCEPTED
    assert f.arm() == M.MAV_RESULT_ACCEPTED
    f.run(2.0)
    assert -f.pos[2] > 1.0 and abs(f.pos[0]) < 0.3  # climbing straight up first
    f.run(10.0)
    assert f.pos[0] == pytest.approx(10.0, abs=0.3) and -f.pos[2] == pytest.approx(5.0, abs=0.2)


def test_px4_non_finite_and_huge_setpoints_do_not_crash():
    f = Flight("px4")
    f.px4_takeoff()
    assert f.ap.position_target_local_ned(0xDF8, 1, math.inf, 0, -3, 0, 0, 0, 0, 0, 0, 0, 0, f.t) is False
    assert f.ap.position_target_local_ned(0, 1, NAN, NAN, NAN, NAN, NAN, NAN, NAN, NAN, NAN, NAN, NAN, f.t) is False
    assert f.ap.position_target_local_ned(VEL_ONLY, 1, 0, 0, 0, 1e9, 0, 0, 0, 0, 0, 0, 0, f.t) is True
    f.ap.set_mode(1, OFFBOARD, f.t)
    f.stream_velocity((1e9, NAN, 0.0))
    f.run(4.0)
    assert f.ap.mode_name == "OFFBOARD"
    assert math.hypot(*f.vel[:2]) <= f.params.get("MPC_XY_VEL_MAX") + 0.3
    assert all(math.isfinite(v) for v in f.pos)


# --------------------------------------------------------------------------------------------- ArduPilot
def test_ardupilot_takeoff_failed_unless_armed_landed_and_guided():
    f = Flight("ardupilot")
    f.run(0.5)
    assert f.ap.set_mode(1, GUIDED, f.t) == M.MAV_RESULT_ACCEPTED
    assert f.cmd(M.MAV_CMD_NAV_TAKEOFF, 0, 0, 0, 0, 0, 0, 5) == M.MAV_RESULT_FAILED  # disarmed
    assert f.ap.set_mode(1, STABILIZE, f.t) == M.MAV_RESULT_ACCEPTED
    assert f.arm() == M.MAV_RESULT_ACCEPTED
    assert f.cmd(M.MAV_CMD_NAV_TAKEOFF, 0, 0, 0, 0, 0, 0, 5) == M.MAV_RESULT_FAILED  # STABILIZE
    assert f.ap.set_mode(1, GUIDED, f.t) == M.MAV_RESULT_ACCEPTED
    assert f.cmd(M.MAV_CMD_NAV_TAKEOFF, 0, 0, 0, 0, 0, 0, -1) == M.MAV_RESULT_FAILED  # not upwards
    assert f.cmd(M.MAV_CMD_NAV_TAKEOFF, 0, 0, 0, 0, 0, 0, 5) == M.MAV_RESULT_ACCEPTED
    assert f.cmd(M.MAV_CMD_NAV_TAKEOFF, 0, 0, 0, 0, 0, 0, 5) == M.MAV_RESULT_ACCEPTED  # retransmission
    f.run(1.0)
    assert f.ap.landed_state == M.MAV_LANDED_STATE_TAKEOFF
    assert f.run(12.0, until=lambda: f.ap.landed_state == M.MAV_LANDED_STATE_IN_AIR)
    f.run(3.0)
    assert -f.pos[2] == pytest.approx(5.0, abs=0.2)
    f.run(1.0)
    assert f.cmd(M.MAV_CMD_NAV_TAKEOFF, 0, 0, 0, 0, 0, 0, 8) == M.MAV_RESULT_FAILED  # already flying


def test_ardupilot_guided_velocity_expires_after_guid_timeout():
    f = Flight("ardupilot")
    f.ap_takeoff()
    stop = f.stream_velocity((2.0, 0.0, 0.0), hz=5.0)
    f.run(4.0)
    assert f.vel[0] == pytest.approx(2.0, abs=0.3)
    last = stop.state["next"] - 0.2
    stop()
    f.run(2.5)
    assert f.vel[0] > 1.5  # still flying the old target
    assert f.run(2.0, until=lambda: f.event_seen("expired"))
    assert f.t - last == pytest.approx(3.0, abs=0.05)  # GUID_TIMEOUT
    f.run(4.0)
    x_stop = f.pos[0]
    f.run(3.0)
    assert math.hypot(*f.vel) < 0.15 and abs(f.pos[0] - x_stop) < 0.3  # stopped and holding


def test_ardupilot_position_target_is_held_and_frames_7_8_9_are_offsets():
    f = Flight("ardupilot")
    f.ap_takeoff()
    assert f.ap.position_target_local_ned(POS_ONLY, 1, 8.0, 0, -5.0, 0, 0, 0, 0, 0, 0, 0, 0, f.t)
    f.run(12.0)
    assert f.pos[0] == pytest.approx(8.0, abs=0.3)  # held without refreshing
    start, yaw = f.pos, f.sim.state().yaw_rad
    assert f.ap.position_target_local_ned(POS_ONLY, 9, 0, 4.0, 0, 0, 0, 0, 0, 0, 0, 0, 0, f.t)  # 4 m right
    f.run(8.0)
    expect = (start[0] - 4.0 * math.sin(yaw), start[1] + 4.0 * math.cos(yaw))
    assert math.hypot(f.pos[0] - expect[0], f.pos[1] - expect[1]) < 0.4
    start = f.pos
    assert f.ap.position_target_local_ned(POS_ONLY, 7, -3.0, 0, 0, 0, 0, 0, 0, 0, 0, 0, 0, f.t)  # 3 m south
    f.run(8.0)
    assert f.pos[0] == pytest.approx(start[0] - 3.0, abs=0.3) and f.pos[1] == pytest.approx(start[1], abs=0.3)
    assert not f.ap.position_target_local_ned(POS_ONLY, 12, 0, 0, 0, 0, 0, 0, 0, 0, 0, 0, 0, f.t)


def test_ardupilot_mode_change_early_in_init_is_overwritten_by_stabilize():
    f = Flight("ardupilot", boot_s=4.0)
    assert f.ap.set_mode(1, GUIDED, 0.0) == M.MAV_RESULT_ACCEPTED
    assert f.ap.mode_name == "GUIDED"
    f.run(1.5)
    assert f.ap.mode_name == "STABILIZE"
    assert f.ap.set_mode(1, GUIDED, f.t) == M.MAV_RESULT_FAILED  # requires position until EKF ready
    assert f.texts_with("requires position")
    f.run(3.0)
    assert f.ap.set_mode(1, GUIDED, f.t) == M.MAV_RESULT_ACCEPTED


def test_ardupilot_land_disarms_and_stays_in_land():
    f = Flight("ardupilot")
    f.ap_takeoff(3.0)
    assert f.cmd(M.MAV_CMD_NAV_LAND) == M.MAV_RESULT_ACCEPTED
    assert f.ap.mode_name == "LAND"
    assert f.run(20.0, until=lambda: not f.ap.armed)
    assert f.ap.mode_name == "LAND" and f.ap.heartbeat.custom_mode == 9
    assert -f.pos[2] < 0.05


# --------------------------------------------------------------------------------------------- RTL
@pytest.mark.parametrize("personality", ["px4", "ardupilot"])
def test_rtl_returns_home_and_lands(personality):
    if personality == "px4":
        f = Flight("px4", RTL_RETURN_ALT=8.0, RTL_DESCEND_ALT=4.0)
        f.px4_takeoff()
        f.stream_velocity((4.0, 3.0, 0.0))
        f.run(0.3)
        f.ap.set_mode(1, OFFBOARD, f.t)
        f.run(5.0)
        f.hooks.clear()
    else:
        f = Flight("ardupilot", RTL_ALT=800, RTL_LOIT_TIME=1000)
        f.ap_takeoff(4.0)
        f.ap.position_target_local_ned(POS_ONLY, 1, 15.0, 12.0, -4.0, 0, 0, 0, 0, 0, 0, 0, 0, f.t)
        f.run(10.0)
    away = f.pos
    assert math.hypot(*away[:2]) > 12.0
    assert f.cmd(M.MAV_CMD_NAV_RETURN_TO_LAUNCH) == M.MAV_RESULT_ACCEPTED
    max_alt = [0.0]
    f.hooks.append(lambda t: max_alt.__setitem__(0, max(max_alt[0], -f.pos[2])))
    assert f.run(60.0, until=lambda: not f.ap.armed)
    assert math.hypot(*f.pos[:2]) < 0.5 and -f.pos[2] < 0.05
    assert max_alt[0] > 7.0  # climbed to the return altitude
    # PX4 returns to the mode the user chose before RTL (UserModeIntention); ArduCopter stays in RTL
    assert f.ap.mode_name == ("OFFBOARD" if personality == "px4" else "RTL")


# --------------------------------------------------------------------------------------------- GCS link
def test_px4_gcs_loss_failsafe_when_enabled_and_off_by_default():
    for act, expect in ((0, None), (2, "AUTO.RTL")):
        f = Flight("px4", NAV_DLL_ACT=act, COM_DL_LOSS_T=5, COM_FAIL_ACT_T=0, RTL_RETURN_ALT=5, RTL_DESCEND_ALT=3)
        hb = {"on": True}
        f.hooks.append(lambda t, f=f, hb=hb: f.ap.gcs_heartbeat(255, t) if hb["on"] and abs(t % 1.0) < 1e-6 else None)
        f.px4_takeoff()
        hb["on"] = False
        f.run(4.5)
        assert not f.texts_with("Connection to ground station lost")  # COM_DL_LOSS_T = 5 s
        f.run(2.5)
        assert f.texts_with("Connection to ground station lost")
        if expect is None:
            assert f.ap.mode_name == "AUTO.LOITER" and not f.ap.in_failsafe
        else:
            assert f.ap.mode_name == expect and f.ap.in_failsafe
            assert any("failsafe: gcs" in e for e in f.events)


def test_px4_arming_denied_without_gcs_when_dll_action_enabled():
    f = Flight("px4", NAV_DLL_ACT=2)
    f.run(0.5)
    assert f.arm() == M.MAV_RESULT_TEMPORARILY_REJECTED
    assert f.texts_with("ground control station")
    f.ap.gcs_heartbeat(255, f.t)
    assert f.arm() == M.MAV_RESULT_ACCEPTED


def test_ardupilot_gcs_failsafe_counts_only_sysid_mygcs():
    f = Flight("ardupilot", FS_GCS_ENABLE=1, FS_GCS_TIMEOUT=3, RTL_ALT=600)
    beat = {"sysid": 255}
    f.hooks.append(lambda t: f.ap.gcs_heartbeat(beat["sysid"], t) if abs(t % 1.0) < 1e-6 else None)
    f.ap_takeoff()
    beat["sysid"] = 245  # another GCS: does not refresh SYSID_MYGCS's timer
    assert f.run(5.0, until=lambda: f.ap.mode_name == "RTL")
    assert f.ap.in_failsafe and f.texts_with("GCS Failsafe")
    beat["sysid"] = 255
    assert f.run(2.0, until=lambda: not f.ap.in_failsafe)
    assert f.texts_with("GCS Failsafe Cleared")
    g = Flight("ardupilot")  # FS_GCS_ENABLE 0 by default
    g.ap.gcs_heartbeat(255, 0.0)
    g.ap_takeoff()
    g.run(8.0)
    assert g.ap.mode_name == "GUIDED" and not g.ap.in_failsafe


# --------------------------------------------------------------------------------------------- fence, battery
def test_px4_geofence_breach_holds_with_statustext():
    f = Flight("px4", GF_MAX_HOR_DIST=10.0, GF_ACTION=2)
    f.px4_takeoff()
    f.stream_velocity((3.0, 0.0, 0.0))
    f.run(0.3)
    f.ap.set_mode(1, OFFBOARD, f.t)
    assert f.run(10.0, until=lambda: f.ap.fence_breached)
    f.run(0.1)
    assert f.ap.mode_name == "AUTO.LOITER" and f.texts_with("Maximum distance from home reached")
    f.run(3.0)
    assert math.hypot(*f.vel) < 0.3 and f.pos[0] < 14.0


def test_ardupilot_fence_breach_rtl():
    f = Flight("ardupilot", FENCE_ENABLE=1, FENCE_ALT_MAX=10.0, RTL_ALT=600)
    f.ap_takeoff(4.0)
    f.ap.position_target_local_ned(POS_ONLY, 1, 0, 0, -15.0, 0, 0, 0, 0, 0, 0, 0, 0, f.t)
    assert f.run(15.0, until=lambda: f.ap.mode_name == "RTL")
    assert f.ap.fence_breached and f.texts_with("Fence Breached")


def test_battery_drains_and_sags_under_load():
    f = Flight("px4")
    f.run(0.5)
    v_idle, _a, pct0, _mah = f.ap.battery
    assert 16.0 < v_idle <= 16.8 and pct0 == pytest.approx(100.0, abs=0.1)
    f.px4_takeoff()
    v_hover, a_hover, pct1, mah1 = f.ap.battery
    assert a_hover > 5.0 and v_hover < v_idle - 0.05  # sag under hover current
    f.run(60.0)
    v2, _a2, pct2, mah2 = f.ap.battery
    assert mah2 > mah1 + 60.0 and pct2 < pct1 and v2 < v_hover


def test_home_and_coordinate_conversions_round_trip():
    f = Flight("px4")
    lat, lon, alt = f.ap.home
    assert (lat, lon, alt) == pytest.approx((47.397742, 8.545594, 488.0))
    g = f.ap.local_to_global(100.0, -50.0, -10.0)
    assert g[2] == pytest.approx(498.0)
    back = f.ap.global_to_local(g[0] * 1e7, g[1] * 1e7, g[2])
    assert back == pytest.approx((100.0, -50.0, -10.0), abs=0.02)
    assert f.ap.local_to_global((0.0, 0.0, 0.0)) == pytest.approx((lat, lon, alt))


def test_px4_global_int_setpoint_frames():
    f = Flight("px4")
    f.px4_takeoff()
    lat, lon, _alt = f.ap.local_to_global(6.0, 0.0, 0.0)
    assert not f.ap.position_target_global_int(
        0xDF8, 3, int(lat * 1e7), int(lon * 1e7), 4.0, 0, 0, 0, 0, 0, 0, 0, 0, f.t
    )
    assert f.texts_with("coordinate frame 3")

    def hook(t):
        f.ap.position_target_global_int(0xDF8, 6, int(lat * 1e7), int(lon * 1e7), 4.0, 0, 0, 0, 0, 0, 0, 0, 0, t)

    f.hooks.append(hook)
    f.run(0.2)
    assert f.ap.set_mode(1, OFFBOARD, f.t) == M.MAV_RESULT_ACCEPTED
    f.run(8.0)
    assert f.pos[0] == pytest.approx(6.0, abs=0.3) and -f.pos[2] == pytest.approx(4.0, abs=0.2)
    echo = f.ap.position_target
    assert echo is not None and echo.frame == 1 and echo.pos_ned_m[0] == pytest.approx(6.0, abs=0.05)


def test_px4_reposition_flies_to_the_point_in_hold():
    f = Flight("px4")
    f.px4_takeoff()
    lat, lon, alt = f.ap.local_to_global(-8.0, 6.0, -4.0)
    r = f.ap.command_int(
        M.MAV_CMD_DO_REPOSITION, M.MAV_FRAME_GLOBAL_INT, -1, 1, 0, NAN, int(lat * 1e7), int(lon * 1e7), alt, now_s=f.t
    )
    assert r == M.MAV_RESULT_ACCEPTED and f.ap.mode_name == "AUTO.LOITER"
    f.run(12.0)
    assert f.pos == pytest.approx((-8.0, 6.0, -4.0), abs=0.3)


def test_ardupilot_guided_target_during_takeoff_replaces_the_climb():
    f = Flight("ardupilot")
    f.run(0.5)
    f.ap.set_mode(1, GUIDED, f.t)
    f.arm()
    assert f.cmd(M.MAV_CMD_NAV_TAKEOFF, 0, 0, 0, 0, 0, 0, 10) == M.MAV_RESULT_ACCEPTED
    f.run(1.0)
    assert f.ap.position_target_local_ned(POS_ONLY, 1, 3.0, 0, -2.0, 0, 0, 0, 0, 0, 0, 0, 0, f.t)
    f.run(8.0)
    assert f.pos == pytest.approx((3.0, 0.0, -2.0), abs=0.3)  # never climbed to 10 m
    assert f.event_seen("takeoff abandoned")


def test_ardupilot_arming_refused_in_modes_that_cannot_arm():
    f = Flight("ardupilot")
    f.run(0.5)
    assert f.ap.set_mode(1, RTL, f.t) == M.MAV_RESULT_ACCEPTED
    assert f.arm() == M.MAV_RESULT_FAILED and f.texts_with("Mode not armable")
    assert f.ap.set_mode(1, LOITER, f.t) == M.MAV_RESULT_ACCEPTED
    assert f.arm() == M.MAV_RESULT_ACCEPTED
    assert f.ap.set_mode(1, 3, f.t) == M.MAV_RESULT_FAILED  # AUTO without a mission


# --------------------------------------------------------------------------------------------- robustness
_weird = st.sampled_from([0.0, 1.0, -1.0, 2.5, 21196.0, 1e9, -1e9, NAN, math.inf, -math.inf, 3.4e38, 6.0, 4.0])
_floats = st.one_of(_weird, st.floats(-1e4, 1e4, allow_nan=False))
_commands = st.sampled_from([400, 22, 21, 20, 17, 176, 178, 179, 185, 192, 300, 34, 115, 31337])
_action = st.one_of(
    st.tuples(st.just("cmd"), _commands, st.lists(_floats, min_size=7, max_size=7)),
    st.tuples(
        st.just("int"),
        _commands,
        st.integers(0, 21),
        st.lists(_floats, min_size=4, max_size=4),
        st.integers(-(2**31), 2**31 - 1),
        st.integers(-(2**31), 2**31 - 1),
        _floats,
    ),
    st.tuples(
        st.just("mode"),
        st.integers(0, 255),
        st.one_of(st.integers(0, 2**32 - 1), st.sampled_from([OFFBOARD, HOLD, POSCTL, 4, 5, 6, 9])),
    ),
    st.tuples(
        st.just("sp"),
        st.integers(0, 4095),
        st.sampled_from([0, 1, 7, 8, 9, 12, 21]),
        st.lists(_floats, min_size=11, max_size=11),
    ),
    st.tuples(
        st.just("gsp"),
        st.integers(0, 4095),
        st.sampled_from([0, 3, 5, 6, 10, 11, 1]),
        st.integers(-(2**31), 2**31 - 1),
        st.integers(-(2**31), 2**31 - 1),
        st.lists(_floats, min_size=9, max_size=9),
    ),
    st.tuples(st.just("hb"), st.sampled_from([255, 245, 1])),
    st.tuples(st.just("wait"), st.floats(0.0, 3.0)),
)


@settings(max_examples=40, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(personality=st.sampled_from(["px4", "ardupilot"]), actions=st.lists(_action, min_size=1, max_size=25))
def test_property_any_input_sequence_keeps_the_autopilot_consistent(personality, actions):
    f = Flight(personality)
    f.run(0.4)
    valid_results = {0, 1, 2, 3, 4, 5, None}
    for a in actions:
        kind = a[0]
        if kind == "cmd":
            assert f.ap.command_long(a[1], *a[2], now_s=f.t) in valid_results
        elif kind == "int":
            assert f.ap.command_int(a[1], a[2], *a[3], a[4], a[5], a[6], now_s=f.t) in valid_results
        elif kind == "mode":
            assert f.ap.set_mode(a[1], a[2], f.t) in valid_results
        elif kind == "sp":
            assert f.ap.position_target_local_ned(a[1], a[2], *a[3], f.t) in (True, False)
        elif kind == "gsp":
            assert f.ap.position_target_global_int(a[1], a[2], a[3], a[4], *a[5], f.t) in (True, False)
        elif kind == "hb":
            f.ap.gcs_heartbeat(a[1], f.t)
        else:
            f.run(a[1])
        f.run(0.04)
        hb = f.ap.heartbeat
        assert 0 <= hb.base_mode <= 255 and 0 <= hb.custom_mode < 2**32 and 0 <= hb.system_status <= 8
        assert bool(hb.base_mode & 128) == f.ap.armed == f.sim.motors_armed
        assert f.ap.landed_state in (1, 2, 3, 4)
        assert all(math.isfinite(v) for v in f.ap.battery)
        assert all(math.isfinite(v) for v in f.pos + f.vel)
        for sev, text in f.ap.pop_statustexts():
            assert 0 <= sev <= 7 and isinstance(text, str) and text
    f.run(2.0)
    assert all(math.isfinite(v) for v in f.pos)


def test_ardupilot_gcs_failsafe_on_the_ground_disarms_and_blocks_arming_until_the_gcs_is_back():
    f = Flight("ardupilot", FS_GCS_ENABLE=1, FS_GCS_TIMEOUT=2)
    f.ap.gcs_heartbeat(255, 0.0)
    f.run(0.5)
    f.ap.gcs_heartbeat(255, f.t)
    assert f.arm() == M.MAV_RESULT_ACCEPTED
    assert f.run(3.0, until=lambda: not f.ap.armed)
    assert f.texts_with("GCS Failsafe - Disarming") and f.ap.in_failsafe
    assert f.arm() == M.MAV_RESULT_FAILED and f.texts_with("PreArm: GCS failsafe on")
    f.ap.gcs_heartbeat(255, f.t)
    assert not f.ap.in_failsafe and f.texts_with("GCS Failsafe Cleared")
    assert f.arm() == M.MAV_RESULT_ACCEPTED
