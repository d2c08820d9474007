"""gcs.vehicle.session + gcs.flight.streamer against a scripted autopilot on a loopback pair, in virtual time."""

from __future__ import annotations

import asyncio

import pytest
from pymavlink.dialects.v20 import ardupilotmega as mavlink

from gcs.core import clock
from gcs.core.types import Setpoint
from gcs.flight.safety import SafetyConfig, SafetyEnvelope
from gcs.flight.streamer import SetpointStreamer
from gcs.link import codec
from gcs.vehicle.session import CommandError, LinkLostError, SessionConfig
from tests.support.fakes import fake_link
from tests.support.mock import session_on

PX4, APM = mavlink.MAV_AUTOPILOT_PX4, mavlink.MAV_AUTOPILOT_ARDUPILOTMEGA
ARM = mavlink.MAV_CMD_COMPONENT_ARM_DISARM


def run_virtual(scenario, autopilot=PX4, stream=True, config=None):
    """Run `scenario(session, vehicle)` with link/session/vehicle tasks around it, on virtual time."""

    async def main():
        async with (
            fake_link(autopilot=autopilot, stream_without_request=stream) as (gcs_end, vehicle),
            session_on(gcs_end, config) as rig,
        ):
            await rig.session.wait_heartbeat(5.0)
            return await scenario(rig.session, vehicle)

    return clock.run(main(), speedup=float("inf"))


def test_ardupilot_gets_stream_requests_then_telemetry():
    async def scenario(s, v):
        assert s.autopilot == codec.Autopilot.ARDUPILOT
        assert await s.wait_until(lambda: s.seen_within(mavlink.MAVLINK_MSG_ID_LOCAL_POSITION_NED, 0.5), 5.0)
        v.pos = (1.0, 2.0, -3.0)
        await asyncio.sleep(1.5)
        return s.state, v

    state, v = run_virtual(scenario, autopilot=APM, stream=False)
    assert v.of_type("REQUEST_DATA_STREAM"), "ArduPilot streams nothing until asked"
    intervals = {int(m.param1): m.param2 for m in v.commands(mavlink.MAV_CMD_SET_MESSAGE_INTERVAL)}
    assert intervals[mavlink.MAVLINK_MSG_ID_LOCAL_POSITION_NED] == pytest.approx(50_000)
    assert mavlink.MAVLINK_MSG_ID_EKF_STATUS_REPORT in intervals
    assert state.pos_ned_m == pytest.approx((1.0, 2.0, -3.0))
    assert state.yaw_rad == pytest.approx(0.5) and state.battery_v == pytest.approx(12.6)
    assert state.link_age_s < 0.2


def test_lost_acks_are_retried_with_confirmation_counter():
    async def scenario(s, v):
        copies = []

        def on_command(msg):
            if msg.command != ARM:
                return mavlink.MAV_RESULT_ACCEPTED
            copies.append(msg.confirmation)
            if len(copies) < 3:
                return None  # "lost"
            v.armed = True
            return mavlink.MAV_RESULT_ACCEPTED

        v.on_command = on_command
        await s.arm()
        return copies, s.commands_retried, s.armed

    copies, retried, armed = run_virtual(scenario)
    assert copies == [0, 1, 2] and retried == 2 and armed


def test_in_progress_waits_for_the_final_ack_without_resending():
    async def scenario(s, v):
        loop = asyncio.get_running_loop()

        def on_command(msg):
            if msg.command == mavlink.MAV_CMD_PREFLIGHT_CALIBRATION:
                v.ack(msg.command, mavlink.MAV_RESULT_IN_PROGRESS, 10)
                loop.call_later(2.5, v.ack, msg.command, mavlink.MAV_RESULT_ACCEPTED)
                return None
            return mavlink.MAV_RESULT_ACCEPTED

        v.on_command = on_command
        t0 = loop.time()
        ack = await s.command(mavlink.MAV_CMD_PREFLIGHT_CALIBRATION, 0, 0, 0, 0, 0, 0, 0, what="calibrate")
        return ack.result, loop.time() - t0, len(v.commands(mavlink.MAV_CMD_PREFLIGHT_CALIBRATION))

    result, waited, sent = run_virtual(scenario)
    assert result == mavlink.MAV_RESULT_ACCEPTED and 2.4 < waited < 3.0 and sent == 1


def test_denial_carries_mav_result_and_statustext_reason():
    async def scenario(s, v):
        def on_command(msg):
            if msg.command == ARM:
                v.statustext("PreArm: Battery below minimum arming voltage", mavlink.MAV_SEVERITY_CRITICAL)
                return mavlink.MAV_RESULT_FAILED
            return mavlink.MAV_RESULT_ACCEPTED

        v.on_command = on_command
        with pytest.raises(CommandError) as info:
            await s.arm(retry_for_s=0.0)
        return info.value

    err = run_virtual(scenario, autopilot=APM)
    assert err.result == mavlink.MAV_RESULT_FAILED
    assert "Battery below minimum" in err.reason and "Battery below minimum" in str(err)
    assert "arming" in str(err) and "\n" not in str(err)


def test_boot_time_arming_refusals_are_retried():
    async def scenario(s, v):
        refusals = []

        def on_command(msg):
            if msg.command != ARM:
                return mavlink.MAV_RESULT_ACCEPTED
            if len(refusals) < 3:
                refusals.append(msg)
                v.statustext("Arming denied: heading estimate not stable")
                return mavlink.MAV_RESULT_TEMPORARILY_REJECTED
            v.armed = True
            return mavlink.MAV_RESULT_ACCEPTED

        v.on_command = on_command
        await s.arm(retry_for_s=10.0)
        return len(refusals), s.armed

    assert run_virtual(scenario) == (3, True)


def test_mode_change_must_show_in_heartbeat():
    target = codec.encode_mode(codec.Autopilot.ARDUPILOT, "GUIDED")

    async def scenario(s, v):
        sets = []

        def on_command(msg):
            if msg.command == mavlink.MAV_CMD_DO_SET_MODE:
                sets.append((msg.param1, msg.param2))
                if len(sets) >= 2:  # the first change is "overwritten at end of boot"
                    v.custom_mode = int(msg.param2)
            return mavlink.MAV_RESULT_ACCEPTED

        v.on_command = on_command
        await s.set_mode("GUIDED")
        return sets, s.mode, s.custom_mode

    sets, mode, custom = run_virtual(scenario, autopilot=APM)
    assert len(sets) == 2 and all(int(p1) & 1 for p1, _ in sets)
    assert (mode, custom) == ("GUIDED", target)


def test_mode_change_that_never_sticks_fails_clearly():
    async def scenario(s, v):
        with pytest.raises(CommandError, match="stayed in"):
            await s.set_mode("AUTO.LOITER")
        return len(v.commands(mavlink.MAV_CMD_DO_SET_MODE))

    assert run_virtual(scenario, config=SessionConfig(mode_attempts=2, mode_confirm_s=1.0)) == 2


def test_link_loss_reported_within_timeout_commanding_stops_and_resyncs():
    async def scenario(s, v):
        loop = asyncio.get_running_loop()
        events = []

        async def watch():
            async for ev in s.events.subscribe(maxsize=16):
                events.append((ev.kind, ev.t_s))

        w = asyncio.create_task(watch())
        await asyncio.sleep(3.0)
        requests_before = len(v.commands(mavlink.MAV_CMD_SET_MESSAGE_INTERVAL))
        t_silent = loop.time()
        v.silent = True
        await asyncio.sleep(1.6)
        assert not s.link_ok
        with pytest.raises(LinkLostError):
            await s.arm()
        await asyncio.sleep(1.4)  # a 3 s outage
        v.silent = False
        v.custom_mode = codec.encode_mode(codec.Autopilot.PX4, "AUTO.LOITER")
        assert await s.next_heartbeat(2.0)
        await asyncio.sleep(0.5)
        w.cancel()
        return events, t_silent, s, requests_before, len(v.commands(mavlink.MAV_CMD_SET_MESSAGE_INTERVAL))

    events, t_silent, s, before, after = run_virtual(scenario)
    lost = [t for k, t in events if k == "link_lost"]
    assert len(lost) == 1 and 0 < lost[0] - t_silent <= 1.5
    assert [k for k, _ in events if k.startswith("link")] == ["link_lost", "link_regained"]
    assert s.link_losses == 1 and s.link_ok and s.mode == "AUTO.LOITER"
    assert after > before, "telemetry is requested again after an outage"


def test_slow_reader_never_stalls_the_link_or_fast_readers():
    async def scenario(s, v):
        fast, slow = [], []

        async def reader(out, delay):
            async for st in s.states.subscribe(maxsize=2):
                out.append(st)
                if delay:
                    await asyncio.sleep(delay)

        tasks = [asyncio.create_task(reader(fast, 0)), asyncio.create_task(reader(slow, 1.0))]
        await asyncio.sleep(5.0)
        for t in tasks:
            t.cancel()
        return len(fast), len(slow), s.state.link_age_s

    n_fast, n_slow, age = run_virtual(scenario)
    assert n_fast >= 95  # ~20 Hz position + 1 Hz heartbeat for 5 s
    assert n_slow <= 8 and age < 0.2


def test_wait_ready_names_what_is_missing():
    async def scenario(s, v):
        v.prearm_ok = False
        v.ekf_flags = mavlink.EKF_CONST_POS_MODE
        await asyncio.sleep(1.5)  # the next SYS_STATUS / EKF_STATUS_REPORT say so
        with pytest.raises(Exception) as info:
            await s.wait_ready(3.0)
        v.prearm_ok = True
        v.ekf_flags = mavlink.EKF_POS_HORIZ_ABS
        await s.wait_ready(5.0)
        return str(info.value)

    text = run_virtual(scenario, autopilot=APM)
    assert "pre-arm checks failing" in text and "EKF not using GPS" in text


def test_streamer_rate_yaw_and_stale_hold():
    async def scenario(s, v):
        loop = asyncio.get_running_loop()
        streamer = SetpointStreamer(s, SafetyEnvelope(SafetyConfig()), rate_hz=20.0, stale_s=0.5)
        task = asyncio.create_task(streamer.run())
        await asyncio.sleep(0.5)
        v.pos = (0.0, 0.0, -5.0)
        streamer.enable()
        t_start = loop.time()
        for _ in range(40):  # a producer at 20 Hz for 2 s, moving north at 2 m/s
            now = loop.time()
            streamer.submit(
                Setpoint(t_s=now, pos_ned_m=(2.0 * (now - t_start), 0.0, -5.0), vel_ned_m_s=(2.0, 0.0, 0.0))
            )
            await asyncio.sleep(0.05)
        t_dead = loop.time()
        v.pos = (4.0, 0.0, -5.0)
        await asyncio.sleep(1.5)  # the producer died
        task.cancel()
        sent = [m for m in v.of_type("SET_POSITION_TARGET_LOCAL_NED")]
        return sent, t_start, t_dead, streamer

    sent, _t_start, _t_dead, streamer = run_virtual(scenario)
    assert 68 <= len(sent) <= 72  # 20 Hz for 3.5 s
    for m in sent:
        assert not m.type_mask & codec.IGNORE_YAW or not m.type_mask & codec.IGNORE_YAW_RATE
        assert m.coordinate_frame == 1
    moving = [m for m in sent if m.vx > 0.5]
    holds = [m for m in sent if m.vx == 0.0 and m.x > 3.0]
    assert len(moving) >= 38
    # after the producer died the stream became a hold at the position where it went stale, never old velocity
    assert holds and all(h.x == pytest.approx(4.0) for h in holds)
    last_moving_ms = max(m.time_boot_ms for m in moving)
    first_hold_ms = min(m.time_boot_ms for m in holds)
    assert first_hold_ms - last_moving_ms <= 100
    assert streamer.stale_events >= 1


def test_streamer_budget_bounds_the_rate():
    s = object()
    with pytest.raises(ValueError, match="budget"):
        SetpointStreamer(s, rate_hz=20.0, budget_bytes_s=100.0)
    # the whole uplink fits: setpoints (+ the share of immediate sends) after the heartbeat and commands
    from gcs.flight.streamer import IMMEDIATE_SHARE, OTHER_UPLINK_B_S, SPTLN_FRAME_BYTES

    rate = SetpointStreamer(s, rate_hz=50.0, budget_bytes_s=1300.0).rate_hz
    assert rate == pytest.approx((1300.0 - OTHER_UPLINK_B_S) / (SPTLN_FRAME_BYTES * (1 + IMMEDIATE_SHARE)))
    assert rate * SPTLN_FRAME_BYTES * (1 + IMMEDIATE_SHARE) + OTHER_UPLINK_B_S <= 1300.0 + 1e-9


def test_streamer_is_silent_while_the_link_is_lost():
    async def scenario(s, v):
        streamer = SetpointStreamer(s, rate_hz=20.0)
        task = asyncio.create_task(streamer.run())
        streamer.enable()
        await asyncio.sleep(1.0)
        n0 = streamer.setpoints_sent
        v.silent = True
        await asyncio.sleep(2.0)  # 1.5 s to detect, then nothing
        n1 = streamer.setpoints_sent
        await asyncio.sleep(1.0)
        n2 = streamer.setpoints_sent
        task.cancel()
        return n0, n1, n2

    n0, n1, n2 = run_virtual(scenario)
    assert n0 >= 19 and n1 - n0 <= 31 and n2 == n1
