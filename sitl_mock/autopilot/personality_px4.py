"""The mock's PX4 personality: commander, navigator and mavlink_receiver rules as the mode machine asks them.

Owns: the HEARTBEAT flags, SET_MODE decoding, mode-change and arming/disarming rules and their
STATUSTEXTs, the failsafe framework's actions (NAV_DLL_ACT, GF_ACTION, COM_LOW_BAT_ACT, COM_FAIL_ACT_T
deferral, the nav state a failsafe forces, UserModeIntention after disarm), offboard control (through
`Px4Offboard`), NAV_TAKEOFF / LAND / RTL / DO_REPOSITION, and the MPC_* / RTL_* / BAT_* parameters that
shape the flight. Must not: touch the shared flow (mode changes go through
`ap.request_mode` / `ap.set_mode_now`, failsafes through `ap.failsafes`) or talk MAVLink.
"""

from __future__ import annotations

import math
from collections.abc import Mapping
from dataclasses import replace
from typing import ClassVar

from pymavlink.dialects.v20 import ardupilotmega as M

from sitl_mock.autopilot.navigation import RtlProfile
from sitl_mock.autopilot.personality import FirmwarePersonality, PersonalityOptions
from sitl_mock.autopilot.px4_modes import (
    BY_PAIR,
    FLOWN,
    HUMAN,
    MANUAL_MODES,
    NEED_POSITION,
    NOT_KEPT_AFTER_DISARM,
    PX4_MODES,
    Px4Mode,
    px4_custom_mode,
)
from sitl_mock.autopilot.px4_offboard import Px4Offboard
from sitl_mock.autopilot.shared import (
    ACCEPTED,
    DENIED,
    NAN,
    SEV_CRITICAL,
    SEV_INFO,
    SEV_WARNING,
    TEMPORARILY_REJECTED,
    FailsafeReason,
    Heartbeat,
    fin,
    nan3,
)
from sitl_mock.control import Limits, Target
from sitl_mock.params import Personality

_P = Px4Mode


class Px4Personality(FirmwarePersonality):
    """PX4 v1.15+ multicopter. `options.offboard_min_stream_s` and `options.px4_no_rc_fallback` apply."""

    kind = Personality.PX4
    default_boot_s = 2.5
    boot_mode = _P.POSCTL
    land_mode = _P.AUTO_LAND
    loiter_mode = _P.AUTO_LOITER
    ekf_uninitialised_flags = 0
    gcs_lost_until_heard = True  # PX4 starts "lost"; ArduPilot never fires for an unseen GCS
    arm_refused_result = TEMPORARILY_REJECTED
    armed_text = "Armed by external command"
    landing_detected_text = "Landing detected"
    takeoff_detected_text = "Takeoff detected"
    gain_map: ClassVar[Mapping[str, str]] = {
        "MPC_XY_P": "pos_p_xy",
        "MPC_Z_P": "pos_p_z",
        "MPC_XY_VEL_P_ACC": "vel_p_xy",
        "MPC_XY_VEL_I_ACC": "vel_i_xy",
        "MPC_XY_VEL_D_ACC": "vel_d_xy",
        "MPC_Z_VEL_P_ACC": "vel_p_z",
        "MPC_Z_VEL_I_ACC": "vel_i_z",
        "MPC_Z_VEL_D_ACC": "vel_d_z",
        "MC_ROLL_P": "att_p_rp",
        "MC_YAW_P": "att_p_yaw",
    }
    pitch_gain_param = "MC_PITCH_P"

    def __init__(self, ap, options: PersonalityOptions) -> None:
        super().__init__(ap, options)
        self.offboard = Px4Offboard(ap, options.offboard_min_stream_s, Px4Mode(options.px4_no_rc_fallback))
        self.mode_after_disarm: Px4Mode = self.boot_mode  # UserModeIntention after disarm
        self.fs_mode: Px4Mode | None = None  # nav state forced by a failsafe
        self.fs_pending: tuple[Px4Mode, float] | None = None  # (action mode, at_s) after COM_FAIL_ACT_T
        self.pending_takeoff: tuple[float, float] | None = None  # (z goal, yaw) of an accepted NAV_TAKEOFF

    # ---------------------------------------------------------------------------------------- modes
    def custom_mode(self, mode: str) -> int:
        return px4_custom_mode(*PX4_MODES[mode])

    def heartbeat(self) -> Heartbeat:
        ap = self.ap
        base = M.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED
        m = ap.mode
        if m in (_P.MANUAL, _P.ACRO):
            base |= M.MAV_MODE_FLAG_MANUAL_INPUT_ENABLED | (M.MAV_MODE_FLAG_STABILIZE_ENABLED if m == _P.MANUAL else 0)
        elif m in (_P.STABILIZED, _P.ALTCTL):
            base |= M.MAV_MODE_FLAG_MANUAL_INPUT_ENABLED | M.MAV_MODE_FLAG_STABILIZE_ENABLED
        elif m == _P.POSCTL:
            base |= (
                M.MAV_MODE_FLAG_MANUAL_INPUT_ENABLED
                | M.MAV_MODE_FLAG_STABILIZE_ENABLED
                | M.MAV_MODE_FLAG_GUIDED_ENABLED
            )
        else:
            base |= M.MAV_MODE_FLAG_AUTO_ENABLED | M.MAV_MODE_FLAG_STABILIZE_ENABLED | M.MAV_MODE_FLAG_GUIDED_ENABLED
        if ap.armed:
            base |= M.MAV_MODE_FLAG_SAFETY_ARMED
            status = M.MAV_STATE_CRITICAL if ap.in_failsafe else M.MAV_STATE_ACTIVE
        else:
            status = M.MAV_STATE_STANDBY
        return Heartbeat(M.MAV_TYPE_QUADROTOR, M.MAV_AUTOPILOT_PX4, base, ap.custom_mode, status)

    def set_mode(self, base_mode: int, custom_mode: int, now_s: float) -> int:
        ap = self.ap
        if not base_mode & M.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED:
            # PX4 maps bare base-mode flags: AUTO -> Mission, MANUAL_INPUT(+GUIDED) -> Position/Stab/Manual
            if base_mode & M.MAV_MODE_FLAG_AUTO_ENABLED:
                name = _P.AUTO_MISSION
            elif base_mode & M.MAV_MODE_FLAG_MANUAL_INPUT_ENABLED:
                name = (
                    _P.POSCTL
                    if base_mode & M.MAV_MODE_FLAG_GUIDED_ENABLED
                    else _P.STABILIZED
                    if base_mode & M.MAV_MODE_FLAG_STABILIZE_ENABLED
                    else _P.MANUAL
                )
            else:
                return ACCEPTED  # nothing requested (PX4 acks a no-op)
            return ap.request_mode(name, now_s, "command")
        main, sub = (custom_mode >> 16) & 0xFF, (custom_mode >> 24) & 0xFF
        if main == 4 and sub == 0:
            sub = 4  # AUTO without sub mode = Mission
        mode = BY_PAIR.get((main, sub))
        if mode is None:
            if main == 4:
                ap.text(SEV_CRITICAL, "Unsupported auto mode")
                return TEMPORARILY_REJECTED
            return ACCEPTED  # Commander: unknown main mode = no transition, ACCEPTED
        return ap.request_mode(mode, now_s, "command")

    def custom_mode_of_command(self, p2: float, p3: float) -> int:
        main = int(p2) if fin(p2) else 0
        sub = int(p3) if fin(p3) else 0
        return px4_custom_mode(main, sub)

    def mode_refusal(self, mode: str, now_s: float) -> str | None:
        if mode in MANUAL_MODES:
            return "No manual control input"
        if mode == _P.AUTO_MISSION:
            return "No valid mission available"
        if mode not in FLOWN:
            return f"{HUMAN.get(mode, mode)} mode is not supported by this vehicle"
        if mode == _P.OFFBOARD and not self.offboard.signal(now_s, for_switch=True):
            return "No offboard signal"
        if mode in NEED_POSITION and not self.ap.estimate_valid(now_s):
            return "No valid position estimate"
        return None

    def refuse_mode(self, mode: str, refusal: str) -> int:
        self.ap.text(SEV_CRITICAL, f"Switching to {HUMAN.get(mode, mode)} is currently not possible")
        self.ap.text(SEV_CRITICAL, refusal)
        return TEMPORARILY_REJECTED

    def failsafe_overrides_mode(self) -> bool:
        return self.fs_mode is not None

    def on_mode_accepted(self, mode: str) -> None:
        if self.ap.failsafes.reason is not None:
            self.ap.failsafes.clear(f"mode change to {mode}")  # PX4: failsafes clear on a mode change

    def on_user_mode(self, mode: str) -> None:
        if mode not in NOT_KEPT_AFTER_DISARM:
            self.mode_after_disarm = mode  # type: ignore[assignment]  # a PX4 mode is a Px4Mode (str enum)
        self.fs_mode = None

    def keeps_takeoff(self, mode: str) -> bool:
        return mode == _P.AUTO_TAKEOFF

    def enter_mode(self, mode: str, now_s: float, st) -> None:
        nav = self.ap.nav
        if mode == _P.AUTO_TAKEOFF and (nav.takeoff is None or nav.takeoff.climbing):
            default = (self.ap.home_local[2] - self._p("MIS_TAKEOFF_ALT"), NAN)
            z_goal, yaw = self.pending_takeoff or default
            self.pending_takeoff = None
            nav.start_takeoff(z_goal, yaw, st, speed=self._p("MPC_TKO_SPEED"))
        elif mode == _P.AUTO_LAND:
            nav.start_land()
        elif mode == _P.AUTO_RTL:
            nav.start_rtl(st)
        elif mode == _P.OFFBOARD:
            self.offboard.liftoff = None

    def target(self, now_s: float, dt: float, st) -> Target | None:
        ap, nav = self.ap, self.ap.nav
        mode = ap.mode
        if mode == _P.AUTO_TAKEOFF and nav.takeoff is not None:
            tgt = nav.takeoff_target(dt, st)
            to = nav.finish_takeoff(st)
            if to is not None:
                # COM_TAKEOFF_ACT 1 (Mission) needs a mission: without one PX4 holds, as with 0
                ap.set_mode_now(_P.AUTO_LOITER, now_s, "takeoff complete", user=True)
                nav.hold_at(to)
                return Target(nav.hold_pos, nan3(), nan3(), nav.hold_yaw, NAN)  # type: ignore[arg-type]  # hold_at() just set hold_pos
            return tgt
        if mode in (_P.POSCTL, _P.AUTO_LOITER, _P.AUTO_TAKEOFF):
            return nav.hold_target(dt)
        if mode == _P.AUTO_LAND:
            return nav.land_target(st)
        if mode == _P.AUTO_RTL:
            return nav.rtl_target(now_s, dt, st)
        if mode == _P.OFFBOARD:
            return self.offboard.target(now_s, st, dt)
        return nav.hold_target(dt)

    # ----------------------------------------------------------------------------------- parameters
    def limits(self, lim: Limits) -> Limits:
        p = self._p
        yaw_rate = p("MC_YAWRATE_MAX") if self.ap.mode == _P.OFFBOARD else p("MPC_YAWRAUTO_MAX")
        return replace(
            lim,
            max_vel_xy_m_s=p("MPC_XY_VEL_MAX"),
            max_vel_up_m_s=p("MPC_Z_VEL_MAX_UP"),
            max_vel_down_m_s=p("MPC_Z_VEL_MAX_DN"),
            max_tilt_rad=math.radians(p("MPC_TILTMAX_AIR")),
            max_acc_xy_m_s2=p("MPC_ACC_HOR_MAX"),
            max_yaw_rate_rad_s=math.radians(yaw_rate),
            max_acc_up_m_s2=p("MPC_ACC_UP_MAX"),
            max_acc_down_m_s2=p("MPC_ACC_DOWN_MAX"),
        )

    def cruise_xy(self) -> float:
        return min(self._p("MPC_XY_CRUISE"), self._p("MPC_XY_VEL_MAX"))

    def auto_accel_xy(self) -> float:
        return self._p("MPC_ACC_HOR")

    def takeoff_ramp_s(self) -> float:
        return self._p("MPC_TKO_RAMP_T")

    def takeoff_acceptance_m(self) -> float:
        return self._p("NAV_MC_ALT_RAD")

    def land_descent_speed(self, height_m: float) -> float:
        p = self._p
        v_max, v_land = p("MPC_Z_VEL_MAX_DN"), p("MPC_LAND_SPEED")
        a1, a2 = p("MPC_LAND_ALT1"), p("MPC_LAND_ALT2")
        if height_m > a1:
            return v_max
        if height_m > a2 and a1 > a2:
            return v_land + (v_max - v_land) * (height_m - a2) / (a1 - a2)
        return v_land

    def rtl_profile(self, dist_m: float, alt_now_m: float) -> RtlProfile:
        p = self._p
        ret_alt = p("RTL_RETURN_ALT")
        cone = p("RTL_CONE_ANG")
        if 0 < cone < 90:
            ret_alt = max(p("RTL_DESCEND_ALT"), min(ret_alt, dist_m / math.tan(math.radians(cone))))
        ret_alt = max(ret_alt, alt_now_m)
        return RtlProfile(
            ret_alt,
            min(p("RTL_DESCEND_ALT"), ret_alt),
            max(0.0, p("RTL_LAND_DELAY")),
            p("MPC_Z_V_AUTO_UP"),
            p("MPC_Z_V_AUTO_DN"),
        )

    def rtl_lands_after_loiter(self) -> bool:
        return not self._p("RTL_LAND_DELAY") < 0

    # -------------------------------------------------------------------------------------- arming
    def arm_denial(self, now_s: float) -> str | None:
        ap = self.ap
        if not ap.estimate_valid(now_s):
            return "Arming denied: heading estimate not stable"
        if ap.in_failsafe:
            return "Arming denied: failsafe active"
        if ap.mode == _P.OFFBOARD and not self.offboard.signal(now_s):
            return "Arming denied: no offboard signal"
        if int(self._p("NAV_DLL_ACT")) != 0 and ap.failsafes.gcs_connection_lost(now_s):
            return "Arming denied: no connection to the ground control station"
        if self.battery_level() >= 2:
            return "Arming denied: battery level critical"
        return None

    def refuse_disarm(self) -> int:
        self.ap.text(SEV_CRITICAL, "Disarming denied! Not landed")
        return TEMPORARILY_REJECTED

    def disarmed_text(self, reason: str) -> str:
        return f"Disarmed by {reason}"

    def after_disarm(self, now_s: float) -> None:
        self.offboard.liftoff = None
        self.fs_pending = None
        self.fs_mode = None
        back = self.mode_after_disarm
        if back != self.ap.mode:
            self.ap.set_mode_now(back, now_s, "after disarm", user=True)

    def auto_disarm(self, now_s: float, landed_for_s: float) -> None:
        ap = self.ap
        if ap.took_off:
            t = self._p("COM_DISARM_LAND")
            if t >= 0 and landed_for_s >= t:
                ap.disarm(now_s, "landing")
        else:
            t = self._p("COM_DISARM_PRFLT")
            climbing = ap.nav.takeoff is not None and ap.nav.takeoff.climbing
            if t > 0 and not climbing and landed_for_s >= t:
                ap.disarm(now_s, "auto preflight disarming")

    # ----------------------------------------------------------------------------------- failsafes
    def failsafe_action(self, mode: str, now_s: float, deferrable: bool) -> None:
        delay = self._p("COM_FAIL_ACT_T")
        if deferrable and mode != _P.AUTO_LOITER and delay > 0 and not self.ap.landed:
            self.fs_pending = (mode, now_s + delay)  # type: ignore[assignment]  # a PX4 mode is a Px4Mode (str enum)
            self._fly_failsafe_mode(_P.AUTO_LOITER, now_s)
            self.ap.text(SEV_CRITICAL, f"Failsafe activated: {HUMAN[mode]} in {delay:.0f} seconds")
        else:
            self._fly_failsafe_mode(mode, now_s)  # type: ignore[arg-type]  # a PX4 mode is a Px4Mode (str enum)

    def _fly_failsafe_mode(self, mode: Px4Mode, now_s: float) -> None:
        """The nav state a failsafe forces (the user's mode intention stays)."""
        self.fs_mode = mode
        if self.ap.mode != mode:
            self.ap.set_mode_now(mode, now_s, f"failsafe {self.ap.failsafes.reason}")

    def on_failsafe_cleared(self) -> None:
        self.fs_pending = None
        self.fs_mode = None

    def run_deferred_failsafe(self, now_s: float) -> None:
        if self.fs_pending is not None and now_s >= self.fs_pending[1]:
            mode = self.fs_pending[0]
            self.fs_pending = None
            self._fly_failsafe_mode(mode, now_s)

    def check_setpoint_loss(self, now_s: float) -> None:
        self.offboard.check_loss(now_s)

    def gcs_timeout_s(self) -> float:
        return self._p("COM_DL_LOSS_T")

    def on_gcs_lost(self, now_s: float) -> None:
        ap, fs = self.ap, self.ap.failsafes
        ap.text(SEV_CRITICAL, "Connection to ground station lost")
        act = int(self._p("NAV_DLL_ACT"))
        # Failsafe::fromNavDllOrRclActParam; ignored while landing (user mode AUTO.LAND)
        if act == 0 or fs.reason is not None or ap.user_mode == _P.AUTO_LAND:
            return
        mode = {1: _P.AUTO_LOITER, 2: _P.AUTO_RTL, 3: _P.AUTO_LAND}.get(act)
        ap.text(SEV_CRITICAL, "Failsafe activated: no connection to the ground control station")
        fs.enter(
            FailsafeReason.GCS,
            mode,
            now_s,
            clears_on_signal=act == 1,
            terminate=act == 5,
            disarm=act == 6,
            deferrable=True,
        )

    def on_gcs_regained(self, now_s: float) -> None:
        ap, fs = self.ap, self.ap.failsafes
        ap.text(SEV_INFO, "Data link regained")
        if fs.reason == FailsafeReason.GCS and fs.clears_on_signal:
            fs.clear("GCS heartbeat back")
            ap.set_mode_now(ap.user_mode, now_s, "data link regained")

    def fence_breach(self, dist_m: float, height_m: float, pos_ne_m: tuple[float, float]) -> str | None:
        r, h = self._p("GF_MAX_HOR_DIST"), self._p("GF_MAX_VER_DIST")
        if r > 0 and dist_m > r:
            return "Maximum distance from home reached"
        if h > 0 and height_m > h:
            return "Maximum altitude above home reached"
        # the uploaded inclusion/exclusion areas: inside any inclusion area is enough (navigator/geofence.cpp)
        if self.ap.uploaded_fence.breached(*pos_ne_m, any_inclusion=True) is not None:
            return "Geofence violated"
        return None

    def on_fence_breach(self, breach: str, now_s: float) -> None:
        ap, fs = self.ap, self.ap.failsafes
        act = int(self._p("GF_ACTION"))
        if act == 0 or act == 1:
            ap.event(f"geofence breached ({breach}), warning only")
            return
        mode = {2: _P.AUTO_LOITER, 3: _P.AUTO_RTL, 5: _P.AUTO_LAND}.get(act)
        if fs.reason is None or fs.reason == FailsafeReason.OFFBOARD:
            fs.clear("geofence")
            fs.enter(FailsafeReason.GEOFENCE, mode, now_s, terminate=act == 4)

    def battery_pack(self) -> tuple[int, float, float]:
        return int(self._p("BAT1_N_CELLS")), self._p("BAT1_CAPACITY"), max(0.0, self._p("BAT1_R_INTERNAL"))

    def battery_level(self) -> int:
        soc = self.ap.battery.remaining_pct / 100.0
        p = self._p
        if soc <= p("BAT_EMERGEN_THR"):
            return 3
        if soc <= p("BAT_CRIT_THR"):
            return 2
        if soc <= p("BAT_LOW_THR"):
            return 1
        return 0

    def on_battery_level(self, level: int, now_s: float) -> None:
        texts = {
            1: "Low battery level! Return advised",
            2: "Critical battery level!",
            3: "Emergency battery level! Landing",
        }
        self.ap.text(SEV_CRITICAL if level > 1 else SEV_WARNING, texts[level])
        act = int(self._p("COM_LOW_BAT_ACT"))
        if level >= 2 and act in (2, 3):
            mode = _P.AUTO_RTL if (act == 3 and level == 2) else _P.AUTO_LAND
            self.ap.failsafes.enter(FailsafeReason.BATTERY, mode, now_s, deferrable=True)

    # ----------------------------------------------------------------------------------- setpoints
    def local_setpoint(self, mask: int, frame: int, pos, vel, acc, yaw: float, yaw_rate: float, now_s: float) -> bool:
        return self.offboard.accept(mask, frame, pos, vel, acc, yaw, yaw_rate, now_s)

    def accepts_global_frame(self, frame: int) -> bool:
        return self.offboard.accepts_global_frame(frame)

    def invalid_setpoint(self, what: str) -> bool:
        return self.offboard.invalid(what)

    # ------------------------------------------------------------------------------------ commands
    def on_bad_arm_param(self, p1: float) -> None:
        self.ap.text(SEV_CRITICAL, f"Unsupported ARM_DISARM param: {p1:.3f}")

    def cmd_takeoff(self, frame: int | None, p: tuple[float, ...], now_s: float) -> int:
        ap = self.ap
        yaw_deg, alt = p[3], p[6]
        st = ap.state()
        if alt == alt and not fin(alt):
            return DENIED
        if ap.mode == _P.AUTO_TAKEOFF and ap.nav.takeoff is not None:
            return ACCEPTED  # already taking off (PX4 re-accepts)
        if self.mode_refusal(_P.AUTO_TAKEOFF, now_s):
            ap.text(SEV_CRITICAL, "Takeoff denied! Please disarm and retry")
            return TEMPORARILY_REJECTED
        z_min = ap.home_local[2] - self._p("MIS_TAKEOFF_ALT")
        z_goal = z_min if math.isnan(alt) else ap.origin_lat_lon_alt[2] - alt
        if z_goal > st.pos_ned_m[2] - 0.1 and not ap.landed:
            ap.text(SEV_CRITICAL, "Already higher than takeoff altitude")
            z_goal = st.pos_ned_m[2]
        elif z_goal > z_min:
            # navigator: the takeoff altitude is at least MIS_TAKEOFF_ALT above home
            ap.text(SEV_CRITICAL, f"Using minimum takeoff altitude: {self._p('MIS_TAKEOFF_ALT'):.2f} m")
            z_goal = z_min
        self.pending_takeoff = (z_goal, math.radians(yaw_deg) if fin(yaw_deg) else NAN)
        ap.set_mode_now(_P.AUTO_TAKEOFF, now_s, "NAV_TAKEOFF", user=True)
        if ap.failsafes.reason is not None:
            ap.failsafes.clear("takeoff")
        return ACCEPTED

    def cmd_land(self, frame: int | None, p: tuple[float, ...], now_s: float) -> int:
        r = self.ap.request_mode(_P.AUTO_LAND, now_s, "NAV_LAND")
        if r == ACCEPTED:
            self.ap.text(SEV_INFO, "Landing at current position")
        else:
            self.ap.text(SEV_CRITICAL, "Landing denied! Please land manually")
        return r

    def cmd_return(self, frame: int | None, p: tuple[float, ...], now_s: float) -> int:
        r = self.ap.request_mode(_P.AUTO_RTL, now_s, "NAV_RETURN_TO_LAUNCH")
        self.ap.text(
            SEV_INFO if r == ACCEPTED else SEV_CRITICAL,
            "Returning to launch" if r == ACCEPTED else "Return to launch denied",
        )
        return r

    def cmd_mission_start(self, frame: int | None, p: tuple[float, ...], now_s: float) -> int:
        self.ap.text(SEV_CRITICAL, "Mission start denied! No valid mission")
        return DENIED

    def reposition(
        self, change_mode: bool, goal: tuple[float, float, float], speed: float, yaw_deg: float, st, now_s: float
    ) -> int:
        ap = self.ap
        if change_mode and ap.mode != _P.AUTO_LOITER:
            r = ap.request_mode(_P.AUTO_LOITER, now_s, "DO_REPOSITION")
            if r != ACCEPTED:
                ap.text(SEV_CRITICAL, "Reposition command rejected")
                return r
        elif ap.mode != _P.AUTO_LOITER:
            return ACCEPTED  # PX4 acks, navigator ignores outside Hold
        speed_xy = speed if (fin(speed) and speed > 0) else ap.cruise_xy()
        ap.nav.start_goto(goal, speed_xy, math.radians(yaw_deg) if fin(yaw_deg) else NAN, st, self._p("MPC_ACC_HOR"))
        return ACCEPTED
