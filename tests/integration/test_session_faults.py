"""Protocol-review fixes in gcs.vehicle.session, shown against the in-process mock (virtual time) with extra MAVLink
peers (their own pymavlink MAVLink instances) on the same loopback link: a second component of the vehicle's
system, a second GCS, a rebooting autopilot."""

from __future__ import annotations

import asyncio
import itertools

import pytest
from pymavlink.dialects.v20 import ardupilotmega as mavlink

from gcs.core import clock
from gcs.core.loopback import LoopbackEnd
from gcs.flight.streamer import DOWNLINK_GRACE_S, SetpointStreamer
from gcs.link.codec import Autopilot
from gcs.vehicle.session import CommandError, SessionConfig
from tests.support.mock import session_on_mock

LPN = mavlink.MAVLINK_MSG_ID_LOCAL_POSITION_NED


class _Sink:
    def __init__(self, end: LoopbackEnd) -> None:
        self.end = end

    def write(self, buf: bytes) -> None:
        self.end.send(bytes(buf))


def peer(end: LoopbackEnd, sysid: int, compid: int) -> mavlink.MAVLink:
    """Another MAVLink sender on `end` (what it sends reaches the other end of the loopback pair)."""
    return mavlink.MAVLink(_Sink(end), srcSystem=sysid, srcComponent=compid)


# ---- 1: lock onto the autopilot component -----------------------------------------------------------------------
def test_remote_id_component_neither_chosen_as_vehicle_nor_keeps_the_link_alive():
    async def main():
        async with session_on_mock("px4", seed=1, boot_to_armable_s=0.2, start_mock=False) as rig:
            session = rig.session
            odid = peer(rig.vehicle_end, 1, 236)  # an ArduRemoteID module: same sysid, beats as ArduPilot

            async def beacon():
                while True:
                    odid.send(
                        odid.heartbeat_encode(
                            mavlink.MAV_TYPE_ODID, mavlink.MAV_AUTOPILOT_ARDUPILOTMEGA, 0, 0, mavlink.MAV_STATE_ACTIVE
                        )
                    )
                    odid.send(odid.statustext_encode(mavlink.MAV_SEVERITY_INFO, b"RemoteID: ok"))
                    await asyncio.sleep(0.2)

            rig.spawn(beacon())
            events = rig.events()
            await asyncio.sleep(0.5)  # the module beats first (it boots faster than the autopilot)
            async with rig.mock() as vehicle:
                await session.wait_heartbeat(5.0)
                picked = (session.target_system, session.target_component, session.autopilot)
                await asyncio.sleep(2.0)
                assert session.link_ok
                t_out = asyncio.get_running_loop().time()
                vehicle.set_link_outage(True)  # the autopilot falls silent; the module keeps talking
                await asyncio.sleep(2.0)
                lost = [t for k, t, _ in events if k == "link_lost"]
                return picked, lost, t_out, session.link_ok, getattr(session, "other_component_msgs", 0), session.mode

    picked, lost, t_out, link_ok, others, mode = clock.run(main(), float("inf"))
    assert picked == (1, 1, Autopilot.PX4)
    assert not link_ok and len(lost) == 1 and 0 < lost[0] - t_out <= 1.5
    assert others >= 20
    assert mode != "UNKNOWN"  # the mode came from the autopilot's heartbeats


def test_command_ack_from_another_component_does_not_answer_our_command():
    async def main():
        async with session_on_mock(
            "px4", seed=1, boot_to_armable_s=0.2, config=SessionConfig(ack_timeout_s=0.3, retries=0)
        ) as rig:
            link, session = rig.link, rig.session
            gimbal = peer(rig.vehicle_end, 1, 154)
            await session.wait_heartbeat(5.0)
            await asyncio.sleep(1.0)
            # the autopilot never hears the command (uplink dropped), but a gimbal ACKs that command id
            original = link.transport.send
            link.transport.send = lambda data: None
            loop = asyncio.get_running_loop()
            loop.call_later(
                0.05,
                lambda: gimbal.send(
                    gimbal.command_ack_encode(
                        mavlink.MAV_CMD_DO_SET_MODE, mavlink.MAV_RESULT_ACCEPTED, 0, 0, link.sysid, link.compid
                    )
                ),
            )
            with pytest.raises(CommandError) as exc:
                await session.command(mavlink.MAV_CMD_DO_SET_MODE, 1, 4, 3, what="set mode")
            link.transport.send = original
            return exc.value.result

    assert clock.run(main(), float("inf")) is None  # no ACK from the autopilot: not the gimbal's ACCEPTED


# ---- 2: stream rates lowered by another GCS are restored ----------------------------------------------------------
def _rate_after_other_gcs(personality: str, lower) -> tuple[float, float, float, int]:
    async def main():
        async with session_on_mock(personality, seed=2, boot_to_armable_s=0.2) as rig:
            link, session = rig.link, rig.session
            mavproxy = peer(rig.gcs_end, 255, 190)  # a second GCS on the same vehicle link
            arrivals: list[float] = []
            loop = asyncio.get_running_loop()
            link.add_handler(lambda m: arrivals.append(loop.time()) if m.get_msgId() == LPN else None)

            def rate(t0: float, t1: float) -> float:
                return sum(t0 <= t < t1 for t in arrivals) / (t1 - t0)

            await session.wait_heartbeat(5.0)
            await asyncio.sleep(5.0)
            t = loop.time()
            before = rate(t - 2.0, t)
            lower(mavproxy)
            await asyncio.sleep(0.5)
            lowered = rate(t + 0.1, t + 0.5)
            await asyncio.sleep(3.5)  # restored "within a few seconds" ...
            await asyncio.sleep(2.0)
            t2 = loop.time()
            return before, lowered, rate(t2 - 2.0, t2), getattr(session, "rate_rerequests", 1)

    return clock.run(main(), float("inf"))


def test_ardupilot_rate_lowered_by_mavproxy_request_data_stream_is_restored():
    def lower(mp):
        # what MAVProxy sends every 15 s: REQUEST_DATA_STREAM ALL at 4 Hz (the mock honours it for ArduPilot)
        mp.send(mp.request_data_stream_encode(1, 1, mavlink.MAV_DATA_STREAM_ALL, 4, 1))

    before, lowered, after, rerequests = _rate_after_other_gcs("ardupilot", lower)
    assert before == pytest.approx(20.0, abs=2.0)
    assert lowered == pytest.approx(4.0, abs=2.6)  # the other GCS did lower it ...
    assert after == pytest.approx(20.0, abs=2.0)  # ... and the session brought it back
    assert 1 <= rerequests <= 6  # LOCAL_POSITION_NED, ATTITUDE (+ a few), not a flood


def test_px4_rate_lowered_by_another_gcs_set_message_interval_is_restored():
    def lower(mp):
        mp.send(mp.command_long_encode(1, 1, mavlink.MAV_CMD_SET_MESSAGE_INTERVAL, 0, LPN, 250_000, 0, 0, 0, 0, 0))

    before, lowered, after, rerequests = _rate_after_other_gcs("px4", lower)
    assert before == pytest.approx(20.0, abs=2.0) and lowered == pytest.approx(4.0, abs=2.6)
    assert after == pytest.approx(20.0, abs=2.0) and 1 <= rerequests <= 3


# ---- 3: reboot (time_boot_ms backwards) and reordered samples ------------------------------------------------------
def test_reboot_clears_vehicle_state_rerequests_streams_and_is_announced():
    async def main():
        async with session_on_mock("px4", seed=3, boot_to_armable_s=0.2, start_mock=False) as rig:
            link, session = rig.link, rig.session
            events = rig.events()
            loop = asyncio.get_running_loop()
            quats: list[float] = []
            link.add_handler(lambda m: quats.append(loop.time()) if m.get_type() == "ATTITUDE_QUATERNION" else None)
            async with rig.mock():
                await session.wait_heartbeat(5.0)
                await session.wait_ready(20.0)
                await asyncio.sleep(6.0)  # > 5 s of vehicle time since boot
                session.set_origin(session.local_position_ned_m())
                origin = session.origin_ned_m
                assert session.state.home_lat_lon_alt is not None
            # the autopilot restarts at once (same link, no outage long enough to be a link loss)
            snap: list = []

            def on_reboot(m):  # runs right after the session's own handler
                if getattr(session, "reboots", 0) and not snap:
                    snap.append(
                        (
                            session.state.home_lat_lon_alt,
                            session.readiness.problems(loop.time()),
                            session.state.time_boot_ms,
                        )
                    )

            link.add_handler(on_reboot)
            async with rig.mock(seed=4):
                t_reboot = loop.time()
                await session.wait_until(lambda: bool(snap), 2.0)
                right_after = snap[0] if snap else (session.state.home_lat_lon_alt, [], session.state.time_boot_ms)
                await asyncio.sleep(5.0)
                quats_late = sum(t > loop.time() - 2.0 for t in quats)
                home_again = session.state.home_lat_lon_alt
                await session.wait_ready(10.0)
                return (
                    events,
                    t_reboot,
                    right_after,
                    quats_late,
                    home_again,
                    origin,
                    session.origin_ned_m,
                    session.link_losses,
                )

    events, t_reboot, right_after, quats_late, home_again, origin, origin_after, losses = clock.run(
        main(), float("inf")
    )
    rebooted = [(t, txt) for k, t, txt in events if k == "rebooted"]
    assert len(rebooted) == 1 and rebooted[0][0] - t_reboot < 1.0, events
    home, problems, boot_ms = right_after
    assert home is None and "home position not set" in problems and boot_ms < 2000
    assert quats_late == 0  # PX4 restarted with its defaults: our trimming was re-sent
    assert home_again is not None  # home re-requested and received
    assert origin_after == origin and losses == 0


def test_reordered_or_duplicated_samples_never_move_time_backwards():
    async def main():
        async with session_on_mock("px4", seed=5, boot_to_armable_s=0.2, start_mock=False) as rig:
            session = rig.session
            twin = peer(rig.vehicle_end, 1, 1)  # the same autopilot heard again via a slower redundant link
            boot_ms: list[int] = []

            async def watch():
                async for st in session.states.subscribe(maxsize=1000):
                    boot_ms.append(st.time_boot_ms)

            rig.spawn(watch())
            async with rig.mock():
                await session.wait_heartbeat(5.0)
                await asyncio.sleep(2.0)
                for _ in range(10):
                    newest = session.state.time_boot_ms
                    twin.send(twin.local_position_ned_encode(newest - 300, 99.0, 99.0, -99.0, 0, 0, 0))
                    twin.send(twin.local_position_ned_encode(newest, 99.0, 99.0, -99.0, 0, 0, 0))
                    twin.send(twin.attitude_encode(newest - 100, 3.0, 0, 0, 0, 0, 0))
                    await asyncio.sleep(0.13)
                    assert session.local_position_ned_m()[0] != 99.0 and session.state.roll_rad != 3.0
                await asyncio.sleep(0.5)
                return boot_ms, getattr(session, "reboots", 0), getattr(session, "stale_samples", 0)

    boot_ms, reboots, stale = clock.run(main(), float("inf"))
    assert len(boot_ms) > 40 and all(b >= a for a, b in itertools.pairwise(boot_ms))
    assert reboots == 0 and stale >= 20


def test_wait_ready_needs_a_recent_ekf_status_report():
    async def main():
        async with session_on_mock("ardupilot", seed=6, boot_to_armable_s=0.2) as rig:
            link, session = rig.link, rig.session
            await session.wait_heartbeat(5.0)
            await session.wait_ready(30.0)
            # from now on EKF_STATUS_REPORT never reaches the session (everything else does)
            link.remove_handler(session._on_message)
            link.add_handler(lambda m: None if m.get_type() == "EKF_STATUS_REPORT" else session._on_message(m))
            await asyncio.sleep(2.0)
            fresh = session.readiness.problems(asyncio.get_running_loop().time())
            await asyncio.sleep(2.0)
            stale = session.readiness.problems(asyncio.get_running_loop().time())
            with pytest.raises(Exception, match="EKF_STATUS_REPORT stale"):
                await session.wait_ready(2.0)
            return fresh, stale, session.estimator_flags

    fresh, stale, flags = clock.run(main(), float("inf"))
    assert fresh == [] and flags is not None and stale == ["EKF_STATUS_REPORT stale"]


# ---- 5: a downlink hiccup must not end OFFBOARD --------------------------------------------------------------------
def _downlink_hiccup(grace_s: float, quiet_s: float):

    async def main():
        async with session_on_mock("px4", seed=7, boot_to_armable_s=0.2, start_mock=False) as rig:
            session = rig.session
            events = rig.events()
            loop = asyncio.get_running_loop()
            streamer = SetpointStreamer(session, downlink_grace_s=grace_s)
            rig.spawn(streamer.run())
            async with rig.mock() as vehicle:
                await session.wait_heartbeat(5.0)
                await session.wait_ready(30.0)
                await session.arm()
                await session.takeoff(5.0)
                await session.start_offboard(streamer)
                await asyncio.sleep(2.0)
                assert vehicle.autopilot.mode_name == "OFFBOARD"
                t_quiet = loop.time()
                rig.vehicle_end.blocked = True  # downlink only: the vehicle still hears us
                modes = []
                sent = []
                for _ in range(int(quiet_s / 0.25)):
                    await asyncio.sleep(0.25)
                    modes.append(vehicle.autopilot.mode_name)
                    sent.append((loop.time() - t_quiet, streamer.setpoints_sent))
                rig.vehicle_end.blocked = False
                await asyncio.sleep(1.0)
                lost = [t - t_quiet for k, t, _ in events if k == "link_lost"]
                return modes, lost, sent, session.mode, -session.state.pos_ned_m[2]

    return clock.run(main(), float("inf"))


def test_downlink_hiccup_keeps_offboard_with_grace():
    modes, lost, _sent, mode_after, alt = _downlink_hiccup(grace_s=DOWNLINK_GRACE_S, quiet_s=2.5)
    assert len(lost) == 1 and lost[0] <= 1.5  # still reported within 1.5 s
    assert set(modes) == {"OFFBOARD"} and mode_after == "OFFBOARD"
    assert abs(alt - 5.0) < 1.0


def test_downlink_silence_beyond_the_grace_stops_the_stream():
    modes, lost, sent, _, _ = _downlink_hiccup(grace_s=DOWNLINK_GRACE_S, quiet_s=5.0)
    assert len(lost) == 1 and lost[0] <= 1.5
    n_at = {round(t, 2): n for t, n in sent}
    assert n_at[2.75] - n_at[1.75] >= 15  # holds kept flowing after the loss report ...
    assert n_at[3.0] == n_at[5.0]  # ... until 1.5 + 1.3 s of downlink silence
    assert modes[-1] != "OFFBOARD"  # PX4 then leaves OFFBOARD (COM_OF_LOSS_T) as it should


def test_without_grace_a_downlink_hiccup_ends_offboard():
    """The behaviour the grace fixes (and the default until the Flight opts in)."""
    modes, lost, _, _, _ = _downlink_hiccup(grace_s=0.0, quiet_s=2.75)
    assert len(lost) == 1 and lost[0] <= 1.5
    assert modes[-1] != "OFFBOARD"
