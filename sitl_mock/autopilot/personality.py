"""What a firmware personality decides: the interface `MockAutopilot` asks, once per difference.

Owns: `FirmwarePersonality`, the strategy interface the shared mode machine calls wherever PX4 and
ArduCopter differ (mode names and encodings, arming rules and texts, takeoff, landing and RTL numbers,
failsafe parameters and actions, offboard / guided setpoints, the commands only one of them knows), and
`PersonalityOptions`, the constructor knobs of the two. Must not: hold the shared flight state (that is the
autopilot's, its `Navigator`'s and its `Failsafes`') or duplicate the shared flow: a method here answers one
question or performs one personality-specific action.

Hooks with a default here are ones only one personality needs; the default is what the other one does.
"""

from __future__ import annotations

from abc import ABC, abstractmethod
from collections.abc import Callable, Mapping
from dataclasses import dataclass
from typing import TYPE_CHECKING, ClassVar

from pymavlink.dialects.v20 import ardupilotmega as M

from sitl_mock.autopilot.navigation import RtlProfile
from sitl_mock.autopilot.shared import FailsafeReason, Heartbeat
from sitl_mock.control import Limits, Target
from sitl_mock.params import Personality

if TYPE_CHECKING:
    from sitl_mock.autopilot.core import MockAutopilot

#: a COMMAND_LONG / COMMAND_INT handler: (frame or None for COMMAND_LONG, 7 float params, now_s) -> MAV_RESULT
CommandHandler = Callable[[int | None, tuple[float, ...], float], int | None]

PX4_NO_RC_FALLBACKS = ("AUTO.LOITER", "AUTO.RTL", "AUTO.LAND")


@dataclass(frozen=True, slots=True)
class PersonalityOptions:
    """`MockAutopilot`'s personality knobs (see its docstring); each personality reads its own."""

    ap_mode_reset_s: float
    offboard_min_stream_s: float
    px4_no_rc_fallback: str

    def __post_init__(self) -> None:
        if self.px4_no_rc_fallback not in PX4_NO_RC_FALLBACKS:
            raise ValueError(
                f"px4_no_rc_fallback must be AUTO.LOITER, AUTO.RTL or AUTO.LAND, got {self.px4_no_rc_fallback!r}"
            )


class FirmwarePersonality(ABC):
    """One autopilot's rules, bound to the `MockAutopilot` it decides for (it reads and drives `ap`)."""

    kind: ClassVar[Personality]
    default_boot_s: ClassVar[float]  # boot until the estimate is valid (arming possible)
    boot_mode: ClassVar[str]  # the mode at boot
    land_mode: ClassVar[str]
    loiter_mode: ClassVar[str]  # what NAV_LOITER_UNLIM asks for
    ekf_uninitialised_flags: ClassVar[int]  # ESTIMATOR_STATUS / EKF_STATUS_REPORT flags right after boot
    gcs_lost_until_heard: ClassVar[bool]  # a GCS never heard counts as lost (an arming check)
    arm_refused_result: ClassVar[int]
    armed_text: ClassVar[str]
    landing_detected_text: ClassVar[str | None] = None
    takeoff_detected_text: ClassVar[str | None] = None
    gain_map: ClassVar[Mapping[str, str]]  # gain parameter -> `Gains` field
    pitch_gain_param: ClassVar[str]  # pitch shares roll's gain in the cascade

    def __init__(self, ap: MockAutopilot, options: PersonalityOptions) -> None:
        self.ap = ap

    def _p(self, name: str) -> float:
        """The parameter `name`'s value now."""
        return self.ap.params.get(name)

    # ---------------------------------------------------------------------------------------- modes
    @abstractmethod
    def custom_mode(self, mode: str) -> int:
        """HEARTBEAT.custom_mode of `mode`."""

    @abstractmethod
    def heartbeat(self) -> Heartbeat: ...

    @abstractmethod
    def set_mode(self, base_mode: int, custom_mode: int, now_s: float) -> int:
        """A SET_MODE / DO_SET_MODE request, decoded and passed to `ap.request_mode`; the MAV_RESULT."""

    @abstractmethod
    def custom_mode_of_command(self, p2: float, p3: float) -> int:
        """DO_SET_MODE's param2/param3 as a custom_mode."""

    @abstractmethod
    def mode_refusal(self, mode: str, now_s: float) -> str | None:
        """Why switching to `mode` is refused now (the STATUSTEXT), or None."""

    @abstractmethod
    def refuse_mode(self, mode: str, refusal: str) -> int:
        """Tell the refusal (STATUSTEXTs); the MAV_RESULT."""

    def failsafe_overrides_mode(self) -> bool:
        """A failsafe flies another mode than the user's, so re-requesting the user's mode is a change."""
        return False

    @abstractmethod
    def on_mode_accepted(self, mode: str) -> None:
        """A requested mode is about to be entered."""

    def on_user_mode(self, mode: str) -> None:  # noqa: B027 - optional hook, no-op by default
        """The user's mode intention changed to `mode`."""

    def keeps_takeoff(self, mode: str) -> bool:
        """Entering `mode` continues a takeoff that is already set up."""
        return False

    @abstractmethod
    def enter_mode(self, mode: str, now_s: float, st) -> None:
        """Set up the legs `mode` flies (after `Navigator.reset`)."""

    @abstractmethod
    def target(self, now_s: float, dt: float, st) -> Target | None:
        """What the position controller flies now in the current mode (armed)."""

    def update_init(self, now_s: float) -> None:  # noqa: B027 - optional hook, no-op by default
        """Every logic step: the firmware's own initialisation after boot."""

    # ----------------------------------------------------------------------------------- parameters
    @abstractmethod
    def limits(self, lim: Limits) -> Limits:
        """The envelope the parameters give for the current mode."""

    @abstractmethod
    def cruise_xy(self) -> float:
        """Horizontal speed of automatic legs, m/s."""

    @abstractmethod
    def auto_accel_xy(self) -> float:
        """Horizontal acceleration of automatic legs and stopping points, m/s^2."""

    @abstractmethod
    def takeoff_ramp_s(self) -> float: ...

    @abstractmethod
    def takeoff_acceptance_m(self) -> float:
        """Vertical distance to the goal at which a takeoff is complete."""

    @abstractmethod
    def land_descent_speed(self, height_m: float) -> float: ...

    @abstractmethod
    def rtl_profile(self, dist_m: float, alt_now_m: float) -> RtlProfile: ...

    @abstractmethod
    def rtl_lands_after_loiter(self) -> bool: ...

    # -------------------------------------------------------------------------------------- arming
    @abstractmethod
    def arm_denial(self, now_s: float) -> str | None:
        """Why arming would be refused now (the STATUSTEXT), or None."""

    @abstractmethod
    def refuse_disarm(self) -> int:
        """Disarming in the air without force: STATUSTEXT and MAV_RESULT."""

    @abstractmethod
    def disarmed_text(self, reason: str) -> str: ...

    def failsafe_outlives_disarm(self, reason: FailsafeReason) -> bool:
        return False

    @abstractmethod
    def after_disarm(self, now_s: float) -> None: ...

    @abstractmethod
    def auto_disarm(self, now_s: float, landed_for_s: float) -> None:
        """Disarm if the vehicle has been landed long enough (armed, landed)."""

    def on_touchdown(self) -> None:  # noqa: B027 - optional hook, no-op by default
        """The land detector fired after a flight."""

    # ----------------------------------------------------------------------------------- failsafes
    @abstractmethod
    def failsafe_action(self, mode: str, now_s: float, deferrable: bool) -> None:
        """Fly a failsafe's `mode`."""

    def on_failsafe_cleared(self) -> None:  # noqa: B027 - optional hook, no-op by default
        """The active failsafe ended (its own follow-up state can go)."""

    def check_setpoint_loss(self, now_s: float) -> None:  # noqa: B027 - optional hook, no-op by default
        """The offboard-signal failsafe, if the firmware has one."""

    def run_deferred_failsafe(self, now_s: float) -> None:  # noqa: B027 - optional hook, no-op by default
        """A delayed failsafe action, if one is due."""

    def counts_gcs(self, sysid: int) -> bool:
        """A heartbeat from `sysid` counts as the GCS's."""
        return True

    @abstractmethod
    def gcs_timeout_s(self) -> float: ...

    @abstractmethod
    def on_gcs_lost(self, now_s: float) -> None: ...

    @abstractmethod
    def on_gcs_regained(self, now_s: float) -> None: ...

    @abstractmethod
    def fence_breach(self, dist_m: float, height_m: float, pos_ne_m: tuple[float, float]) -> str | None:
        """The breach (its STATUSTEXT) at this distance / height from home and local position (north, east:
        for the uploaded fence, `MockAutopilot.uploaded_fence`), or None."""

    @abstractmethod
    def on_fence_breach(self, breach: str, now_s: float) -> None: ...

    @abstractmethod
    def battery_pack(self) -> tuple[int, float, float]:
        """(cells, capacity mAh, internal resistance per cell ohm)."""

    @abstractmethod
    def battery_level(self) -> int:
        """0 ok, 1 low, 2 critical, 3 emergency."""

    @abstractmethod
    def on_battery_level(self, level: int, now_s: float) -> None:
        """The battery reached a worse `level` than warned about so far."""

    # ----------------------------------------------------------------------------------- setpoints
    @abstractmethod
    def local_setpoint(self, mask: int, frame: int, pos, vel, acc, yaw: float, yaw_rate: float, now_s: float) -> bool:
        """SET_POSITION_TARGET_LOCAL_NED (or a converted GLOBAL_INT one); False = rejected/ignored."""

    @abstractmethod
    def accepts_global_frame(self, frame: int) -> bool: ...

    @abstractmethod
    def invalid_setpoint(self, what: str) -> bool:
        """Report a setpoint with invalid values; False."""

    # ------------------------------------------------------------------------------------ commands
    def command_handlers(self) -> dict[int, CommandHandler]:
        """The commands handled differently (or only) by this firmware: the four each answers its own way,
        then `extra_command_handlers`."""
        return {
            M.MAV_CMD_NAV_TAKEOFF: self.cmd_takeoff,
            M.MAV_CMD_NAV_LAND: self.cmd_land,
            M.MAV_CMD_NAV_RETURN_TO_LAUNCH: self.cmd_return,
            M.MAV_CMD_MISSION_START: self.cmd_mission_start,
            **self.extra_command_handlers(),
        }

    def extra_command_handlers(self) -> dict[int, CommandHandler]:
        """The commands only this firmware knows."""
        return {}

    @abstractmethod
    def cmd_takeoff(self, frame: int | None, p: tuple[float, ...], now_s: float) -> int:
        """NAV_TAKEOFF (param4 yaw deg, param7 altitude m AMSL)."""

    @abstractmethod
    def cmd_land(self, frame: int | None, p: tuple[float, ...], now_s: float) -> int: ...

    @abstractmethod
    def cmd_return(self, frame: int | None, p: tuple[float, ...], now_s: float) -> int:
        """NAV_RETURN_TO_LAUNCH."""

    @abstractmethod
    def cmd_mission_start(self, frame: int | None, p: tuple[float, ...], now_s: float) -> int:
        """MISSION_START (the mock flies no missions)."""

    def on_bad_arm_param(self, p1: float) -> None:  # noqa: B027 - optional hook, no-op by default
        """ARM_DISARM with a param1 other than 0 / 1 (answered UNSUPPORTED)."""

    @abstractmethod
    def reposition(
        self, change_mode: bool, goal: tuple[float, float, float], speed: float, yaw_deg: float, st, now_s: float
    ) -> int:
        """DO_REPOSITION to local `goal`; the MAV_RESULT."""
