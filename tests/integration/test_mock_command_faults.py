"""The mock's command faults (`sitl_mock.endpoint.CommandFaults`) through the real message path, both
personalities, on virtual time: an ACK lost after the command ran, a command ignored, a mode change refused
(DO_SET_MODE and the SET_MODE message) or ignored. The client is the independent `GcsPeer`."""

from __future__ import annotations

import argparse

import pytest

from gcs.core import clock
from gcs.core.errors import UserError
from sitl_mock import cli
from sitl_mock.endpoint import CommandFaults
from tests.support.mock import mock_link
from tests.support.peer import PX4_LOITER, GcsPeer, M, wait_armable

# the hold mode: DO_SET_MODE params 2/3, the HEARTBEAT custom_mode, its name, the refusal
HOLD = {
    "px4": ((4.0, 3.0), PX4_LOITER, "AUTO.LOITER", M.MAV_RESULT_TEMPORARILY_REJECTED),
    "ardupilot": ((5.0, 0.0), 5, "LOITER", M.MAV_RESULT_FAILED),
}
SET_MODE_ACK = {"px4": M.MAV_CMD_DO_SET_MODE, "ardupilot": 11}


async def _hold_request(autopilot: str, faults: CommandFaults, by_message: bool = False):
    """Ask the grounded, armable mock for its hold mode; (the ACK or None, the HEARTBEAT custom_mode after)."""
    (p2, p3), custom, _, _ = HOLD[autopilot]
    async with mock_link(autopilot, 1, boot_to_armable_s=0.5, command_faults=faults) as (gcs_end, _vehicle):
        peer = GcsPeer.on_loopback(gcs_end, sysid=255)
        peer.start_heartbeat()
        if autopilot == "ardupilot":
            peer.send(M.MAVLink_request_data_stream_message(1, 1, M.MAV_DATA_STREAM_ALL, 4, 1))
        await wait_armable(peer)
        try:
            if by_message:
                waiter = peer.wait("COMMAND_ACK", lambda m: m.command == SET_MODE_ACK[autopilot], 1.0)
                peer.send(M.MAVLink_set_mode_message(1, M.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED, custom))
                ack = await waiter
            else:
                ack = await peer.command(M.MAV_CMD_DO_SET_MODE, 1.0, p2, p3)
        except TimeoutError:
            ack = None
        hb = await peer.wait("HEARTBEAT", lambda m: m.get_srcComponent() == 1, 2.0)
        peer.stop()
        return ack, hb.custom_mode


def _run(coro):
    return clock.run(coro, float("inf"))


def test_a_dropped_ack_still_executes_the_command(autopilot):
    faults = CommandFaults(drop_acks_for={"DO_SET_MODE"})
    ack, custom = _run(_hold_request(autopilot, faults))
    assert ack is None and faults.dropped_acks == 1
    assert custom == HOLD[autopilot][1]  # the vehicle did it anyway


def test_an_ignored_command_is_neither_executed_nor_answered(autopilot):
    faults = CommandFaults(ignore_commands={M.MAV_CMD_DO_SET_MODE})
    ack, custom = _run(_hold_request(autopilot, faults))
    assert ack is None and faults.ignored == 1
    assert custom != HOLD[autopilot][1]


@pytest.mark.parametrize("by_message", [False, True], ids=["do_set_mode", "set_mode_message"])
def test_a_refused_mode_is_answered_and_not_entered(autopilot, by_message):
    _, custom_hold, name, refusal = HOLD[autopilot]
    faults = CommandFaults(refuse_modes={name})
    ack, custom = _run(_hold_request(autopilot, faults, by_message))
    assert ack is not None and ack.result == refusal and faults.refused == 1
    assert custom != custom_hold


def test_an_ignored_mode_is_not_answered(autopilot):
    _, custom_hold, name, _ = HOLD[autopilot]
    faults = CommandFaults(ignore_modes={name})
    ack, custom = _run(_hold_request(autopilot, faults, by_message=True))
    assert ack is None and faults.ignored == 1
    assert custom != custom_hold


def test_brainpilot_sim_fault_flags():
    parser = argparse.ArgumentParser()
    cli.configure(parser)
    args = parser.parse_args(
        ["--drop-ack", "NAV_LAND", "--ignore-command", "176", "--refuse-mode", "auto.land", "--ignore-mode", "LAND"]
    )
    faults = cli._validate(args)["command_faults"]
    assert faults.drop_acks_for == {M.MAV_CMD_NAV_LAND} and faults.ignore_commands == {M.MAV_CMD_DO_SET_MODE}
    assert faults.refuse_modes == {"AUTO.LAND"} and faults.ignore_modes == {"LAND"}
    assert not cli._validate(parser.parse_args([]))["command_faults"]
    with pytest.raises(UserError, match="--drop-ack 'NAV_LANDING'"):
        cli._validate(parser.parse_args(["--drop-ack", "NAV_LANDING"]))
