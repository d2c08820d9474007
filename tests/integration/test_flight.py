"""Whole flights against the in-process mock (sitl_mock.runner.MockVehicle) on virtual time, in asyncio debug
mode: link outage per policy, producer death -> hold, geofence, denials, abort."""

from __future__ import annotations

import asyncio
import math

import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from gcs.core.types import Setpoint, VehicleState
from gcs.flight.safety import SafetyConfig, SafetyEnvelope
from gcs.flight.streamer import SetpointStreamer
from gcs.flight.topics import ControlStep
from gcs.vehicle.session import CommandError
from tests.support.harness import run_debug
from tests.support.mock import SessionRig, fly_on_mock, session_on_mock


def _speed(vehicle) -> float:
    v = vehicle.sim.state().vel_ned_m_s
    return math.hypot(v[0], v[1])


def _pos(vehicle):
    return vehicle.sim.state().pos_ned_m


def fly_with(autopilot: str, config_kw: dict, during=None):
    """Fly a Flight against an in-process mock (seed 1); `during(flight, vehicle)` runs as an extra flight task."""
    return run_debug(lambda: fly_on_mock(config_kw, autopilot, seed=1, during=during))


async def _wait_track(flight, t_s: float) -> None:
    while not (flight.phase == "track" and flight.metrics.duration_s >= t_s):
        await asyncio.sleep(0.05)


def test_outage_mid_flight_resume_policy(autopilot):
    obs: dict = {}

    async def during(flight, vehicle):
        loop = asyncio.get_running_loop()
        await _wait_track(flight, 8.0)
        events = []

        async def watch():
            async for ev in flight.session.events.subscribe(maxsize=64):
                events.append((ev.kind, ev.t_s))

        w = asyncio.create_task(watch())
        obs["speed_before"] = _speed(vehicle)
        t0 = loop.time()
        vehicle.outage(3.0)
        await asyncio.sleep(2.9)
        obs["speed_end_of_outage"] = _speed(vehicle)
        obs["mock_mode_in_outage"] = vehicle.autopilot.mode_name
        obs["streamed_while_lost"] = flight.streamer.setpoints_sent
        await asyncio.sleep(0.05)
        obs["streamed_while_lost"] = flight.streamer.setpoints_sent - obs["streamed_while_lost"]
        await asyncio.sleep(1.0)
        obs["events"] = [(k, t - t0) for k, t in events]
        w.cancel()

    result, _, vehicle = fly_with(autopilot, dict(track="line", speed_m_s=4.0, link_policy="resume"), during)
    lost = [t for k, t in obs["events"] if k == "link_lost"]
    assert lost and lost[0] <= 1.5, obs["events"]
    assert [k for k, _ in obs["events"] if k.startswith("link_")][:2] == ["link_lost", "link_regained"]
    assert obs["speed_before"] > 2.0 and obs["speed_end_of_outage"] < 0.5, obs  # the mock's failsafe holds
    assert obs["streamed_while_lost"] == 0
    assert result.completed, result.exit_reason
    assert result.link_losses == 1 and result.laps == 1
    assert not vehicle.autopilot.armed
    end = _pos(vehicle)
    assert abs(end[0] - 100.0) < 2.0 and abs(end[1]) < 2.0  # the line was finished after the outage


def test_outage_mid_flight_abort_policy_lands_with_a_clear_message():
    async def during(flight, vehicle):
        await _wait_track(flight, 8.0)
        vehicle.outage(3.0)

    result, _, vehicle = fly_with("ardupilot", dict(track="line", speed_m_s=4.0, link_policy="abort"), during)
    assert not result.completed and result.exit_reason == "link lost"
    assert result.link_losses == 1
    assert not vehicle.autopilot.armed and -_pos(vehicle)[2] < 0.3
    assert _pos(vehicle)[0] < 80.0  # it did not finish the line


def test_abort_request_lands_before_exit():
    async def during(flight, vehicle):
        await _wait_track(flight, 5.0)
        flight.abort.request("interrupted by SIGINT")

    result, _, vehicle = fly_with("px4", dict(track="line", speed_m_s=4.0), during)
    assert not result.completed and "SIGINT" in result.exit_reason
    assert not vehicle.autopilot.armed and vehicle.autopilot.mode_name == "AUTO.LOITER"  # hold after landing


def test_abort_request_with_hold_action_holds():
    async def during(flight, vehicle):
        await _wait_track(flight, 5.0)
        flight.abort.request("interrupted by SIGTERM")

    result, _, vehicle = fly_with("px4", dict(track="line", speed_m_s=4.0, signal_action="hold"), during)
    assert not result.completed and "holding" in result.exit_reason
    assert vehicle.autopilot.armed and vehicle.autopilot.mode_name == "AUTO.LOITER"


async def _airborne_offboard(rig: SessionRig, safety: SafetyConfig | None = None) -> SetpointStreamer:
    """A setpoint streamer on the rig's session (a rig task), the vehicle armed, 5 m up and taking setpoints."""
    session = rig.session
    streamer = SetpointStreamer(session, SafetyEnvelope(safety or SafetyConfig()))
    rig.spawn(streamer.run())
    await session.wait_heartbeat(10)
    await session.wait_ready(120)
    if rig.autopilot == "ardupilot":
        await session.set_mode("GUIDED")
    await session.arm(retry_for_s=30)
    await session.takeoff(5.0)
    await session.start_offboard(streamer)
    return streamer


def test_killing_the_producer_makes_the_vehicle_hold(autopilot):
    async def main():
        async with session_on_mock(autopilot, seed=2) as rig:
            vehicle, session = rig.vehicle, rig.session
            loop = asyncio.get_running_loop()
            streamer = await _airborne_offboard(rig)

            async def producer():  # flies north at 5 m/s, forever
                t0 = loop.time()
                start = session.state.pos_ned_m
                while True:
                    t = loop.time() - t0
                    v = min(5.0, t)
                    streamer.submit(
                        Setpoint(
                            t_s=loop.time(),
                            pos_ned_m=(start[0] + 5.0 * max(0.0, t - 2.5), 0.0, -5.0),
                            vel_ned_m_s=(v, 0.0, 0.0),
                            yaw_rad=0.0,
                        )
                    )
                    await asyncio.sleep(0.05)

            p = rig.spawn(producer())
            await asyncio.sleep(10.0)
            speed_before = _speed(vehicle)
            t_kill = loop.time()
            p.cancel()
            sent = []

            async def watch():
                async for sp in streamer.sent.subscribe(maxsize=64):
                    sent.append((loop.time() - t_kill, sp))

            w = rig.spawn(watch())
            await asyncio.sleep(0.5 + 0.06)
            pos_at_hold = _pos(vehicle)
            await asyncio.sleep(6.0)
            end, speed_end = _pos(vehicle), _speed(vehicle)
            w.cancel()
            return speed_before, sent, pos_at_hold, end, speed_end, streamer.stale_events

    speed_before, sent, pos_at_hold, end, speed_end, stale_holds = run_debug(main)
    assert speed_before > 4.0
    assert stale_holds == 1  # one stale hold: the producer's last setpoint went stale once
    holds = [(t, sp) for t, sp in sent if sp.vel_ned_m_s == (0.0, 0.0, 0.0)]
    assert holds and holds[0][0] <= 0.5 + 0.051  # hold commanded within 0.5 s (+ one period)
    assert all(sp.vel_ned_m_s == (0.0, 0.0, 0.0) for t, sp in sent if t > 0.56)  # never flies on
    hold_n = holds[0][1].pos_ned_m[0]
    assert abs(end[0] - hold_n) < 1.0 and speed_end < 0.3  # it stopped where the hold was commanded
    assert end[0] - pos_at_hold[0] < 4.0  # braking distance, not flying on at 5 m/s


def test_a_clean_flight_reports_no_stale_hold(autopilot):
    """The holds before the first setpoint (the pre-offboard stream) and after the control task ends (landing)
    are holds on purpose, not stale setpoints: a flight with no loss and no outage counts none."""
    result, flight, _ = fly_with(autopilot, dict(track="line", speed_m_s=4.0))
    assert result.completed, result.exit_reason
    assert result.link_losses == 0 and result.stale_holds == 0
    assert flight.streamer.holds_sent > 0  # it did stream holds, only none of them stale


def test_geofence_closed_loop_never_lets_the_vehicle_past_it():
    fence = SafetyConfig(fence="cylinder", fence_radius_m=40.0, fence_margin_m=8.0, max_speed_xy_m_s=6.0)

    async def main():
        async with session_on_mock("px4", seed=3) as rig:
            vehicle = rig.vehicle
            loop = asyncio.get_running_loop()
            streamer = await _airborne_offboard(rig, fence)
            max_r = 0.0
            # push outward in several directions: position far outside + outward velocity
            for heading in (0.0, 2.0, 4.0):
                t_end = loop.time() + 15.0
                while loop.time() < t_end:
                    c, s = math.cos(heading), math.sin(heading)
                    streamer.submit(
                        Setpoint(
                            t_s=loop.time(),
                            pos_ned_m=(200 * c, 200 * s, -5.0),
                            vel_ned_m_s=(6 * c, 6 * s, 0.0),
                            yaw_rad=heading,
                        )
                    )
                    n, e, _ = _pos(vehicle)
                    max_r = max(max_r, math.hypot(n, e))
                    await asyncio.sleep(0.05)
            return max_r, streamer.envelope.fence_clamps

    max_r, clamps = run_debug(main)
    assert 25.0 < max_r <= 40.0, max_r  # it went out to the fence, never past it
    assert clamps > 100


@settings(max_examples=200, deadline=None)
@given(
    n=st.floats(-80, 80),
    e=st.floats(-80, 80),
    sn=st.floats(-1e4, 1e4),
    se=st.floats(-1e4, 1e4),
    vn=st.floats(-50, 50),
    ve=st.floats(-50, 50),
)
def test_streamer_output_positions_stay_inside_the_fence(n, e, sn, se, vn, ve):
    env = SafetyEnvelope(SafetyConfig(fence="cylinder", fence_radius_m=50.0, fence_margin_m=5.0))
    streamer = SetpointStreamer(object(), env)
    state = VehicleState(t_s=0.0, pos_ned_m=(n, e, -5.0))
    streamer.submit(Setpoint(t_s=0.0, pos_ned_m=(sn, se, -5.0), vel_ned_m_s=(vn, ve, 0.0), yaw_rad=0.0))
    sp, _ = streamer.choose(0.1, state)
    out = env.apply(sp, state)
    assert math.hypot(out.pos_ned_m[0], out.pos_ned_m[1]) <= 50.0 + 1e-6
    r = math.hypot(n, e)
    if r > 45.0:  # past the braking line: never an outward velocity
        v_out = (out.vel_ned_m_s[0] * n + out.vel_ned_m_s[1] * e) / r
        assert v_out <= 1e-6


@pytest.mark.parametrize("autopilot,reason", [("px4", "heading estimate not stable"), ("ardupilot", "PreArm")])
def test_arming_denial_reaches_the_user_with_the_autopilots_reason(autopilot, reason):
    async def main():
        async with session_on_mock(autopilot, seed=4) as rig:
            await rig.session.wait_heartbeat(10)
            await asyncio.sleep(0.5)
            with pytest.raises(CommandError) as info:
                await rig.session.arm(retry_for_s=0.0)  # too early after boot: refused
            return info.value, rig.vehicle.autopilot.armed

    err, armed = run_debug(main)
    assert not armed
    assert err.result in (1, 2, 4) and reason in str(err) and str(err).startswith("arming")


def test_flight_ends_with_the_autopilots_arming_refusal():
    async def main():
        result, _, vehicle = await fly_on_mock(
            dict(track="hover", duration_s=5.0, arm_retry_s=5.0),
            "px4",
            seed=6,
            params={"BAT1_CAPACITY": 0.2},  # a 0.2 mAh battery: critical within seconds
        )
        return result, vehicle.autopilot.armed

    result, armed = run_debug(main)
    assert not result.completed and not armed
    assert result.exit_reason.startswith("arming denied") and "battery" in result.exit_reason, result.exit_reason


def test_abort_during_takeoff_is_not_a_completed_flight():
    async def during(flight, vehicle):
        while flight.phase != "takeoff":
            await asyncio.sleep(0.05)
        await asyncio.sleep(1.0)
        flight.abort.request("interrupted by SIGINT")

    result, _, vehicle = fly_with("ardupilot", dict(track="hover", duration_s=30.0), during)
    assert not result.completed and "SIGINT" in result.exit_reason
    assert result.samples == 0  # never started the track
    assert not vehicle.autopilot.armed and -_pos(vehicle)[2] < 0.3


class _Scripted:
    """A custom controller: the reference position shifted 2 m east."""

    name = "scripted"

    def __init__(self) -> None:
        self.resets = 0
        self.steps = 0
        self.dts: list[float] = []

    def reset(self, state) -> None:
        self.resets += 1

    def step(self, t_s, dt_s, state, ref):
        self.steps += 1
        self.dts.append(dt_s)
        n, e, d = ref.pos_ned_m
        return ControlStep(
            t_s, Setpoint(t_s=t_s, pos_ned_m=(n, e + 2.0, d), vel_ned_m_s=ref.vel_ned_m_s, yaw_rad=ref.yaw_rad)
        )


def test_custom_controller_and_observer_task_plug_in():
    law = _Scripted()
    seen: dict = {"steps": 0, "refs": 0, "tracking": []}

    async def observer(feed):  # an observer task, like a Rerun or zenoh sink
        async def count(topic, key):
            async for value in topic.subscribe(maxsize=4):
                if key == "tracking":
                    seen[key].append(value)
                else:
                    seen[key] += 1

        await asyncio.gather(
            count(feed.control, "steps"), count(feed.reference, "refs"), count(feed.tracking, "tracking")
        )

    result, _, _ = run_debug(
        lambda: fly_on_mock(
            dict(track="line", speed_m_s=5.0, control="scripted"), "px4", seed=7, control=law, tasks=[observer]
        )
    )
    assert result.completed and result.control == "scripted"
    assert law.resets == 1 and law.steps > 200 and seen["steps"] > 100 and seen["refs"] > 100
    # dt comes from vehicle timestamps (LOCAL_POSITION_NED requested at 20 Hz)
    assert sorted(law.dts)[len(law.dts) // 2] == pytest.approx(0.05, abs=0.011)
    assert result.rms_cross_track_m == pytest.approx(2.0, abs=0.3)  # flew the shifted line, and we measured it
    # the observers saw the summary's own tracking error: 2 m right of the line
    mid = [e.cross_track_m for e in seen["tracking"][len(seen["tracking"]) // 4 : -len(seen["tracking"]) // 4]]
    assert mid and all(abs(x - 2.0) < 0.5 for x in mid)
