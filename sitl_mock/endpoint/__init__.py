"""The mock autopilot's MAVLink face: decode what ground stations send, answer like PX4/ArduPilot, stream telemetry.

Owns: the pymavlink (ardupilotmega dialect, MAVLink 2) codec per link, routing of commands and setpoints into
`sitl_mock.autopilot.MockAutopilot`, COMMAND_ACKs, the parameter and (empty) mission micro-services, TIMESYNC,
and per-link telemetry scheduling (PX4 default stream profiles, ArduPilot's "nothing until asked" with
REQUEST_DATA_STREAM groups and SET_MESSAGE_INTERVAL). Must not: model physics or mode logic (sim/autopilot
do), read a clock (every entry point takes `now_s`, the vehicle's seconds since boot), or block.

Modules: `core` (`MavlinkEndpoint`: links, dispatch, sending, the service schedule), `link` (`Link`),
`profiles` (`WireProfile`: what differs between PX4 and ArduPilot on the wire), `telemetry` (message
builders), `commands` (commands, SET_MODE, setpoints, stream requests), `services` (parameters, missions),
`faults` (`CommandFaults`: lost ACKs, ignored commands, refused mode changes).

Facts follow /work/shared/research/mavlink-notes.md §1-10; section numbers are cited where a choice is made.
"""

from sitl_mock.endpoint.core import MavlinkEndpoint
from sitl_mock.endpoint.faults import CommandFaults, command_id
from sitl_mock.endpoint.link import COMPID, SYSID, Link
from sitl_mock.endpoint.profiles import ARDUPILOT, PX4, WireProfile

__all__ = [
    "ARDUPILOT",
    "COMPID",
    "PX4",
    "SYSID",
    "CommandFaults",
    "Link",
    "MavlinkEndpoint",
    "WireProfile",
    "command_id",
]
