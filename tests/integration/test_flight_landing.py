"""Landing that always happens (issue 11, item 3): the fallback chain of `gcs.flight.landing` against the mock's
command faults (`sitl_mock.endpoint.CommandFaults`), on both personalities, on virtual time.

LAND ignored (neither executed nor acknowledged) -> the land mode by a mode change; the land mode refused too
-> the GCS descent by setpoints; a LAND that is executed but whose ACK is lost still counts as the command.
Every flight ends with the vehicle disarmed on the ground."""

from __future__ import annotations

import asyncio
import math

from pymavlink.dialects.v20 import ardupilotmega as M

from gcs.core.types import Setpoint, VehicleState
from gcs.flight.safety import SafetyConfig, SafetyEnvelope
from sitl_mock.endpoint import CommandFaults, command_id
from tests.support.harness import run_debug
from tests.support.mock import fly_on_mock

LAND_MODE = {"px4": "AUTO.LAND", "ardupilot": "LAND"}
OFFBOARD = {"px4": "OFFBOARD", "ardupilot": "GUIDED"}
HOVER = dict(track="hover", duration_s=3.0)


def _fly(autopilot: str, faults: CommandFaults | None = None, **config):
    return run_debug(lambda: fly_on_mock({**HOVER, **config}, autopilot, seed=3, command_faults=faults))


def _on_ground_disarmed(vehicle) -> None:
    st = vehicle.sim.state()
    assert not vehicle.autopilot.armed
    assert -st.pos_ned_m[2] < 0.1 and abs(st.vel_ned_m_s[2]) < 0.2, st.pos_ned_m


def _modes(vehicle) -> list[str]:
    return [e for _, e in vehicle.events if e.startswith("mode ")]


def test_a_normal_flight_lands_by_the_land_command(autopilot):
    result, _, vehicle = _fly(autopilot)
    assert result.completed, result.exit_reason
    assert result.landing == "land_command" and result.summary()["landing"] == "land_command"
    assert any(f"-> {LAND_MODE[autopilot]} (NAV_LAND)" in e for e in _modes(vehicle)), _modes(vehicle)
    _on_ground_disarmed(vehicle)


def test_land_executed_but_its_ack_lost_still_counts_as_the_command(autopilot):
    faults = CommandFaults(drop_acks_for={M.MAV_CMD_NAV_LAND})
    result, _, vehicle = _fly(autopilot, faults)
    assert result.completed, result.exit_reason
    assert faults.dropped_acks >= 1
    assert result.landing == "land_command"  # HEARTBEAT showed the land mode: no fallback needed
    _on_ground_disarmed(vehicle)


def test_land_ignored_lands_by_the_land_mode(autopilot):
    faults = CommandFaults(ignore_commands={M.MAV_CMD_NAV_LAND})
    result, _, vehicle = _fly(autopilot, faults)
    assert result.completed, result.exit_reason
    assert faults.ignored == 9  # the first try and 8 retries, none answered
    assert result.landing == "land_mode"
    assert any(f"-> {LAND_MODE[autopilot]} (command)" in e for e in _modes(vehicle)), _modes(vehicle)
    _on_ground_disarmed(vehicle)


def test_land_ignored_and_the_land_mode_refused_lands_by_the_gcs_descent(autopilot):
    faults = CommandFaults(ignore_commands={M.MAV_CMD_NAV_LAND}, refuse_modes={LAND_MODE[autopilot]})
    result, flight, vehicle = _fly(autopilot, faults)
    assert result.completed, result.exit_reason
    assert faults.refused >= 1
    assert result.landing == "gcs_descent"
    modes = _modes(vehicle)
    assert not any(LAND_MODE[autopilot] in e for e in modes), modes  # it never was in the land mode
    assert vehicle.autopilot.mode_name in (OFFBOARD[autopilot], "AUTO.LOITER"), vehicle.autopilot.mode_name
    assert not flight.envelope.landing  # the floor is back
    _on_ground_disarmed(vehicle)


def test_land_and_every_mode_change_ignored_lands_by_the_gcs_descent(autopilot):
    """No answer to anything: LAND, DO_SET_MODE and the SET_MODE message all lost (a deaf uplink for commands)."""
    faults = CommandFaults(ignore_commands={M.MAV_CMD_NAV_LAND}, ignore_modes={LAND_MODE[autopilot]})
    result, _, vehicle = _fly(autopilot, faults)
    assert result.completed, result.exit_reason
    assert result.landing == "gcs_descent"
    _on_ground_disarmed(vehicle)


def test_the_hold_action_still_holds_and_lands_nothing():
    async def during(flight, vehicle):
        while not (flight.phase == "track" and flight.metrics.duration_s >= 1.0):
            await asyncio.sleep(0.05)
        flight.abort.request("interrupted by SIGTERM")

    faults = CommandFaults(ignore_commands={M.MAV_CMD_NAV_LAND})
    result, _, vehicle = run_debug(
        lambda: fly_on_mock(
            dict(track="hover", duration_s=30.0, signal_action="hold"),
            "px4",
            seed=3,
            during=during,
            command_faults=faults,
        )
    )
    assert "holding" in result.exit_reason and result.landing == "none"
    assert vehicle.autopilot.armed and vehicle.autopilot.mode_name == "AUTO.LOITER"
    assert faults.ignored == 0  # no LAND was sent at all


def test_the_envelope_lifts_its_floor_only_while_landing():
    env = SafetyEnvelope(SafetyConfig(min_alt_m=1.0))
    state = VehicleState(t_s=0.0, pos_ned_m=(0.0, 0.0, -0.5))
    sp = Setpoint(t_s=0.0, pos_ned_m=(0.0, 0.0, 0.3), vel_ned_m_s=(0.0, 0.0, 0.6))
    held = env.apply(sp, state)
    assert held.pos_ned_m is not None and math.isclose(held.pos_ned_m[2], -1.0)
    assert held.vel_ned_m_s is not None and held.vel_ned_m_s[2] <= 0.0
    env.landing = True
    down = env.apply(sp, state)
    assert down.pos_ned_m == (0.0, 0.0, 0.3) and down.vel_ned_m_s == (0.0, 0.0, 0.6)


def test_command_ids_by_name_or_number():
    assert command_id("NAV_LAND") == command_id("mav_cmd_nav_land") == command_id("21") == 21
    assert CommandFaults(drop_acks_for={"NAV_LAND"}).drop_acks_for == {21}


def test_a_link_outage_while_land_goes_unanswered_restarts_the_chain(autopilot):
    async def during(flight, vehicle):
        while flight.phase != "landing":
            await asyncio.sleep(0.05)
        await asyncio.sleep(1.0)
        vehicle.outage(3.0)  # the session calls the link lost after 1.5 s: LAND's retries stop

    faults = CommandFaults(ignore_commands={M.MAV_CMD_NAV_LAND})
    result, flight, vehicle = run_debug(
        lambda: fly_on_mock(HOVER, autopilot, seed=3, during=during, command_faults=faults)
    )
    assert result.completed, result.exit_reason
    assert flight.session.link_losses == 1
    assert result.landing == "land_mode"
    _on_ground_disarmed(vehicle)


def test_a_landing_longer_than_land_timeout_is_waited_for_while_the_vehicle_descends(autopilot):
    """`land_timeout_s` counts from the last 0.5 m of descent, not from LAND: a landing from high up (or a vehicle
    whose clock runs slower than the GCS's, a sim slipping on a loaded machine) is not given up while it comes
    down. A fixed 4 s here would end the 10 m landing (~15 s at the autopilots' 0.5-0.7 m/s) as 'still armed'."""
    result, _, vehicle = _fly(autopilot, altitude_m=10.0, land_timeout_s=4.0)
    assert result.completed, result.exit_reason
    assert result.landing == "land_command"
    _on_ground_disarmed(vehicle)


def test_a_vehicle_that_stops_descending_in_the_land_mode_is_named_still_armed():
    """PX4 with its auto-disarm off (COM_DISARM_LAND -1) sits armed on the ground in AUTO.LAND: `land_timeout_s`
    after it stopped coming down, the flight ends saying so (the vehicle stays the autopilot's to disarm)."""
    result, _, vehicle = run_debug(
        lambda: fly_on_mock({**HOVER, "land_timeout_s": 5.0}, "px4", seed=3, params={"COM_DISARM_LAND": -1.0})
    )
    assert not result.completed
    assert "still armed in AUTO.LAND" in result.exit_reason and "not descending for 5 s" in result.exit_reason
    assert vehicle.autopilot.armed and vehicle.autopilot.mode_name == "AUTO.LAND"
    assert -vehicle.sim.state().pos_ned_m[2] < 0.1  # on the ground: it did land
