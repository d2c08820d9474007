"""The mock's simulated RC transmitter (`sitl_mock.autopilot.rc`): the switch decoding of each firmware, the
script grammar of `brainpilot sim --rc-script`, the mode switch acting on moves only, and RC_CHANNELS on the
wire (PX4 streams it by default; ArduPilot in its RC_CHANNELS stream group) once the transmitter is on."""

from __future__ import annotations

import asyncio

import pytest
from pymavlink.dialects.v20 import ardupilotmega as M

from gcs.core import clock
from sitl_mock.autopilot import MockAutopilot
from sitl_mock.autopilot.rc import SWITCH_PWM, RcAction, parse_rc_script
from sitl_mock.params import ParamTable
from sitl_mock.sim import Simulator
from tests.support.mock import mock_link
from tests.support.peer import GcsPeer


def _autopilot(personality: str) -> MockAutopilot:
    return MockAutopilot(personality, Simulator(seed=3), ParamTable(personality), boot_s=0.0)


def test_every_switch_position_decodes_the_same_on_both_firmwares(autopilot):
    rc = _autopilot(autopilot).rc
    for pos in range(1, 7):
        rc.set_mode_switch(pos)
        assert rc.position == pos
        assert rc.pwm[4] == SWITCH_PWM[pos - 1]  # channel 5: RC_MAP_FLTMODE / FLTMODE_CH default


def test_slot_modes_follow_the_fltmode_parameters():
    px4, ap = _autopilot("px4").rc, _autopilot("ardupilot").rc
    assert [px4.slot_mode(p) for p in range(1, 7)] == ["POSCTL", "AUTO.LOITER", "AUTO.RTL", "AUTO.LAND", None, None]
    assert [ap.slot_mode(p) for p in range(1, 7)] == ["LOITER", "ALT_HOLD", "POSHOLD", "RTL", "LAND", "STABILIZE"]
    ap.ap.params.set("FLTMODE2", 4)
    assert ap.slot_mode(2) == "GUIDED"
    with pytest.raises(ValueError, match="no mode switch position"):
        px4.select_mode("OFFBOARD")


def test_the_switch_acts_when_it_moves_not_on_its_level():
    ap = _autopilot("ardupilot")
    ap.tick(0.0)
    ap.rc.connect(position=1)  # on, at LOITER's position: taken as is
    ap.tick(0.1)
    assert ap.mode == "STABILIZE" and ap.rc.mode_changes == 0
    ap.rc.set_mode_switch(2)
    ap.tick(0.2)
    assert ap.mode == "ALT_HOLD" and ap.rc.mode_changes == 1
    ap.request_mode("GUIDED", 0.3, "command")  # a GCS's change stands while the switch stays put
    ap.tick(0.4)
    assert ap.mode == "GUIDED"


def test_parse_rc_script():
    acts = parse_rc_script("20:sticks=0/0.5/-1/0, 10:switch=2,15:mode=posctl,30:center")
    assert acts == [
        RcAction(10.0, "switch", 2),
        RcAction(15.0, "mode", "POSCTL"),
        RcAction(20.0, "sticks", (0.0, 0.5, -1.0, 0.0)),
        RcAction(30.0, "center"),
    ]
    for bad in ("x:switch=2", "10:switch=7", "10:sticks=0/0/2/0", "10:sticks=1/2", "10:jump", "-1:center", "5"):
        with pytest.raises(ValueError):
            parse_rc_script(bad)


def test_a_script_runs_at_its_vehicle_times():
    ap = _autopilot("px4")
    ap.rc.schedule(parse_rc_script("0.5:mode=AUTO.LOITER,1.0:sticks=0/0/0.5/0"))
    t = 0.0
    while t < 1.2:
        ap.tick(t)
        t += 0.02
    assert ap.rc.position == 2 and ap.rc.sticks()[2] == pytest.approx(0.5)


async def _rc_channels(autopilot: str):
    async with mock_link(autopilot, boot_to_armable_s=0.2) as (gcs_end, vehicle):
        peer = GcsPeer.on_loopback(gcs_end)
        peer.start_heartbeat()
        if autopilot == "ardupilot":
            peer.send(M.MAVLink_request_data_stream_message(1, 1, M.MAV_DATA_STREAM_RC_CHANNELS, 10, 1))
        await asyncio.sleep(1.0)
        before = peer.count("RC_CHANNELS")
        vehicle.rc.select_mode("AUTO.LAND" if autopilot == "px4" else "LAND")
        vehicle.rc.move_sticks(throttle=0.5)
        msg = await peer.wait("RC_CHANNELS", timeout=2.0)
        peer.stop()
        return before, msg


def test_rc_channels_are_sent_once_the_transmitter_is_on(autopilot):
    before, msg = clock.run(_rc_channels(autopilot), float("inf"))
    assert before == 0  # a mock without a transmitter sends what it always sent
    assert msg.chancount == 8 and msg.chan5_raw == SWITCH_PWM[3 if autopilot == "px4" else 4]
    assert msg.chan3_raw == 1750 and msg.chan1_raw == 1500 and msg.chan9_raw == 65535


def test_sim_rc_script_flag_is_parsed_and_validated():
    import argparse

    from gcs.core.errors import UserError
    from sitl_mock import cli

    parser = argparse.ArgumentParser()
    cli.configure(parser)
    opts = cli._validate(parser.parse_args(["--rc-script", "60:mode=POSCTL,65:sticks=0/0/-0.6/0"]))
    assert opts["rc_script"] == [RcAction(60.0, "mode", "POSCTL"), RcAction(65.0, "sticks", (0.0, 0.0, -0.6, 0.0))]
    assert cli._validate(parser.parse_args([]))["rc_script"] == []
    with pytest.raises(UserError, match="--rc-script"):
        cli._validate(parser.parse_args(["--rc-script", "60:switch=9"]))
