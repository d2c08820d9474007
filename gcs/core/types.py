"""Value types shared by every package: frozen, with units and frames in the field names.

Frames: NED is the local earth frame (x north, y east, z down, metres, origin = home). Times `t_s` are
seconds on the session clock (`asyncio.get_running_loop().time()`, see `gcs.core.clock`).
"""

from __future__ import annotations

import enum
from dataclasses import dataclass, field

Vec3 = tuple[float, float, float]


class Intent(str, enum.Enum):
    """What a BCI command asks for. The default vocabulary; adapters map labels onto these."""

    FORWARD = "forward"
    LEFT = "left"
    RIGHT = "right"
    UP = "up"
    DOWN = "down"
    HOVER = "hover"
    YAW_LEFT = "yaw_left"
    YAW_RIGHT = "yaw_right"
    LAND = "land"


class ControlMode(enum.StrEnum):
    """Who computes the setpoints (`controllers.shared.ControlLaw`): the autopilot's own position loop fed
    the reference, the fuzzy-PID assistant, fixed-gain PID, the brain alone, switching or blending the two."""

    BRAIN = "brain"
    AUTO = "auto"
    SHARED = "shared"
    BLEND = "blend"
    AUTOPILOT = "autopilot"
    FIXED = "fixed"


class AuthorityHolder(enum.StrEnum):
    """Who commands the vehicle: the brain pilot, the assistant, or a blend of both."""

    BRAIN = "brain"
    ASSISTANT = "assistant"
    BLEND = "blend"


DEFAULT_VOCABULARY: tuple[Intent, ...] = (
    Intent.FORWARD,
    Intent.LEFT,
    Intent.RIGHT,
    Intent.UP,
    Intent.DOWN,
    Intent.HOVER,
)


@dataclass(frozen=True, slots=True)
class BciCommand:
    """One decoded command, already mapped onto the session clock by its adapter."""

    t_s: float  # session clock, s
    intent: Intent
    confidence: float  # 0..1
    source: str  # adapter name, e.g. "lsl", "replay", "sim"
    label: str = ""  # raw label as received (before vocabulary mapping)
    probabilities: tuple[tuple[str, float], ...] | None = None  # (class, p) pairs, sum 1
    raw_timestamp: float | None = None  # timestamp in the source's own clock (e.g. LSL), s
    clock_offset_s: float | None = None  # correction applied to raw_timestamp (e.g. LSL time_correction)


class SetpointFrame(enum.IntEnum):
    """MAVLink frames we send SET_POSITION_TARGET_LOCAL_NED in."""

    LOCAL_NED = 1
    BODY_NED = 8


@dataclass(frozen=True, slots=True)
class Setpoint:
    """An outer-loop setpoint. None = not controlled (becomes an ignore bit in type_mask).

    In frame BODY_NED velocity/acceleration are rotated by heading (forward, right, down).
    """

    t_s: float
    pos_ned_m: Vec3 | None = None
    vel_ned_m_s: Vec3 | None = None
    acc_ned_m_s2: Vec3 | None = None
    yaw_rad: float | None = None
    yaw_rate_rad_s: float | None = None
    frame: SetpointFrame = SetpointFrame.LOCAL_NED


@dataclass(frozen=True, slots=True)
class Authority:
    """Who commands the vehicle this tick: alpha = 1 brain, 0 assistant."""

    t_s: float
    alpha: float
    holder: AuthorityHolder
    score: float = 0.0  # arbiter's flight-status score
    reason: str = ""
    extra: dict = field(default_factory=dict)


@dataclass(frozen=True, slots=True)
class VehicleState:
    """The GCS's view of the vehicle, as decoded from telemetry (owned by `gcs.vehicle.session`).

    Position/velocity are LOCAL_POSITION_NED (origin = the autopilot's local origin, usually home).
    """

    t_s: float  # session clock when the newest sample arrived, s
    time_boot_ms: int = 0  # vehicle clock of the newest position sample
    pos_ned_m: Vec3 = (0.0, 0.0, 0.0)
    vel_ned_m_s: Vec3 = (0.0, 0.0, 0.0)
    roll_rad: float = 0.0
    pitch_rad: float = 0.0
    yaw_rad: float = 0.0
    yaw_rate_rad_s: float = 0.0
    armed: bool = False
    mode: str = "UNKNOWN"  # decoded name, e.g. "OFFBOARD", "AUTO.LOITER", "GUIDED"
    custom_mode: int = 0
    landed_state: int = 0  # MAV_LANDED_STATE: 0 undefined, 1 on ground, 2 in air, 3 takeoff, 4 landing
    battery_v: float = float("nan")
    battery_pct: float = float("nan")
    gps_fix: int = 0
    satellites: int = 0
    home_lat_lon_alt: tuple[float, float, float] | None = None
    link_age_s: float = float("inf")  # time since the last packet from the vehicle
    link_loss: float = 0.0  # fraction of packets lost (sequence numbers)
