"""gcs.vehicle.watch: which component is the vehicle, and the link-loss watch, fed frames directly (virtual time)."""

from __future__ import annotations

import asyncio

from pymavlink.dialects.v20 import ardupilotmega as mavlink

from gcs.core import clock
from gcs.core.topic import Topic
from gcs.link.codec import Autopilot
from gcs.vehicle.config import SessionConfig
from gcs.vehicle.events import EventKind, SessionEvent
from gcs.vehicle.watch import LinkWatch
from tests.support.fakes import idle_link

HB, LPN = mavlink.MAVLINK_MSG_ID_HEARTBEAT, mavlink.MAVLINK_MSG_ID_LOCAL_POSITION_NED


def _frame(sysid: int, compid: int, msg):
    """`msg` as received from sysid/compid (packed and parsed, so the header is real)."""
    buf = msg.pack(mavlink.MAVLink(None, srcSystem=sysid, srcComponent=compid))
    return mavlink.MAVLink(None).parse_char(buf)


def _heartbeat(mav_type: int, autopilot: int):
    return mavlink.MAVLink_heartbeat_message(mav_type, autopilot, 0, 0, mavlink.MAV_STATE_ACTIVE, 3)


def _position():
    return mavlink.MAVLink_local_position_ned_message(0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0)


def _run(scenario):
    async def main():
        events: Topic[SessionEvent] = Topic("events")
        got: list[SessionEvent] = []

        async def collect():
            async for ev in events.subscribe(maxsize=32):
                got.append(ev)

        task = asyncio.create_task(collect())
        await asyncio.sleep(0)
        try:
            return await scenario(LinkWatch(idle_link(), SessionConfig(), events)), got
        finally:
            await asyncio.sleep(0)
            task.cancel()

    return clock.run(main(), speedup=float("inf"))


def test_the_first_autopilot_heartbeat_of_component_1_picks_the_vehicle():
    async def scenario(w: LinkWatch):
        ours = _frame(245, 190, _heartbeat(mavlink.MAV_TYPE_GCS, mavlink.MAV_AUTOPILOT_INVALID))
        remote_id = _frame(1, 236, _heartbeat(mavlink.MAV_TYPE_ODID, mavlink.MAV_AUTOPILOT_ARDUPILOTMEGA))
        before = (w.accept(ours), w.accept(remote_id), w.target_system)
        picked = w.accept(_frame(1, 1, _heartbeat(mavlink.MAV_TYPE_QUADROTOR, mavlink.MAV_AUTOPILOT_PX4)))
        later = _frame(2, 1, _heartbeat(mavlink.MAV_TYPE_QUADROTOR, mavlink.MAV_AUTOPILOT_ARDUPILOTMEGA))
        after = (
            w.accept(remote_id),
            w.accept(_frame(1, 236, _position())),
            w.accept(later),
            w.accept(_frame(1, 1, _position())),
        )
        return before, picked, after, (w.target_system, w.target_component, w.autopilot, w.vehicle_type), w

    (before, picked, after, identity, w), events = _run(scenario)
    assert before == (False, False, 0)
    assert picked and identity == (1, 1, Autopilot.PX4, mavlink.MAV_TYPE_QUADROTOR)
    assert after == (False, False, False, True)  # other components and systems are not the vehicle
    assert w.other_component_msgs == 2
    assert [(e.kind, e.text) for e in events] == [(EventKind.AUTOPILOT, "px4")]


def test_silence_for_the_timeout_is_a_loss_and_the_next_message_regains_the_link():
    async def scenario(w: LinkWatch):
        loop = asyncio.get_running_loop()
        t0 = loop.time()
        first = w.heard(HB, t0)  # first contact is not a regain
        w.heard(LPN, t0)
        early = w.check_silence(t0 + 1.4)
        lost = w.check_silence(t0 + 1.5)
        again = w.check_silence(t0 + 3.0)  # reported once
        ok_while_lost = w.link_ok
        await asyncio.sleep(0.5)
        seen = (w.seen_within(LPN, 0.6), w.seen_within(LPN, 0.4))
        w.forget_telemetry()
        forgotten = (w.seen_within(HB, 1.0), w.seen_within(LPN, 1.0))
        regained = w.heard(HB, loop.time())
        return (first, early, lost, again, ok_while_lost, regained, w.link_ok, w.link_losses), seen, forgotten

    (flags, seen, forgotten), events = _run(scenario)
    assert flags == (False, False, True, False, False, True, True, 1)
    assert seen == (True, False) and forgotten == (True, False)
    assert [e.kind for e in events] == ["link_lost", "link_regained"]
    assert events[0].text == "no data from the vehicle for 1.5 s"


def test_hostile_telemetry_samples_are_dropped_and_counted():
    """NaN/inf or absurd LOCAL_POSITION_NED, ATTITUDE and HOME_POSITION never reach the state (fuzzing found a NaN
    position published as is); plausible ones still do."""
    from gcs.vehicle.session import VehicleSession

    async def main():
        session = VehicleSession(idle_link())
        on = session._on_message
        on(_frame(1, 1, _heartbeat(mavlink.MAV_TYPE_QUADROTOR, mavlink.MAV_AUTOPILOT_PX4)))
        nan, inf = float("nan"), float("inf")
        on(_frame(1, 1, mavlink.MAVLink_local_position_ned_message(10, nan, 0.0, 0.0, 0.0, 0.0, 0.0)))
        on(_frame(1, 1, mavlink.MAVLink_local_position_ned_message(20, 1e30, 0.0, 0.0, 0.0, 0.0, 0.0)))
        on(_frame(1, 1, mavlink.MAVLink_attitude_message(30, 0.0, 0.0, inf, 0.0, 0.0, 0.0)))
        on(_frame(1, 1, mavlink.MAVLink_home_position_message(0, 0, 0, nan, 0.0, 0.0, [1, 0, 0, 0], 0, 0, 0)))
        hostile = (session.state, session.rejected_samples, session.telemetry.home_known)
        on(_frame(1, 1, mavlink.MAVLink_local_position_ned_message(40, 1.0, 2.0, -3.0, 0.5, 0.0, 0.0)))
        on(_frame(1, 1, mavlink.MAVLink_attitude_message(50, 0.0, 0.0, 1.0, 0.0, 0.0, 0.0)))
        session.close()
        return hostile, session.state

    (state, rejected, home_known), good = clock.run(main(), speedup=float("inf"))
    assert rejected == 4 and not home_known
    assert state.pos_ned_m == (0.0, 0.0, 0.0) and state.yaw_rad == 0.0
    assert good.pos_ned_m == (1.0, 2.0, -3.0) and good.yaw_rad == 1.0
