"""The operator's stop buttons in a flight: e-stop (every setpoint a brake to a hover, then the normal landing)
and kill (force disarm at once: COMPONENT_ARM_DISARM 0 / 21196; the vehicle falls). Whole flights against the
in-process mock on virtual time, pressed through `Abort.press` (what the keyboard adapter's e / K K call);
the keyboard's side (its keys, the double press, a pty) is tested here too, without a flight."""

from __future__ import annotations

import asyncio
import os

from pymavlink.dialects.v20 import ardupilotmega as M

from bci_adapters.keyboard import KEYMAP, KILL_DOUBLE_PRESS_S, STOP_KEYS, KeyboardAdapter, split_keys
from gcs.core.types import Intent
from gcs.flight.supervision import ESTOPPED, KILLED
from tests.support.harness import run_debug
from tests.support.mock import fly_on_mock

PILOT_MODE = {"px4": "POSCTL", "ardupilot": "LOITER"}


class Inbound:
    """On the mock's side: every COMMAND_LONG / setpoint from us, with the vehicle time it arrived."""

    def __init__(self, vehicle) -> None:
        self.rows: list[tuple[float, str, int, float, float]] = []  # (t, type, command, param1, param2)
        ep = vehicle.endpoint
        handle = ep.handle

        def recording(link, msg):
            mtype = msg.get_type()
            if mtype == "COMMAND_LONG":
                self.rows.append((vehicle.t_s, mtype, msg.command, msg.param1, msg.param2))
            elif mtype in ("SET_POSITION_TARGET_LOCAL_NED", "SET_MODE"):
                self.rows.append((vehicle.t_s, mtype, -1, 0.0, 0.0))
            handle(link, msg)

        ep.handle = recording

    def after(self, t_s: float) -> list[tuple[float, str, int, float, float]]:
        return [r for r in self.rows if r[0] >= t_s]


async def _wait_track(flight, t_s: float) -> None:
    while not (flight.phase == "track" and flight.metrics.duration_s >= t_s):
        await asyncio.sleep(0.05)


def _fly(autopilot: str, act, track: str = "hover", **config):
    obs: dict = {}

    async def during(flight, vehicle):
        obs["rec"] = Inbound(vehicle)
        await _wait_track(flight, 3.0)
        await act(flight, vehicle, obs)

    cfg = dict(track=track, duration_s=60.0, **config)
    result, flight, vehicle = run_debug(lambda: fly_on_mock(cfg, autopilot, seed=1, during=during))
    return result, flight, vehicle, obs


def test_kill_force_disarms_at_once_and_the_mock_reports_it(autopilot):
    async def act(flight, vehicle, obs):
        obs["t"] = vehicle.t_s
        flight.abort.press("kill", "test")
        await asyncio.sleep(3.0)

    result, _flight, vehicle, obs = _fly(autopilot, act)
    assert result.killed and not result.estop and not result.completed
    assert result.exit_reason == KILLED
    assert result.summary()["killed"] is True
    sent = obs["rec"].after(obs["t"])
    disarms = [r for r in sent if r[2] == M.MAV_CMD_COMPONENT_ARM_DISARM]
    assert disarms, (obs["t"], obs["rec"].rows[-5:], sent[:5])
    assert disarms[0][3] == 0 and round(disarms[0][4]) == 21196
    assert disarms[0][0] - obs["t"] < 0.5  # at once
    # nothing else after it: no LAND, no mode change, no setpoint once the disarm went out
    assert not [r for r in sent if r[2] in (M.MAV_CMD_NAV_LAND, M.MAV_CMD_DO_SET_MODE)]
    assert not [r for r in sent if r[0] > disarms[0][0] + 0.1 and r[1] != "COMMAND_LONG"]
    assert not vehicle.autopilot.armed
    assert any("forced in the air" in e for t, e in vehicle.events if t >= obs["t"]), vehicle.events[-5:]
    assert result.landing == "none"


def test_estop_brakes_to_a_hover_then_lands(autopilot):
    async def act(flight, vehicle, obs):
        await _wait_track(flight, 6.0)  # moving along the line at speed
        obs["t"] = vehicle.t_s
        flight.abort.press("estop", "test")

    result, flight, vehicle, obs = _fly(autopilot, act, track="line", speed_m_s=4.0)
    assert result.estop and not result.killed and not result.completed
    assert result.exit_reason.startswith(ESTOPPED), result.exit_reason
    assert flight.envelope.estop == "hold" and result.clamps.get("estop", 0) > 0
    assert result.landing == "land_command"
    assert not vehicle.autopilot.armed
    sent = obs["rec"].after(obs["t"])
    assert not [r for r in sent if r[2] == M.MAV_CMD_COMPONENT_ARM_DISARM]  # landed, not killed


def test_estop_lands_even_with_signal_action_hold():
    async def act(flight, vehicle, obs):
        flight.abort.press("estop", "test")

    result, _flight, vehicle, _obs = _fly("px4", act, signal_action="hold")
    assert result.estop and result.landing == "land_command" and not vehicle.autopilot.armed


def test_kill_after_a_takeover_sends_nothing(autopilot):
    async def act(flight, vehicle, obs):
        vehicle.rc.connect()
        vehicle.rc.select_mode(PILOT_MODE[autopilot])
        await asyncio.sleep(2.0)
        obs["t"] = vehicle.t_s
        flight.abort.press("kill", "test")
        flight.abort.press("estop", "test")
        await asyncio.sleep(2.0)
        obs["armed"] = vehicle.autopilot.armed
        flight.abort.request("test over")

    result, _flight, _vehicle, obs = _fly(autopilot, act)
    assert not result.killed and not result.estop
    assert obs["armed"] and result.exit_reason.startswith("pilot took over")
    assert obs["rec"].after(obs["t"]) == []


# ---- the keyboard's side ---------------------------------------------------------------------------------------
def test_stop_keys_never_collide_with_the_keyboard_bci_keys():
    for key in STOP_KEYS:
        assert key not in KEYMAP
        for typed in (key, key.upper()):
            tokens, tail = split_keys(typed)
            assert tokens == [key] and tail == b"" and tokens[0] not in KEYMAP
    assert {b"e", b"k"} == set(STOP_KEYS)
    assert KEYMAP[b"q"] is Intent.LAND  # q stays the BCI's land


def test_kill_needs_a_double_press_within_one_second():
    pressed: list[str] = []
    kb = KeyboardAdapter(fd=0, stop_button=lambda button, source: pressed.append(button))
    kb._on_stop_key(b"k", 10.0)
    assert pressed == []
    kb._on_stop_key(b"k", 10.0 + KILL_DOUBLE_PRESS_S + 0.1)  # too late: arms again
    assert pressed == []
    kb._on_stop_key(b"k", 11.5)
    assert pressed == ["kill"]
    kb._on_stop_key(b"k", 11.7)  # a third press starts over
    assert pressed == ["kill"]
    kb._on_stop_key(b"e", 12.0)
    assert pressed == ["kill", "estop"]


def test_stop_keys_through_a_pty_reach_the_stop_button_not_the_commands():
    pressed: list[tuple[str, str]] = []

    async def main() -> list:
        master, slave = os.openpty()
        got = []
        try:
            async with KeyboardAdapter(fd=slave, stop_button=lambda b, s: pressed.append((b, s))) as kb:
                os.write(master, b"wKKEq")

                async def read() -> None:
                    async for cmd in kb.commands():
                        got.append(cmd.intent)
                        if cmd.intent is Intent.LAND:
                            return

                await asyncio.wait_for(read(), 5.0)
        finally:
            os.close(master)
            os.close(slave)
        return got

    got = asyncio.run(main())
    assert got == [Intent.FORWARD, Intent.LAND]
    assert pressed == [("kill", "keyboard"), ("estop", "keyboard")]


def _press_during_climb(autopilot: str, button: str | None, **config):
    """Press `button` (or request an abort, as Ctrl-C does) 2 m into the take-off climb to 10 m."""
    obs: dict = {}

    async def during(flight, vehicle):
        obs["rec"] = Inbound(vehicle)
        while not (flight.phase == "takeoff" and -vehicle.sim.state().pos_ned_m[2] > 2.0):
            await asyncio.sleep(0.02)
        obs["t"] = vehicle.t_s
        if button is None:
            flight.abort.request("interrupted by SIGINT")
        else:
            flight.abort.press(button, "test")
        await asyncio.sleep(120.0)  # cancelled when the flight returns

    cfg = dict(track="hover", duration_s=60.0, altitude_m=10.0, **config)
    result, flight, vehicle = run_debug(lambda: fly_on_mock(cfg, autopilot, seed=1, during=during))
    obs["t_end"] = vehicle.t_s  # the mock's clock when the flight returned
    return result, flight, vehicle, obs


def test_kill_during_the_take_off_climb_ends_the_climb_wait_at_once(autopilot):
    """The climb's wait (up to 40 s for 10 m) is cut short: the flight is over as soon as the disarm is sent."""
    result, flight, vehicle, obs = _press_during_climb(autopilot, "kill")
    assert result.killed and result.exit_reason == KILLED
    assert obs["t_end"] - obs["t"] < 2.0, obs
    sent = obs["rec"].after(obs["t"])
    assert [r for r in sent if r[2] == M.MAV_CMD_COMPONENT_ARM_DISARM and round(r[4]) == 21196]
    assert not [r for r in sent if r[2] in (M.MAV_CMD_NAV_LAND, M.MAV_CMD_DO_SET_MODE, M.MAV_CMD_NAV_TAKEOFF)]
    assert not vehicle.autopilot.armed and flight.metrics.samples == 0


def test_ctrl_c_during_the_take_off_climb_lands_without_finishing_the_climb(autopilot):
    result, _flight, vehicle, obs = _press_during_climb(autopilot, None)
    assert result.exit_reason.startswith("interrupted by SIGINT") and not result.completed
    assert result.landing == "land_command"
    assert not vehicle.autopilot.armed
    assert vehicle.sim.state().pos_ned_m[2] > -0.5  # on the ground
    # the LAND went out within a second of the interrupt: the climb to 10 m was not waited for
    lands = [r for r in obs["rec"].after(obs["t"]) if r[2] == M.MAV_CMD_NAV_LAND]
    assert lands and lands[0][0] - obs["t"] < 1.0, lands[:1]
