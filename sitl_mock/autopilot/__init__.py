"""The mock's flight logic: modes, arming, failsafes, setpoint handling — a PX4 or ArduCopter personality.

Owns what a real autopilot decides (which mode, armed or not, which setpoint the position controller flies,
what the HEARTBEAT/SYS_STATUS/EXTENDED_SYS_STATE fields say, which STATUSTEXTs go out), and nothing else:
no sockets, no asyncio, no clock reads. Every input carries `now_s`, the vehicle clock (= `sim.t_s`); the
runner calls `tick(now_s)` before each physics step (the mode logic itself runs at `LOGIC_HZ`). Physics and
the control cascade are `sitl_mock.sim.Simulator`'s; MAVLink encoding is `sitl_mock.endpoint`'s.
Must not: share code with `gcs.link` (the ground station is tested against it).

Modules: `core` (`MockAutopilot`, the mode machine both personalities share), `personality` (the
`FirmwarePersonality` strategy interface), `personality_px4` / `personality_ardupilot` (the two
strategies: every difference between the firmwares) with their mode tables (`px4_modes`,
`ardupilot_modes`) and setpoint handling (`px4_offboard`, `ardupilot_guided`), `rc` (the simulated RC
transmitter), `failsafes`, `commands`
(COMMAND_LONG/INT), `navigation` (takeoff / hold / go-to / land / RTL legs), `battery`, `geodesy`,
`geofence` (the fence uploaded with the mission protocol, and each firmware's breach rule), `shared` (MAVLink
values and records).

Behaviour follows the real firmware (PX4 commander/navigator/mavlink_receiver, ArduCopter mode_*.cpp,
events.cpp, GCS_Mavlink.cpp) and what real SITLs were observed to do (the project's MAVLink notes §1-4).
Deliberate simplifications, each also noted where it is coded:
- RC only through the simulated transmitter (`rc`: mode switch, sticks, PX4 stick override; off by default,
  and then the mock behaves as before): PX4 POSCTL behaves as Position mode with centred sticks (= hold);
  manual PX4 modes (MANUAL, ALTCTL, STABILIZED, ACRO) are refused like a PX4 without manual control input.
  PX4's offboard-loss action "Position"/"Altitude"/"Stabilized" (COM_OBL_RC_ACT 0-2) needs RC, so it goes to
  `px4_no_rc_fallback` (Hold by default). As in PX4's Failsafe::checkModeFallback every offboard-loss fallback
  is immediate and ends (back to OFFBOARD) as soon as setpoints arrive again. ArduCopter STABILIZE/ALT_HOLD in
  the air hold altitude and let the vehicle drift (pilot sticks centred).
- One flat ground at the local origin's altitude; terrain frames are treated as relative-to-home.
- Missions are not flown (no AUTO.MISSION / AUTO): those requests are refused as with an empty mission. Only
  the fence list is stored (in memory: a new MockVehicle, e.g. after a reboot, starts without one); PX4's
  GF_PREDICT and ArduPilot's FENCE_MARGIN / breach-return are not modelled (a breach is the position outside).
- Identical repeated STATUSTEXTs are sent at most once per second (the real ones would flood the link).
- Home is known from boot (the real ones set it when the estimator converges); both move it to the vehicle's
  position at arming.
- A retransmitted NAV_TAKEOFF (same parameters within 1 s) while that takeoff runs gets the same ACK
  (ArduCopter itself would answer FAILED, as it is no longer landed).
"""

from sitl_mock.autopilot.ardupilot_modes import AP_MODES, ArduMode
from sitl_mock.autopilot.battery import Battery
from sitl_mock.autopilot.core import MockAutopilot
from sitl_mock.autopilot.px4_modes import PX4_MODES, Px4Mode, px4_custom_mode
from sitl_mock.autopilot.shared import Heartbeat, PositionTargetEcho
from sitl_mock.params import ParamTable, Personality

__all__ = [
    "AP_MODES",
    "PX4_MODES",
    "ArduMode",
    "Battery",
    "Heartbeat",
    "MockAutopilot",
    "ParamTable",
    "Personality",
    "PositionTargetEcho",
    "Px4Mode",
    "px4_custom_mode",
]
