"""The mock's ArduCopter personality: mode_*.cpp, events.cpp and GCS_Mavlink.cpp rules as the mode machine asks.

Owns: the HEARTBEAT flags and boot status, the INITIAL_MODE reset after init, mode-change and arming /
disarming rules and their STATUSTEXTs, do_user_takeoff, the GUIDED mode (through `ArduGuided`), the
failsafes' actions (FS_GCS_ENABLE with SYSID_MYGCS, FENCE_*, BATT_FS_LOW_ACT), DISARM_DELAY, and the
WPNAV_* / LAND_* / RTL_* parameters that shape the flight. Must not: touch the shared flow (mode changes go
through `ap.request_mode` / `ap.set_mode_now`, failsafes through `ap.failsafes`) or talk MAVLink.
"""

from __future__ import annotations

import math
from collections.abc import Mapping
from dataclasses import replace
from typing import ClassVar

from pymavlink.dialects.v20 import ardupilotmega as M

from sitl_mock.autopilot.ardupilot_guided import ArduGuided
from sitl_mock.autopilot.ardupilot_modes import (
    AP_MODES,
    ARMABLE,
    BY_NUMBER,
    FLOWN,
    GUIDED_FLAG_MODES,
    REQUIRES_POSITION,
    USER_TAKEOFF,
    ArduMode,
)
from sitl_mock.autopilot.navigation import RtlPhase, RtlProfile
from sitl_mock.autopilot.personality import CommandHandler, FirmwarePersonality, PersonalityOptions
from sitl_mock.autopilot.shared import (
    ACCEPTED,
    DENIED,
    FAILED,
    NAN,
    SEV_CRITICAL,
    SEV_WARNING,
    UNSUPPORTED,
    FailsafeReason,
    Heartbeat,
    fin,
    nan3,
)
from sitl_mock.control import Limits, Target
from sitl_mock.params import Personality

_A = ArduMode
_AMSL_FRAMES = {M.MAV_FRAME_GLOBAL_INT, M.MAV_FRAME_GLOBAL}
_REL_FRAMES = {
    M.MAV_FRAME_GLOBAL_RELATIVE_ALT_INT,
    M.MAV_FRAME_GLOBAL_RELATIVE_ALT,
    M.MAV_FRAME_GLOBAL_TERRAIN_ALT_INT,
    M.MAV_FRAME_GLOBAL_TERRAIN_ALT,
}
_BATTERY_CELLS = 4
_BATTERY_R_CELL_OHM = 0.005
_TAKEOFF_RAMP_S = 1.0
_TAKEOFF_ACCEPTANCE_M = 0.1


class ArduCopterPersonality(FirmwarePersonality):
    """ArduCopter 4.6-4.7. `options.ap_mode_reset_s` applies."""

    kind = Personality.ARDUPILOT
    default_boot_s = 4.0
    boot_mode = _A.STABILIZE
    land_mode = _A.LAND
    loiter_mode = _A.LOITER
    ekf_uninitialised_flags = M.EKF_UNINITIALIZED
    gcs_lost_until_heard = False
    arm_refused_result = FAILED
    armed_text = "Arming motors"
    gain_map: ClassVar[Mapping[str, str]] = {
        "PSC_POSXY_P": "pos_p_xy",
        "PSC_POSZ_P": "pos_p_z",
        "PSC_VELXY_P": "vel_p_xy",
        "PSC_VELXY_I": "vel_i_xy",
        "PSC_VELXY_D": "vel_d_xy",
        "PSC_VELZ_P": "vel_p_z",
        "PSC_VELZ_I": "vel_i_z",
        "ATC_ANG_RLL_P": "att_p_rp",
        "ATC_ANG_YAW_P": "att_p_yaw",
    }
    pitch_gain_param = "ATC_ANG_PIT_P"

    def __init__(self, ap, options: PersonalityOptions) -> None:
        super().__init__(ap, options)
        self.mode_reset_s = options.ap_mode_reset_s
        self.init_done = False
        self.mode_set_during_init = False
        self.guided = ArduGuided(ap)
        self.takeoff_started = False  # land_complete cleared by a takeoff

    # ---------------------------------------------------------------------------------------- modes
    def custom_mode(self, mode: str) -> int:
        return AP_MODES[mode]

    def heartbeat(self) -> Heartbeat:
        ap = self.ap
        base = (
            M.MAV_MODE_FLAG_STABILIZE_ENABLED
            | M.MAV_MODE_FLAG_MANUAL_INPUT_ENABLED
            | M.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED
        )
        if ap.mode in GUIDED_FLAG_MODES:
            base |= M.MAV_MODE_FLAG_GUIDED_ENABLED
        if ap.armed:
            base |= M.MAV_MODE_FLAG_SAFETY_ARMED
        if not self.init_done:
            status = M.MAV_STATE_BOOT
        elif ap.in_failsafe:
            status = M.MAV_STATE_CRITICAL
        elif ap.landed:
            status = M.MAV_STATE_STANDBY
        else:
            status = M.MAV_STATE_ACTIVE
        return Heartbeat(M.MAV_TYPE_QUADROTOR, M.MAV_AUTOPILOT_ARDUPILOTMEGA, base, ap.custom_mode, status)

    def set_mode(self, base_mode: int, custom_mode: int, now_s: float) -> int:
        if not base_mode & M.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED:
            return UNSUPPORTED
        mode = BY_NUMBER.get(custom_mode)
        if mode is None:
            return FAILED
        return self.ap.request_mode(mode, now_s, "command")

    def custom_mode_of_command(self, p2: float, p3: float) -> int:
        return int(p2) if fin(p2) else -1

    def mode_refusal(self, mode: str, now_s: float) -> str | None:
        if mode not in FLOWN:
            if mode == _A.AUTO:
                return "Mode change to AUTO failed: no mission"
            return f"Mode change to {mode} failed: not supported by the mock"
        if self.init_done and mode in REQUIRES_POSITION and not self.ap.estimate_valid(now_s):
            return f"Mode change to {mode} failed: requires position"
        return None

    def refuse_mode(self, mode: str, refusal: str) -> int:
        self.ap.text(SEV_WARNING, refusal)
        return FAILED

    def on_mode_accepted(self, mode: str) -> None:
        if not self.init_done:
            self.mode_set_during_init = True

    def enter_mode(self, mode: str, now_s: float, st) -> None:
        if mode == _A.LAND:
            self.ap.nav.start_land()
        elif mode == _A.RTL:
            self.ap.nav.start_rtl(st)
        elif mode == _A.GUIDED:
            self.guided.setpoint = None

    def update_init(self, now_s: float) -> None:
        """A mode set during the first part of the init is overwritten by INITIAL_MODE when it ends (real quirk)."""
        if self.init_done:
            return
        ap = self.ap
        if ap.uptime_s(now_s) >= self.mode_reset_s:
            self.init_done = True
            initial = BY_NUMBER.get(int(self._p("INITIAL_MODE")), _A.STABILIZE)
            if self.mode_set_during_init and ap.mode != initial and not ap.armed:
                ap.set_mode_now(initial, now_s, "init finished (INITIAL_MODE)")

    def target(self, now_s: float, dt: float, st) -> Target | None:
        ap, nav = self.ap, self.ap.nav
        mode = ap.mode
        if nav.takeoff is not None and (mode in USER_TAKEOFF or mode == _A.ALT_HOLD):
            tgt = nav.takeoff_target(dt, st)
            to = nav.finish_takeoff(st)
            if to is not None:
                nav.hold_at(to)
                self.guided.hold(nav.hold_pos, to.yaw, now_s)  # type: ignore[arg-type]  # hold_at() just set hold_pos
                ap.event("takeoff complete")
            return tgt
        if mode == _A.LAND:
            return nav.land_target(st)
        if mode == _A.RTL:
            return nav.rtl_target(now_s, dt, st)
        if ap.landed and not self.takeoff_started:
            return None  # GUIDED/LOITER/STABILIZE on the ground: idle until takeoff
        if mode in (_A.LOITER, _A.POSHOLD, _A.BRAKE):
            return nav.hold_target(dt)
        if mode in (_A.STABILIZE, _A.ALT_HOLD):
            # Sticks centred: level (no horizontal acceleration), hold the climb rate at zero.
            return Target(nan3(), (NAN, NAN, 0.0), (0.0, 0.0, NAN), NAN, NAN)
        if mode == _A.GUIDED:
            return self.guided.target(now_s, st, dt)
        return nav.hold_target(dt)

    # ----------------------------------------------------------------------------------- parameters
    def limits(self, lim: Limits) -> Limits:
        p = self._p
        speed = p("LOIT_SPEED") if self.ap.mode == _A.LOITER else p("WPNAV_SPEED")
        return replace(
            lim,
            max_vel_xy_m_s=speed / 100.0,
            max_vel_up_m_s=p("WPNAV_SPEED_UP") / 100.0,
            max_vel_down_m_s=p("WPNAV_SPEED_DN") / 100.0,
            max_tilt_rad=math.radians(p("ANGLE_MAX") / 100.0),
            max_acc_xy_m_s2=p("WPNAV_ACCEL") / 100.0,
            max_yaw_rate_rad_s=math.radians(p("ATC_SLEW_YAW") / 100.0),
        )

    def cruise_xy(self) -> float:
        rtl = self._p("RTL_SPEED")
        return (rtl if rtl > 0 and self.ap.nav.rtl is not None else self._p("WPNAV_SPEED")) / 100.0

    def auto_accel_xy(self) -> float:
        return self._p("WPNAV_ACCEL") / 100.0

    def takeoff_ramp_s(self) -> float:
        return _TAKEOFF_RAMP_S

    def takeoff_acceptance_m(self) -> float:
        return _TAKEOFF_ACCEPTANCE_M

    def land_descent_speed(self, height_m: float) -> float:
        p = self._p
        high = p("LAND_SPEED_HIGH") / 100.0 or p("WPNAV_SPEED_DN") / 100.0
        return high if height_m > p("LAND_ALT_LOW") / 100.0 else p("LAND_SPEED") / 100.0

    def rtl_profile(self, dist_m: float, alt_now_m: float) -> RtlProfile:
        p = self._p
        rtl_alt = p("RTL_ALT") / 100.0
        ret_alt = alt_now_m if rtl_alt <= 0 else rtl_alt
        slope = p("RTL_CONE_SLOPE")
        if slope >= 0.5:
            ret_alt = max(alt_now_m, min(ret_alt, max(dist_m * slope, alt_now_m + 2.5)))
        ret_alt = max(ret_alt, alt_now_m + p("RTL_CLIMB_MIN") / 100.0)
        final = p("RTL_ALT_FINAL") / 100.0
        return RtlProfile(
            ret_alt,
            final if final > 0 else ret_alt,
            p("RTL_LOIT_TIME") / 1000.0,
            p("WPNAV_SPEED_UP") / 100.0,
            p("WPNAV_SPEED_DN") / 100.0,
        )

    def rtl_lands_after_loiter(self) -> bool:
        return not self._p("RTL_ALT_FINAL") > 0  # ArduCopter: hover at RTL_ALT_FINAL

    # -------------------------------------------------------------------------------------- arming
    def arm_denial(self, now_s: float) -> str | None:
        ap = self.ap
        if not ap.estimate_valid(now_s):
            return (
                "PreArm: AHRS: waiting for home"
                if ap.uptime_s(now_s) > 0.5 * ap.boot_s
                else "PreArm: EKF3 waiting for GPS config data"
            )
        if ap.failsafes.reason == FailsafeReason.GCS:
            return "PreArm: GCS failsafe on"
        if ap.in_failsafe:
            return "Arm: failsafe active"
        if ap.mode not in ARMABLE:
            return "Arm: Mode not armable"
        if self.battery_level() >= 2:
            return "PreArm: Battery 1 below critical voltage"
        return None

    def refuse_disarm(self) -> int:
        return FAILED

    def disarmed_text(self, reason: str) -> str:
        return "Disarming motors"

    def failsafe_outlives_disarm(self, reason: FailsafeReason) -> bool:
        return reason == FailsafeReason.GCS  # failsafe.gcs stays until the GCS is heard

    def after_disarm(self, now_s: float) -> None:
        self.takeoff_started = False

    def auto_disarm(self, now_s: float, landed_for_s: float) -> None:
        # LAND (and RTL's final descent) disarm as soon as the land detector fires; otherwise DISARM_DELAY
        # seconds landed (Copter::auto_disarm_check).
        ap, nav = self.ap, self.ap.nav
        landing = ap.mode == _A.LAND or (ap.mode == _A.RTL and nav.rtl is not None and nav.rtl.phase == RtlPhase.LAND)
        if landing and ap.took_off:
            ap.disarm(now_s, "landed")
            return
        if nav.takeoff is not None and nav.takeoff.climbing:
            return
        delay = self._p("DISARM_DELAY")
        if delay > 0 and landed_for_s >= delay:
            ap.disarm(now_s, "auto disarm")

    def on_touchdown(self) -> None:
        self.takeoff_started = False  # land_complete again

    # ----------------------------------------------------------------------------------- failsafes
    def failsafe_action(self, mode: str, now_s: float, deferrable: bool) -> None:
        self.ap.set_mode_now(mode, now_s, f"failsafe {self.ap.failsafes.reason}", user=True)

    def counts_gcs(self, sysid: int) -> bool:
        return int(sysid) == int(self._p("SYSID_MYGCS"))  # only SYSID_MYGCS, also for other GCS traffic

    def gcs_timeout_s(self) -> float:
        return self._p("FS_GCS_TIMEOUT")

    def on_gcs_lost(self, now_s: float) -> None:
        ap, fs = self.ap, self.ap.failsafes
        act = int(self._p("FS_GCS_ENABLE"))
        if act == 0 or fs.reason is not None:
            return
        if ap.landed:
            ap.text(SEV_WARNING, "GCS Failsafe - Disarming")
            fs.reason = FailsafeReason.GCS
            ap.disarm(now_s, "GCS failsafe", force=True)
            return
        ap.text(SEV_WARNING, "GCS Failsafe")
        fs.enter(FailsafeReason.GCS, _A.LAND if act in (4, 5, 7) else _A.RTL, now_s)

    def on_gcs_regained(self, now_s: float) -> None:
        fs = self.ap.failsafes
        if fs.reason == FailsafeReason.GCS:
            self.ap.text(SEV_WARNING, "GCS Failsafe Cleared")
            fs.clear("GCS heartbeat back")

    def fence_breach(self, dist_m: float, height_m: float, pos_ne_m: tuple[float, float]) -> str | None:
        p = self._p
        if p("FENCE_ENABLE") >= 1:
            ftype = int(p("FENCE_TYPE"))
            if ftype & 2 and dist_m > p("FENCE_RADIUS"):
                return "Fence Breached: circle"
            if ftype & 1 and height_m > p("FENCE_ALT_MAX"):
                return "Fence Breached: max altitude"
            # FENCE_TYPE 4 (polygon): the uploaded inclusion/exclusion areas (AC_PolyFence_loader: inside every
            # inclusion area)
            if ftype & 4 and (kind := self.ap.uploaded_fence.breached(*pos_ne_m, any_inclusion=False)) is not None:
                return f"Fence Breached: {kind}"
        return None

    def on_fence_breach(self, breach: str, now_s: float) -> None:
        act = int(self._p("FENCE_ACTION"))
        if act == 0:
            self.ap.event(f"fence breached ({breach}), report only")
            return
        mode = {1: _A.RTL, 2: _A.LAND, 3: _A.RTL, 4: _A.BRAKE, 5: _A.RTL}.get(act, _A.RTL)
        if self.ap.mode != mode:
            self.ap.failsafes.enter(FailsafeReason.FENCE, mode, now_s)

    def battery_pack(self) -> tuple[int, float, float]:
        return _BATTERY_CELLS, self._p("BATT_CAPACITY"), _BATTERY_R_CELL_OHM

    def battery_level(self) -> int:
        v = self.ap.battery.voltage_v
        crt, low = self._p("BATT_CRT_VOLT"), self._p("BATT_LOW_VOLT")
        if crt > 0 and v < crt:
            return 2
        if low > 0 and v < low:
            return 1
        return 0

    def on_battery_level(self, level: int, now_s: float) -> None:
        v = self.ap.battery.voltage_v
        self.ap.text(
            SEV_CRITICAL,
            f"Battery 1 is {'low' if level == 1 else 'critical'} {v:.2f}V used {self.ap.battery.consumed_mah:.0f} mAh",
        )
        act = int(self._p("BATT_FS_LOW_ACT"))
        if act in (1, 2, 3, 4):
            self.ap.failsafes.enter(FailsafeReason.BATTERY, _A.LAND if act == 1 else _A.RTL, now_s)

    # ----------------------------------------------------------------------------------- setpoints
    def local_setpoint(self, mask: int, frame: int, pos, vel, acc, yaw: float, yaw_rate: float, now_s: float) -> bool:
        return self.guided.accept(mask, frame, pos, vel, acc, yaw, yaw_rate, now_s)

    def accepts_global_frame(self, frame: int) -> bool:
        return frame in _AMSL_FRAMES or frame in _REL_FRAMES

    def invalid_setpoint(self, what: str) -> bool:
        return False

    # ------------------------------------------------------------------------------------ commands
    def extra_command_handlers(self) -> dict[int, CommandHandler]:
        return {
            M.MAV_CMD_DO_FENCE_ENABLE: self._cmd_fence_enable,
            M.MAV_CMD_CONDITION_YAW: self.guided.condition_yaw,
        }

    def cmd_takeoff(self, frame: int | None, p: tuple[float, ...], now_s: float) -> int:
        """Mode::do_user_takeoff: armed, landed, a mode with user takeoff, target above us."""
        ap = self.ap
        flags, alt = p[2], p[6]
        st = ap.state()
        if not fin(alt):
            return FAILED
        if not ap.armed:
            return FAILED
        must_navigate = not (fin(flags) and flags != 0)  # p3: horizontal navigation by pilot acceptable
        if ap.mode not in USER_TAKEOFF and not (ap.mode == _A.ALT_HOLD and not must_navigate):
            return FAILED
        if not ap.landed:
            return FAILED
        z_goal = ap.home_local[2] - alt
        if z_goal >= st.pos_ned_m[2]:
            return FAILED  # "can't takeoff downwards"
        ap.nav.start_takeoff(z_goal, NAN, st, speed=self._p("WPNAV_SPEED_UP") / 100.0)
        self.takeoff_started = True
        return ACCEPTED

    def cmd_land(self, frame: int | None, p: tuple[float, ...], now_s: float) -> int:
        return self.ap.request_mode(_A.LAND, now_s, "NAV_LAND")

    def cmd_return(self, frame: int | None, p: tuple[float, ...], now_s: float) -> int:
        return self.ap.request_mode(_A.RTL, now_s, "NAV_RETURN_TO_LAUNCH")

    def cmd_mission_start(self, frame: int | None, p: tuple[float, ...], now_s: float) -> int:
        return FAILED

    def _cmd_fence_enable(self, frame: int | None, p: tuple[float, ...], now_s: float) -> int:
        p1 = p[0]
        if fin(p1) and round(p1) in (0, 1):
            self.ap.params.set("FENCE_ENABLE", round(p1))
            return ACCEPTED
        return DENIED

    def reposition(
        self, change_mode: bool, goal: tuple[float, float, float], speed: float, yaw_deg: float, st, now_s: float
    ) -> int:
        ap = self.ap
        if ap.mode != _A.GUIDED:
            if not change_mode:
                return FAILED
            r = ap.request_mode(_A.GUIDED, now_s, "DO_REPOSITION")
            if r != ACCEPTED:
                return r
        self.guided.hold(goal, math.radians(yaw_deg) if fin(yaw_deg) else NAN, now_s)
        return ACCEPTED
