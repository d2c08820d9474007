"""Command-path faults of the mock: lost COMMAND_ACKs, commands the vehicle never acts on, refused mode changes.

Owns: `CommandFaults` (what to drop or refuse, mutable while the mock runs: a test may add a fault mid-flight)
and the decoding of a requested mode's name for the mode faults. Two different real failures are modelled:
- `drop_acks_for`: the command is executed but its COMMAND_ACK is lost (a radio that drops the downlink
  frame: the vehicle acts, the GCS never hears back; real autopilots execute a command whatever happens to
  the ACK);
- `ignore_commands`: the command never reaches the autopilot's logic (lost on the uplink every time): not
  executed and not acknowledged;
- `refuse_modes`: a mode change (DO_SET_MODE or the SET_MODE message) to one of these modes is refused as the
  autopilot refuses an impossible transition (PX4 TEMPORARILY_REJECTED, ArduPilot FAILED, with a STATUSTEXT);
- `ignore_modes`: a mode change to one of these is neither executed nor acknowledged.
NAV_LAND / NAV_RETURN_TO_LAUNCH enter their mode through the command, not a mode change: fault them with the
command sets. Must not: decide flight behaviour (the autopilot does) or read a clock.
"""

from __future__ import annotations

from dataclasses import dataclass, field

from pymavlink.dialects.v20 import ardupilotmega as M

from sitl_mock.autopilot.ardupilot_modes import BY_NUMBER as AP_BY_NUMBER
from sitl_mock.autopilot.px4_modes import BY_PAIR as PX4_BY_PAIR


def command_id(spec: int | str) -> int:
    """A MAV_CMD as a number or a name (`21`, `MAV_CMD_NAV_LAND`, `NAV_LAND`, `nav_land`)."""
    if isinstance(spec, int):
        return spec
    text = spec.strip()
    if text.isdigit():
        return int(text)
    name = text.upper()
    name = name if name.startswith("MAV_CMD_") else f"MAV_CMD_{name}"
    value = getattr(M, name, None)
    if not isinstance(value, int):
        raise ValueError(f"unknown MAVLink command {spec!r}")
    return value


@dataclass
class CommandFaults:
    """Faults on the mock's command path (all empty: a healthy vehicle). Commands as MAV_CMD numbers, modes by
    the personality's names (PX4 "AUTO.LAND", ArduPilot "LAND")."""

    drop_acks_for: set[int] = field(default_factory=set)  # executed, the ACK lost
    ignore_commands: set[int] = field(default_factory=set)  # neither executed nor acknowledged
    refuse_modes: set[str] = field(default_factory=set)  # mode change refused (answered, not entered)
    ignore_modes: set[str] = field(default_factory=set)  # mode change neither entered nor answered
    dropped_acks: int = 0  # counters, for tests
    ignored: int = 0
    refused: int = 0

    def __post_init__(self) -> None:
        self.drop_acks_for = {command_id(c) for c in self.drop_acks_for}
        self.ignore_commands = {command_id(c) for c in self.ignore_commands}
        self.refuse_modes = {str(m).upper() for m in self.refuse_modes}
        self.ignore_modes = {str(m).upper() for m in self.ignore_modes}

    def __bool__(self) -> bool:
        return bool(self.drop_acks_for or self.ignore_commands or self.refuse_modes or self.ignore_modes)


def requested_mode(personality: str, custom_mode: int) -> str | None:
    """The mode a custom_mode asks for (`personality` "px4" or "ardupilot"), None if it names none."""
    if personality == "px4":
        main, sub = (custom_mode >> 16) & 0xFF, (custom_mode >> 24) & 0xFF
        if main == 4 and sub == 0:
            sub = 4  # AUTO without a sub mode = Mission
        name = PX4_BY_PAIR.get((main, sub))
    else:
        name = AP_BY_NUMBER.get(custom_mode)
    return None if name is None else str(name)
