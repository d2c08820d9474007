"""The mock's mode machine: `MockAutopilot`, the flow both personalities share.

Owns: the vehicle clock as the inputs carry it, the STATUSTEXT and event queues, armed / landed / took-off
state, the current and the user's mode and how a mode request is judged and entered, arming and disarming,
the land detector's consequences, the home position, the parameter -> `sim.limits` / `sim.gains` mapping,
the setpoint the simulator flies (and its POSITION_TARGET echo), and the composition of its parts: a
`FirmwarePersonality` (every PX4 / ArduCopter difference), `Failsafes`, `Navigator`, `Commands`,
`BatteryModel`, `LocalFrame` and the simulated RC transmitter (`RcTransmitter`, `rc`). Must not: branch
on the personality (ask `self.firmware`), open sockets, use asyncio or read a clock.

Attributes without an underscore are shared with the package's other modules; code outside the package uses
the documented read-outs and inputs.

Size (~590 lines, over the ~500 guideline): this is the autopilot's one face to the endpoint — every read-out
the telemetry encodes and every input a MAVLink message delivers — plus the mode machine they share; what
differs per firmware, the failsafes, command handling and navigation already live in sibling modules.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import replace

from pymavlink.dialects.v20 import ardupilotmega as M

from sitl_mock.autopilot.battery import Battery, BatteryModel
from sitl_mock.autopilot.commands import Commands
from sitl_mock.autopilot.failsafes import Failsafes
from sitl_mock.autopilot.geodesy import LocalFrame
from sitl_mock.autopilot.geofence import UploadedFence
from sitl_mock.autopilot.navigation import Navigator
from sitl_mock.autopilot.personality import FirmwarePersonality, PersonalityOptions
from sitl_mock.autopilot.personality_ardupilot import ArduCopterPersonality
from sitl_mock.autopilot.personality_px4 import Px4Personality
from sitl_mock.autopilot.rc import RcTransmitter
from sitl_mock.autopilot.shared import (
    ACCEPTED,
    ALWAYS_HEALTHY,
    AXIS_BITS,
    ESTIMATOR_ALL_OK,
    ESTIMATOR_INIT,
    LOGIC_HZ,
    POS_IGNORE,
    SENSORS_PRESENT,
    SEV_CRITICAL,
    SEV_INFO,
    YAW,
    YAW_RATE,
    Heartbeat,
    PositionTargetEcho,
    fin,
    nan3,
)
from sitl_mock.control import Target
from sitl_mock.params import ParamTable, Personality

STATUSTEXT_REPEAT_S = 1.0

_PERSONALITIES: dict[Personality, type[FirmwarePersonality]] = {
    Personality.PX4: Px4Personality,
    Personality.ARDUPILOT: ArduCopterPersonality,
}

_GLOBAL_RELATIVE_FRAMES = {
    M.MAV_FRAME_GLOBAL_RELATIVE_ALT_INT,
    M.MAV_FRAME_GLOBAL_RELATIVE_ALT,
    M.MAV_FRAME_GLOBAL_TERRAIN_ALT_INT,
    M.MAV_FRAME_GLOBAL_TERRAIN_ALT,
}


class MockAutopilot:
    """PX4 or ArduCopter mode logic on top of a `Simulator`; see the package docstring.

    `boot_s`: vehicle seconds from boot until the estimator is valid and arming is possible (default: PX4
    2.5 s, real SITL ~2-5 s; ArduPilot 4 s, real SITL ~40 s at 1x). `ap_mode_reset_s`: ArduPilot only — a
    mode set during this first part of the init is acknowledged and then overwritten by INITIAL_MODE when
    the init ends (real quirk); default a quarter of `boot_s`, 0 disables. `offboard_min_stream_s`: PX4
    only — how long setpoints must already have been streaming before OFFBOARD is accepted (real PX4 only
    checks freshness against COM_OF_LOSS_T, so the default is 0: one fresh setpoint suffices).
    `px4_no_rc_fallback`: PX4 only — where an offboard loss with COM_OBL_RC_ACT Position/Altitude/Stabilized
    goes without RC. Default Hold; PX4's Failsafe::checkModeFallback would go on to Return when Position
    cannot run (no manual control), so "AUTO.RTL" is the stricter imitation.
    """

    def __init__(
        self,
        personality: Personality | str,
        sim,
        params: ParamTable | None = None,
        home_lat_lon_alt: tuple[float, float, float] = (47.397742, 8.545594, 488.0),
        boot_s: float | None = None,
        *,
        ap_mode_reset_s: float | None = None,
        offboard_min_stream_s: float = 0.0,
        px4_no_rc_fallback: str = "AUTO.LOITER",
        sysid: int = 1,
    ) -> None:
        self.personality = Personality.parse(personality)
        self.sim = sim
        self.params = params if params is not None else ParamTable(self.personality)
        if self.params.personality is not self.personality:
            raise ValueError(
                f"parameter table is {self.params.personality.value}, autopilot is {self.personality.value}"
            )
        lat, lon, alt = (float(v) for v in home_lat_lon_alt)
        if not (-90.0 <= lat <= 90.0 and -180.0 <= lon <= 180.0 and math.isfinite(alt)):
            raise ValueError(f"home must be lat,lon,alt with |lat|<=90, |lon|<=180, got {home_lat_lon_alt!r}")
        self.origin_lat_lon_alt = (lat, lon, alt)
        self.frame = LocalFrame(lat, lon, alt)
        firmware_cls = _PERSONALITIES[self.personality]
        self.boot_s = float(boot_s) if boot_s is not None else firmware_cls.default_boot_s
        if not self.boot_s >= 0.0:
            raise ValueError(f"boot_s must be >= 0, got {boot_s!r}")
        options = PersonalityOptions(
            ap_mode_reset_s=0.25 * self.boot_s if ap_mode_reset_s is None else float(ap_mode_reset_s),
            offboard_min_stream_s=float(offboard_min_stream_s),
            px4_no_rc_fallback=px4_no_rc_fallback,
        )
        self.sysid = int(sysid)

        self._t0: float | None = None  # first now_s seen = boot
        self._now = 0.0
        self._next_logic_s = -math.inf
        self._last_logic_s: float | None = None
        self._statustexts: list[tuple[int, str]] = []
        self._text_last: dict[str, float] = {}
        self._events: list[str] = []

        self.armed = False
        self.armed_at_s = 0.0
        self.took_off = False
        self.landed = True
        self.landed_since_s = 0.0
        self.cruise_override_m_s: float | None = None  # DO_CHANGE_SPEED
        # Home is known from boot (the boot position; the real ones set it when the estimator converges, a
        # few seconds later) and is moved to the vehicle's position at every arming, as both real ones do.
        self.home_local: tuple[float, float, float] = (0.0, 0.0, 0.0)
        self.uploaded_fence = UploadedFence()  # the fence uploaded with the mission protocol (local NE)
        self._target: Target | None = None
        self._echo: PositionTargetEcho | None = None
        self._battery_dt = 0.0
        self.battery_model = BatteryModel()
        self.failsafes = Failsafes(self)
        self.nav = Navigator(self)
        self.firmware = firmware_cls(self, options)
        self.commands = Commands(self)
        self.mode: str = self.firmware.boot_mode
        self.user_mode: str = self.mode  # the user's intention (a PX4 failsafe may fly another mode)
        self.rc = RcTransmitter(self)  # the safety pilot's transmitter (off until used)

        self.params.subscribe(self._on_param)
        self._apply_limits()
        self._show_gains()
        self._update_battery(0.0)

    # ===================================================================================== basic read-outs
    @property
    def mode_name(self) -> str:
        return self.mode

    @property
    def custom_mode(self) -> int:
        return self.firmware.custom_mode(self.mode)

    @property
    def in_failsafe(self) -> bool:
        return self.failsafes.reason is not None

    @property
    def fence_breached(self) -> bool:
        return self.failsafes.fence_breached

    @property
    def heartbeat(self) -> Heartbeat:
        """HEARTBEAT fields as the real firmware fills them (mavlink-notes §1)."""
        return self.firmware.heartbeat()

    @property
    def landed_state(self) -> int:
        """MAV_LANDED_STATE: 1 on ground, 2 in air, 3 taking off, 4 landing."""
        takeoff = self.nav.takeoff
        if self.landed and not (takeoff is not None and takeoff.climbing):
            return M.MAV_LANDED_STATE_ON_GROUND
        if takeoff is not None:
            return M.MAV_LANDED_STATE_TAKEOFF
        if self.nav.landing:
            return M.MAV_LANDED_STATE_LANDING
        return M.MAV_LANDED_STATE_IN_AIR

    def time_boot_ms(self, now_s: float) -> int:
        self._see(now_s)
        return int((now_s - (self._t0 or 0.0)) * 1000.0) & 0xFFFFFFFF

    def uptime_s(self, now_s: float) -> float:
        """Vehicle seconds since boot (the first input seen)."""
        return now_s - self._t0  # type: ignore[operator]  # _see() set _t0 at the first input

    def estimate_valid(self, now_s: float) -> bool:
        """Estimator has converged (position, velocity, heading): GPS fix, home, arming possible."""
        self._see(now_s)
        return self.uptime_s(now_s) >= self.boot_s

    def prearm_ok(self, now_s: float) -> bool:
        return not self.firmware.arm_denial(now_s)

    @property
    def sensors_present(self) -> int:
        return SENSORS_PRESENT

    @property
    def sensors_enabled(self) -> int:
        return SENSORS_PRESENT

    def sensors_health(self, now_s: float | None = None) -> int:
        """SYS_STATUS onboard_control_sensors_health (GPS/AHRS once the estimate is valid, PREARM once armable)."""
        now = self._now if now_s is None else now_s
        h = ALWAYS_HEALTHY
        if self.estimate_valid(now):
            h |= M.MAV_SYS_STATUS_SENSOR_GPS | M.MAV_SYS_STATUS_AHRS
        if self.firmware.battery_level() < 2:
            h |= M.MAV_SYS_STATUS_SENSOR_BATTERY
        if self.armed or self.prearm_ok(now):
            h |= M.MAV_SYS_STATUS_PREARM_CHECK
        return h

    def estimator_flags(self, now_s: float | None = None) -> int:
        """ESTIMATOR_STATUS / EKF_STATUS_REPORT flags (same bit values)."""
        now = self._now if now_s is None else now_s
        self._see(now)
        age = self.uptime_s(now)
        if age >= self.boot_s:
            return ESTIMATOR_ALL_OK
        if age >= 0.2 * self.boot_s:
            return ESTIMATOR_INIT
        return self.firmware.ekf_uninitialised_flags

    @property
    def battery(self) -> Battery:
        """(voltage V, current A, remaining %, consumed mAh) of the 4S LiPo model."""
        return self.battery_model.state

    @property
    def home(self) -> tuple[float, float, float]:
        """Home (lat deg, lon deg, alt m AMSL); its local NED position is `home_local_ned_m`."""
        return self.local_to_global(self.home_local)

    @property
    def home_local_ned_m(self) -> tuple[float, float, float]:
        return self.home_local

    @property
    def position_target(self) -> PositionTargetEcho | None:
        """What the position controller flies now (None when disarmed / idle on the ground)."""
        return self._echo

    def pop_statustexts(self) -> Sequence[tuple[int, str]]:
        """The queued STATUSTEXTs, oldest first, and an empty queue (asked once per physics step: no new list
        when there is nothing)."""
        out = self._statustexts
        if not out:
            return ()
        self._statustexts = []
        return out

    def pop_events(self) -> Sequence[str]:
        out = self._events
        if not out:
            return ()
        self._events = []
        return out

    def local_to_global(
        self, n: float | Sequence[float], e: float | None = None, d: float | None = None
    ) -> tuple[float, float, float]:
        """Local NED (m, origin = the boot position) -> (lat deg, lon deg, alt m AMSL); PX4's azimuthal
        equidistant projection. Accepts `(n, e, d)` or one 3-sequence."""
        return self.frame.to_global(n, e, d)

    def set_uploaded_fence(self, fence: UploadedFence) -> None:
        """The fence of a completed `mission_type` FENCE upload (empty: cleared); the personalities enforce it."""
        self.uploaded_fence = fence
        self.event(f"fence uploaded: {len(fence.areas)} area(s)")

    def global_to_local(self, lat_int: float, lon_int: float, alt_m: float) -> tuple[float, float, float]:
        """(lat deg*1e7, lon deg*1e7, alt m AMSL) -> local NED m."""
        return self.frame.to_local(lat_int, lon_int, alt_m)

    # ===================================================================================== MAVLink inputs
    def gcs_heartbeat(self, sysid: int, now_s: float) -> None:
        """A GCS heartbeat (PX4: any GCS; ArduPilot counts only SYSID_MYGCS, also for other GCS traffic)."""
        self._see(now_s)
        self.failsafes.gcs_heard(sysid, now_s)

    def command_long(
        self,
        command: int,
        p1: float = 0.0,
        p2: float = 0.0,
        p3: float = 0.0,
        p4: float = 0.0,
        p5: float = 0.0,
        p6: float = 0.0,
        p7: float = 0.0,
        now_s: float = 0.0,
    ) -> int | None:
        """A COMMAND_LONG; returns the MAV_RESULT or None if it is not a flight command."""
        self._see(now_s)
        return self.commands.handle(int(command), None, (p1, p2, p3, p4, p5, p6, p7), now_s)

    def command_int(
        self,
        command: int,
        frame: int,
        p1: float = 0.0,
        p2: float = 0.0,
        p3: float = 0.0,
        p4: float = 0.0,
        x: int = 0,
        y: int = 0,
        z: float = 0.0,
        now_s: float = 0.0,
    ) -> int | None:
        """A COMMAND_INT (x/y = lat/lon deg*1e7 in global frames); MAV_RESULT or None if not a flight command."""
        self._see(now_s)
        return self.commands.handle(int(command), int(frame), (p1, p2, p3, p4, x, y, z), now_s)

    def set_mode(self, base_mode: int, custom_mode: int, now_s: float) -> int:
        """SET_MODE message (and DO_SET_MODE, packed); returns the MAV_RESULT."""
        self._see(now_s)
        return self.firmware.set_mode(int(base_mode), int(custom_mode) & 0xFFFFFFFF, now_s)

    def position_target_local_ned(
        self,
        type_mask: int,
        frame: int,
        x: float,
        y: float,
        z: float,
        vx: float,
        vy: float,
        vz: float,
        afx: float,
        afy: float,
        afz: float,
        yaw: float,
        yaw_rate: float,
        now_s: float,
    ) -> bool:
        """SET_POSITION_TARGET_LOCAL_NED (target ids already checked); False = rejected/ignored."""
        self._see(now_s)
        return self.firmware.local_setpoint(
            int(type_mask), int(frame), (x, y, z), (vx, vy, vz), (afx, afy, afz), yaw, yaw_rate, now_s
        )

    def position_target_global_int(
        self,
        type_mask: int,
        frame: int,
        lat_int: int,
        lon_int: int,
        alt: float,
        vx: float,
        vy: float,
        vz: float,
        afx: float,
        afy: float,
        afz: float,
        yaw: float,
        yaw_rate: float,
        now_s: float,
    ) -> bool:
        """SET_POSITION_TARGET_GLOBAL_INT: converted to local NED, then handled like frame LOCAL_NED."""
        self._see(now_s)
        type_mask, frame = int(type_mask), int(frame)
        if not self.firmware.accepts_global_frame(frame):
            return False
        pos = nan3()
        if (type_mask & POS_IGNORE) != POS_IGNORE:
            if not (fin(lat_int) and fin(lon_int) and fin(alt)) or abs(lat_int) > 9e8 or abs(lon_int) > 1.8e9:
                return self.firmware.invalid_setpoint("SET_POSITION_TARGET_GLOBAL_INT")
            n, e, d = self.global_to_local(lat_int, lon_int, alt)
            if frame in _GLOBAL_RELATIVE_FRAMES:
                d = self.home_local[2] - float(alt)
            pos = (n, e, d)
        return self.position_target_local_ned(
            type_mask, M.MAV_FRAME_LOCAL_NED, *pos, vx, vy, vz, afx, afy, afz, yaw, yaw_rate, now_s
        )

    # ============================================================================================ tick
    def tick(self, now_s: float) -> None:
        """Advance the mode logic to `now_s` (cheap between logic steps; call it before every sim step)."""
        if self._t0 is None:
            self._see(now_s)
        self._now = now_s  # what _see would leave (it only moves _now forward; a tick sets it)
        if now_s < self._next_logic_s:
            return
        self._next_logic_s = now_s + 1.0 / LOGIC_HZ - 1e-9
        dt = 0.0 if self._last_logic_s is None else max(0.0, min(0.5, now_s - self._last_logic_s))
        self._last_logic_s = now_s
        st = self.sim.state()
        self._battery_dt += dt
        if self._battery_dt >= 0.1:  # battery model at 10 Hz
            self._update_battery(self._battery_dt)
            self._battery_dt = 0.0
        self.firmware.update_init(now_s)
        self._update_land_detector(now_s, st)
        if self.armed:
            self.failsafes.check(now_s, st)
            self._auto_disarm(now_s)
        self.rc.update(now_s, st)
        self._fly(now_s, dt, st)

    # ========================================================================== shared with the parts
    def state(self):
        return self.sim.state()

    def text(self, severity: int, text: str) -> None:
        """Queue a STATUSTEXT (an identical one at most once per STATUSTEXT_REPEAT_S)."""
        last = self._text_last.get(text)
        if last is not None and self._now - last < STATUSTEXT_REPEAT_S:
            return
        if len(self._text_last) > 256:
            self._text_last = {k: v for k, v in self._text_last.items() if self._now - v < STATUSTEXT_REPEAT_S}
        self._text_last[text] = self._now
        self._statustexts.append((int(severity), text[:200]))

    def event(self, line: str) -> None:
        self._events.append(line)

    def cruise_xy(self) -> float:
        if self.cruise_override_m_s is not None:
            return self.cruise_override_m_s
        return self.firmware.cruise_xy()

    # -------------------------------------------------------------------------------------------- modes
    def request_mode(self, name: str, now_s: float, why: str) -> int:
        """A mode change asked for by a command: judged by the personality, then entered."""
        fw = self.firmware
        if name == self.mode and not fw.failsafe_overrides_mode():
            return ACCEPTED
        refusal = fw.mode_refusal(name, now_s)
        if refusal:
            return fw.refuse_mode(name, refusal)
        if self.mode == fw.land_mode and self.armed and not self.landed and name != fw.land_mode:
            self.event(f"mode change to {name} while landing (accepted)")
        fw.on_mode_accepted(name)
        self.set_mode_now(name, now_s, why, user=True)
        return ACCEPTED

    def set_mode_now(self, name: str, now_s: float, why: str, user: bool = False) -> None:
        """Enter `name` (`user`: it is also the user's intention, not a failsafe's)."""
        old = self.mode
        if user:
            self.user_mode = name
            self.firmware.on_user_mode(name)
        self.mode = name
        if old != name:
            self.event(f"mode {old} -> {name} ({why})")
        self._apply_limits()
        self._enter_behaviour(name, now_s, self.state())

    def _enter_behaviour(self, mode: str, now_s: float, st) -> None:
        """Reset the state the new mode flies from (hold point, legs, ...)."""
        self.nav.reset(st, keep_takeoff=self.firmware.keeps_takeoff(mode))
        self.firmware.enter_mode(mode, now_s, st)
        self.nav.goto = None

    # ----------------------------------------------------------------------------------------- arming
    def arm(self, now_s: float, force: bool) -> int:
        if self.armed:
            return ACCEPTED
        if not force:
            reason = self.firmware.arm_denial(now_s)
            if reason:
                self.text(SEV_CRITICAL, reason)
                return self.firmware.arm_refused_result
        st = self.state()
        self.armed = True
        self.sim.motors_armed = True
        self.armed_at_s = now_s
        self.took_off = not self.sim.landed
        self.landed_since_s = now_s
        # PX4 and ArduPilot set home at arming (current position, on the ground).
        if self.sim.landed:
            self.home_local = tuple(float(v) for v in st.pos_ned_m)  # type: ignore[assignment]  # pos_ned_m is a 3-vector
        self.text(SEV_INFO, self.firmware.armed_text)
        self.event(f"armed in {self.mode}{' (forced)' if force else ''}")
        self._enter_behaviour(self.mode, now_s, st)
        return ACCEPTED

    def disarm(self, now_s: float, reason: str, force: bool = False) -> int:
        if not self.armed:
            return ACCEPTED
        fw = self.firmware
        in_air = not (self.sim.landed or self.sim.on_ground)
        if not force and in_air:
            return fw.refuse_disarm()
        self.armed = False
        self.sim.motors_armed = False
        self.sim.set_target(None)
        self._target = None
        self._echo = None
        self.nav.takeoff = None
        fs = self.failsafes
        fs.battery_warned = min(fs.battery_warned, fw.battery_level())
        self.text(SEV_INFO, fw.disarmed_text(reason))
        self.event(f"disarmed ({reason}{', forced in the air' if force and in_air else ''}) in {self.mode}")
        if fs.reason is not None and not fw.failsafe_outlives_disarm(fs.reason):
            fs.clear("disarmed")
        fw.after_disarm(now_s)
        return ACCEPTED

    def _auto_disarm(self, now_s: float) -> None:
        if not self.landed:
            return
        self.firmware.auto_disarm(now_s, now_s - max(self.landed_since_s, self.armed_at_s))

    # ---------------------------------------------------------------------------------- land detection
    def _update_land_detector(self, now_s: float, st) -> None:
        landed = bool(self.sim.landed)
        if landed == self.landed:
            return
        self.landed = landed
        fw = self.firmware
        if landed:
            self.landed_since_s = now_s
            if self.took_off:
                fw.on_touchdown()
            if self.armed and self.took_off:
                if fw.landing_detected_text:
                    self.text(SEV_INFO, fw.landing_detected_text)
                self.event(f"landed at ({st.pos_ned_m[0]:.1f}, {st.pos_ned_m[1]:.1f}) m")
        elif self.armed:
            if not self.took_off and fw.takeoff_detected_text:
                self.text(SEV_INFO, fw.takeoff_detected_text)
            self.took_off = True
            self.event("took off")

    # ------------------------------------------------------------------------------------------ params
    def _on_param(self, name: str, value: float) -> None:
        self._apply_limits()
        self._apply_gain(name, value)

    def _apply_limits(self) -> None:
        """Parameters that shape the envelope -> `sim.limits` (for the current mode)."""
        lim = self.sim.limits
        new = self.firmware.limits(lim)
        if new != lim:
            self.sim.limits = new

    def _show_gains(self) -> None:
        """At boot the table shows the gains the simulator's cascade really flies (tuned for its airframe)."""
        g = self.sim.gains
        for name, field in self.firmware.gain_map.items():
            self.params.reset_value(name, getattr(g, field))
        self.params.reset_value(self.firmware.pitch_gain_param, g.att_p_rp)

    def _apply_gain(self, name: str, value: float) -> None:
        """A written gain parameter -> the matching `sim.gains` field (pitch shares roll's, as in the cascade)."""
        field = self.firmware.gain_map.get(name)
        if name == self.firmware.pitch_gain_param:
            field = "att_p_rp"
        g = self.sim.gains
        if field is not None and getattr(g, field) != value:
            self.sim.gains = replace(g, **{field: float(value)})

    # ----------------------------------------------------------------------------------------- internals
    def _see(self, now_s: float) -> None:
        if self._t0 is None:
            self._t0 = float(now_s)
            self.armed_at_s = float(now_s)
        if now_s > self._now:
            self._now = now_s

    def _update_battery(self, dt: float) -> None:
        motors_a = float(self.sim.current_a) if self.sim.motors_armed else 0.0
        self.battery_model.update(dt, motors_a, *self.firmware.battery_pack())

    # ------------------------------------------------------------------------------------------- flying
    def _fly(self, now_s: float, dt: float, st) -> None:
        if not self.armed:
            if self._target is not None or self.sim.target is not None:
                self.sim.set_target(None)
            self._target = None
            self._echo = None
            return
        self._set_target(self.rc.fly(self.firmware.target(now_s, dt, st), st), now_s)

    def _set_target(self, target: Target | None, now_s: float) -> None:
        if target == self._target and (target is not None or self.sim.target is None):
            return
        self.sim.set_target(target)
        self._target = target
        if target is None:
            self._echo = None
            return
        mask = 0
        for vec, bs in zip((target.pos_ned_m, target.vel_ned_m_s, target.acc_ned_m_s2), AXIS_BITS):
            for v, b in zip(vec, bs):
                if math.isnan(v):
                    mask |= b
        if math.isnan(target.yaw_rad):
            mask |= YAW
        if math.isnan(target.yaw_rate_rad_s):
            mask |= YAW_RATE
        self._echo = PositionTargetEcho(
            now_s,
            mask,
            M.MAV_FRAME_LOCAL_NED,
            target.pos_ned_m,
            target.vel_ned_m_s,
            target.acc_ned_m_s2,
            target.yaw_rad,
            target.yaw_rate_rad_s,
        )
