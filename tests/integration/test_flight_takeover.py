"""The pilot always wins: once the vehicle leaves OFFBOARD/GUIDED for a reason brainpilot did not ask for (the
safety pilot's RC mode switch or sticks, another ground station), brainpilot sends no setpoint, mode, land, arm or
disarm command, keeps watching until the vehicle disarms (or the operator quits), and says who took over.

Whole flights against the in-process mock on virtual time; what arrives at the mock from our sysid is recorded
on the mock's side (its endpoint's `handle`), with the vehicle time of arrival, and so is the first HEARTBEAT
that carried the pilot's mode."""

from __future__ import annotations

import asyncio

from pymavlink.dialects.v20 import ardupilotmega as M

from gcs.flight.supervision import PILOT_TOOK_OVER
from tests.support.harness import run_debug
from tests.support.mock import fly_on_mock
from tests.support.peer import GcsPeer

PILOT_MODE = {"px4": "POSCTL", "ardupilot": "LOITER"}
COMMANDS = {  # what brainpilot must never send after a takeover
    M.MAV_CMD_DO_SET_MODE,
    M.MAV_CMD_NAV_LAND,
    M.MAV_CMD_NAV_RETURN_TO_LAUNCH,
    M.MAV_CMD_NAV_TAKEOFF,
    M.MAV_CMD_COMPONENT_ARM_DISARM,
    M.MAV_CMD_DO_FLIGHTTERMINATION,
    M.MAV_CMD_NAV_LOITER_UNLIM,
}
TICK_S = 0.02  # less than one setpoint period (20 Hz): what "at once" allows for in-flight frames


class Recorder:
    """On the mock's side: every commanding message that arrives, and the HEARTBEATs it sends, in vehicle time."""

    def __init__(self, vehicle) -> None:
        self.vehicle = vehicle
        self.inbound: list[tuple[float, int, str, int]] = []  # (t, srcSystem, type, command)
        self.heartbeats: list[tuple[float, int]] = []  # (t, custom_mode)
        ep = vehicle.endpoint
        handle, send = ep.handle, ep.send

        def recording_handle(link, msg):
            mtype = msg.get_type()
            if mtype in ("SET_POSITION_TARGET_LOCAL_NED", "SET_POSITION_TARGET_GLOBAL_INT", "SET_MODE"):
                self.inbound.append((vehicle.t_s, msg.get_srcSystem(), mtype, -1))
            elif mtype in ("COMMAND_LONG", "COMMAND_INT"):
                self.inbound.append((vehicle.t_s, msg.get_srcSystem(), mtype, msg.command))
            handle(link, msg)

        def recording_send(link, msg):
            if msg.get_type() == "HEARTBEAT":
                self.heartbeats.append((vehicle.t_s, msg.custom_mode))
            send(link, msg)

        ep.handle, ep.send = recording_handle, recording_send

    def first_heartbeat_in(self, mode: str, after_s: float) -> float:
        custom = self.vehicle.autopilot.firmware.custom_mode(mode)
        return next(t for t, c in self.heartbeats if c == custom and t >= after_s)

    def commanding_from(self, sysid: int, after_s: float) -> list[tuple[float, int, str, int]]:
        return [
            r
            for r in self.inbound
            if r[1] == sysid and r[0] > after_s and (r[2] not in ("COMMAND_LONG", "COMMAND_INT") or r[3] in COMMANDS)
        ]


async def _wait_track(flight, t_s: float) -> None:
    while not (flight.phase == "track" and flight.metrics.duration_s >= t_s):
        await asyncio.sleep(0.05)


def _fly(autopilot: str, act, **kw):
    """A hover flight (60 s, far longer than the test) with `act(flight, vehicle, rec, obs)` acting in it."""
    obs: dict = {}

    async def during(flight, vehicle):
        rec = Recorder(vehicle)
        obs["rec"] = rec
        vehicle.rc.connect()  # the safety pilot's transmitter is on, its switch on an unassigned position
        await _wait_track(flight, 3.0)
        await act(flight, vehicle, rec, obs)

    result, flight, vehicle = run_debug(
        lambda: fly_on_mock(dict(track="hover", duration_s=60.0), autopilot, seed=1, during=during, **kw)
    )
    return result, flight, vehicle, obs


def _mode_changes_after(vehicle, t_s: float) -> list[str]:
    return [e for t, e in vehicle.events if t >= t_s and e.startswith("mode ")]


def test_rc_mode_switch_mid_flight_is_a_takeover(autopilot):
    pilot = PILOT_MODE[autopilot]

    async def act(flight, vehicle, rec, obs):
        obs["t_switch"] = vehicle.t_s
        vehicle.rc.select_mode(pilot)
        await asyncio.sleep(5.0)
        obs["mode_after_5s"] = vehicle.autopilot.mode
        obs["phase"] = flight.phase
        obs["armed"] = vehicle.autopilot.armed
        if autopilot == "px4":
            vehicle.rc.move_sticks(throttle=-0.8)  # the pilot flies it down in Position mode
        else:
            vehicle.rc.select_mode("LAND")  # the pilot's LAND on the switch

    result, flight, vehicle, obs = _fly(autopilot, act)
    rec = obs["rec"]
    t_hb = rec.first_heartbeat_in(pilot, obs["t_switch"])
    assert result.exit_reason.startswith(PILOT_TOOK_OVER), result.exit_reason
    assert f"to {pilot}" in result.exit_reason and not result.completed
    assert obs["mode_after_5s"] == pilot and obs["armed"] and obs["phase"] == "pilot"
    assert rec.commanding_from(flight.link.sysid, t_hb + TICK_S) == []
    assert [r for r in rec.inbound if r[1] == flight.link.sysid and r[0] < obs["t_switch"]], "it did fly"
    # only the pilot changed modes from then on, and the flight ended when the vehicle disarmed under the pilot
    changes = _mode_changes_after(vehicle, obs["t_switch"])
    assert changes and all("RC switch" in e for e in changes), changes
    assert not vehicle.autopilot.armed and any("disarmed" in e for _, e in vehicle.events)


def test_mode_change_by_a_second_gcs_is_a_takeover(autopilot):
    pilot = PILOT_MODE[autopilot]

    async def act(flight, vehicle, rec, obs):
        other = GcsPeer(flight.config.connect.send, sysid=246)  # another GCS on the same link
        custom = vehicle.autopilot.firmware.custom_mode(pilot)
        obs["t_switch"] = vehicle.t_s
        if autopilot == "px4":  # DO_SET_MODE as QGC sends it (main mode 3 = Position)
            other.send(M.MAVLink_command_long_message(1, 1, M.MAV_CMD_DO_SET_MODE, 0, 1, 3, 0, 0, 0, 0, 0))
        else:  # the SET_MODE message (MAVProxy's "mode loiter")
            other.send(M.MAVLink_set_mode_message(1, M.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED, custom))
        await asyncio.sleep(5.0)
        obs["mode_after_5s"] = vehicle.autopilot.mode
        land = vehicle.autopilot.firmware.land_mode
        obs["t_other_land"] = vehicle.t_s
        other.send(M.MAVLink_set_mode_message(1, 1, vehicle.autopilot.firmware.custom_mode(land)))

    result, flight, vehicle, obs = _fly(autopilot, act)
    rec = obs["rec"]
    t_hb = rec.first_heartbeat_in(pilot, obs["t_switch"])
    assert result.exit_reason.startswith(PILOT_TOOK_OVER), result.exit_reason
    assert "another ground station, sysid 246" in result.exit_reason, result.exit_reason
    assert obs["mode_after_5s"] == pilot
    assert rec.commanding_from(flight.link.sysid, t_hb + TICK_S) == []
    assert [r for r in rec.inbound if r[1] == 246], "the other GCS's commands arrived"
    assert not vehicle.autopilot.armed  # the other GCS landed it; brainpilot waited for the disarm


def test_px4_stick_override_in_offboard_is_a_takeover():
    async def act(flight, vehicle, rec, obs):
        obs["t_switch"] = vehicle.t_s
        vehicle.rc.move_sticks(pitch=0.6)  # beyond COM_RC_STICK_OV (30 %)
        await asyncio.sleep(1.5)
        vehicle.rc.move_sticks(throttle=-0.8)  # then down

    result, flight, vehicle, obs = _fly("px4", act, params={"COM_RC_OVERRIDE": 3})
    rec = obs["rec"]
    t_hb = rec.first_heartbeat_in("POSCTL", obs["t_switch"])
    assert result.exit_reason.startswith(PILOT_TOOK_OVER) and "Pilot took over using sticks" in result.exit_reason
    assert rec.commanding_from(flight.link.sysid, t_hb + TICK_S) == []
    assert not vehicle.autopilot.armed


def test_sticks_do_not_take_over_offboard_without_com_rc_override_bit1():
    async def act(flight, vehicle, rec, obs):
        vehicle.rc.move_sticks(pitch=0.6)
        await asyncio.sleep(2.0)
        obs["mode"] = vehicle.autopilot.mode
        flight.abort.request("test over")

    result, _, _, obs = _fly("px4", act)  # COM_RC_OVERRIDE 1: auto modes only (PX4's default)
    assert obs["mode"] == "OFFBOARD"
    assert not result.exit_reason.startswith(PILOT_TOOK_OVER), result.exit_reason


def test_ctrl_c_after_a_takeover_sends_nothing(autopilot):
    pilot = PILOT_MODE[autopilot]

    async def act(flight, vehicle, rec, obs):
        obs["t_switch"] = vehicle.t_s
        vehicle.rc.select_mode(pilot)
        await asyncio.sleep(3.0)
        flight.abort.request("interrupted by SIGINT")  # what the signal handler does on Ctrl-C
        await asyncio.sleep(0.5)

    result, flight, vehicle, obs = _fly(autopilot, act)
    rec = obs["rec"]
    t_hb = rec.first_heartbeat_in(pilot, obs["t_switch"])
    assert result.exit_reason.startswith(PILOT_TOOK_OVER), result.exit_reason
    assert "operator quit (interrupted by SIGINT)" in result.exit_reason
    assert rec.commanding_from(flight.link.sysid, t_hb + TICK_S) == []
    # no LAND: the vehicle is still flying in the pilot's mode when the flight has ended
    assert vehicle.autopilot.armed and vehicle.autopilot.mode == pilot
    assert _mode_changes_after(vehicle, obs["t_switch"] + 0.5) == []


def test_a_failsafe_land_during_a_link_loss_is_a_takeover(autopilot):
    """The vehicle's failsafe chose LAND while the link was down: once it is back, nothing is sent (not even
    between the link coming back and the first HEARTBEAT), and the flight ends when the vehicle has landed."""
    # PX4: the offboard-loss action Land (COM_OBL_RC_ACT 4); ArduPilot: the GCS failsafe's Land (FS_GCS_ENABLE 5)
    params = {"COM_OBL_RC_ACT": 4} if autopilot == "px4" else {"FS_GCS_ENABLE": 5, "FS_GCS_TIMEOUT": 5.0}

    async def act(flight, vehicle, rec, obs):
        vehicle.outage(8.0)
        await asyncio.sleep(8.0)
        obs["t_back"] = vehicle.t_s
        obs["mode_back"] = vehicle.autopilot.mode

    result, flight, vehicle, obs = _fly(autopilot, act, params=params)
    rec = obs["rec"]
    land = vehicle.autopilot.firmware.land_mode
    assert obs["mode_back"] == land
    assert result.exit_reason.startswith(PILOT_TOOK_OVER) and f"to {land}" in result.exit_reason, result.exit_reason
    assert rec.commanding_from(flight.link.sysid, obs["t_back"]) == []
    assert not vehicle.autopilot.armed


def test_rc_mode_switch_during_the_take_off_climb_is_a_takeover(autopilot):
    """Before OFFBOARD/GUIDED is engaged the watch is on too: no OFFBOARD request, no LAND after the pilot's switch."""
    pilot = PILOT_MODE[autopilot]
    obs: dict = {}

    async def during(flight, vehicle):
        rec = Recorder(vehicle)
        obs["rec"] = rec
        vehicle.rc.connect()
        while not (flight.phase == "takeoff" and -vehicle.sim.state().pos_ned_m[2] > 2.0):
            await asyncio.sleep(0.02)
        obs["t_switch"] = vehicle.t_s
        vehicle.rc.select_mode(pilot)
        await asyncio.sleep(4.0)
        obs["mode"] = vehicle.autopilot.mode
        if autopilot == "px4":
            vehicle.rc.move_sticks(throttle=-0.8)
        else:
            vehicle.rc.select_mode("LAND")

    result, flight, vehicle = run_debug(
        lambda: fly_on_mock(dict(track="hover", duration_s=60.0), autopilot, seed=1, during=during)
    )
    rec = obs["rec"]
    t_hb = rec.first_heartbeat_in(pilot, obs["t_switch"])
    assert result.exit_reason.startswith(PILOT_TOOK_OVER) and f"to {pilot}" in result.exit_reason, result.exit_reason
    assert obs["mode"] == pilot
    assert rec.commanding_from(flight.link.sysid, t_hb + TICK_S) == []
    assert flight.metrics.samples == 0 and not vehicle.autopilot.armed  # never tracked; landed by the pilot


def test_rc_mode_switch_during_brainpilots_own_landing_is_a_takeover(autopilot):
    """The flight is over and brainpilot is landing (the land mode by its LAND): the pilot's switch out of it is
    a takeover too. From the pilot's HEARTBEAT on nothing commanding is sent (PX4: no hold after the disarm)."""
    pilot = PILOT_MODE[autopilot]
    obs: dict = {}

    async def during(flight, vehicle):
        rec = Recorder(vehicle)
        obs["rec"] = rec
        vehicle.rc.connect()
        land = vehicle.autopilot.firmware.land_mode
        while not (flight.phase == "landing" and vehicle.autopilot.mode == land):
            await asyncio.sleep(0.02)
        await asyncio.sleep(1.0)  # descending in the land mode
        obs["t_switch"] = vehicle.t_s
        vehicle.rc.select_mode(pilot)
        await asyncio.sleep(4.0)
        obs["mode"] = vehicle.autopilot.mode
        obs["phase"] = flight.phase
        if autopilot == "px4":
            vehicle.rc.move_sticks(throttle=-0.8)  # the pilot flies it down
        else:
            vehicle.rc.select_mode("LAND")

    result, flight, vehicle = run_debug(
        lambda: fly_on_mock(dict(track="hover", duration_s=8.0), autopilot, seed=1, during=during)
    )
    rec = obs["rec"]
    land = vehicle.autopilot.firmware.land_mode
    t_hb = rec.first_heartbeat_in(pilot, obs["t_switch"])
    assert result.exit_reason.startswith(PILOT_TOOK_OVER), result.exit_reason
    assert f"from {land} to {pilot}" in result.exit_reason, result.exit_reason
    assert obs["mode"] == pilot and obs["phase"] == "pilot"
    assert result.landing == "none" and not result.completed
    assert rec.commanding_from(flight.link.sysid, t_hb + TICK_S) == []
    assert not vehicle.autopilot.armed  # landed by the pilot


def test_a_pilot_mode_chosen_during_a_link_loss_is_never_re_engaged(autopilot):
    """`link_policy = resume` (the default) re-engages OFFBOARD/GUIDED only from where the autopilot's own
    failsafe put the vehicle (PX4 Hold): a mode the safety pilot chose while the link was down is a takeover,
    and no OFFBOARD/GUIDED request goes out when the link comes back."""
    pilot = PILOT_MODE[autopilot]

    async def act(flight, vehicle, rec, obs):
        vehicle.outage(6.0)
        await asyncio.sleep(2.0)
        vehicle.rc.select_mode(pilot)  # the safety pilot takes it while the GCS cannot see
        await asyncio.sleep(4.0)
        obs["t_back"] = vehicle.t_s
        await asyncio.sleep(5.0)
        obs["mode"] = vehicle.autopilot.mode
        if autopilot == "px4":
            vehicle.rc.move_sticks(throttle=-0.8)
        else:
            vehicle.rc.select_mode("LAND")

    result, flight, vehicle, obs = _fly(autopilot, act)
    rec = obs["rec"]
    assert result.exit_reason.startswith(PILOT_TOOK_OVER) and f"to {pilot}" in result.exit_reason, result.exit_reason
    assert obs["mode"] == pilot
    assert rec.commanding_from(flight.link.sysid, obs["t_back"]) == []
    assert not vehicle.autopilot.armed


class _DirectBci:
    """A BCI adapter that hands its commands to the pump in the call that made them (`deliver_to`, as LSL's)."""

    name = "direct"

    def __init__(self) -> None:
        self.receiver = None
        self.done: asyncio.Event | None = None

    async def __aenter__(self):
        self.done = asyncio.Event()
        return self

    async def __aexit__(self, *exc: object) -> None:
        pass

    def deliver_to(self, receiver) -> None:
        self.receiver = receiver

    def make(self, intent) -> None:
        from gcs.core.types import BciCommand

        assert self.receiver is not None, "the pump delivers directly"
        t = asyncio.get_running_loop().time()
        self.receiver(BciCommand(t_s=t, intent=intent, confidence=0.9, source="direct", label=intent.value))

    async def commands(self):
        assert self.done is not None
        await self.done.wait()
        return
        yield


def test_a_bci_command_handed_over_directly_after_a_takeover_sends_nothing():
    from gcs.core.types import Intent
    from gcs.flight.build import BciSpec, SharedControlSpec

    bci = _DirectBci()
    obs: dict = {}

    async def during(flight, vehicle):
        rec = Recorder(vehicle)
        obs["rec"] = rec
        vehicle.rc.connect()
        await _wait_track(flight, 3.0)
        n0 = flight.streamer.immediate_sends
        bci.make(Intent.UP)
        await asyncio.sleep(TICK_S / 4)
        obs["sent_before"] = flight.streamer.immediate_sends - n0
        obs["t_switch"] = vehicle.t_s
        vehicle.rc.select_mode("POSCTL")
        while flight.phase != "pilot":
            await asyncio.sleep(0.01)
        n1 = flight.streamer.immediate_sends
        for intent in (Intent.DOWN, Intent.UP, Intent.DOWN):
            bci.make(intent)  # the operator goes on deciding: the pilot has the vehicle
            await asyncio.sleep(0.3)
        obs["sent_after"] = flight.streamer.immediate_sends - n1
        vehicle.rc.move_sticks(throttle=-0.8)  # the pilot flies it down

    result, flight, _ = run_debug(
        lambda: fly_on_mock(
            dict(track="hover", duration_s=60.0, control="brain"),
            "px4",
            seed=1,
            control=SharedControlSpec("brain"),
            bci=BciSpec(adapter=lambda context: bci),
            during=during,
        )
    )
    rec = obs["rec"]
    assert result.exit_reason.startswith(PILOT_TOOK_OVER), result.exit_reason
    assert obs["sent_before"] == 1  # a command went out at once before the takeover ...
    assert obs["sent_after"] == 0  # ... and none after it
    t_hb = rec.first_heartbeat_in("POSCTL", obs["t_switch"])
    assert rec.commanding_from(flight.link.sysid, t_hb + TICK_S) == []
