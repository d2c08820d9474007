"""Bad input never crashes or stalls the mock's endpoint: it ignores or denies, and still answers afterwards."""

from __future__ import annotations

import asyncio
import math

import numpy as np
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st
from pymavlink.dialects.v20 import ardupilotmega as mavlink
from pymavlink.dialects.v20 import development as devdialect

from gcs.core.clock import run
from tests.support.mock import mock_link
from tests.support.peer import VEL_ONLY, GcsPeer, arm, wait_armable

M = mavlink
VIRTUAL = float("inf")


async def _still_alive(peer: GcsPeer) -> None:
    """The endpoint still acks a command (retried like a GCS does: a junk header claiming 255 bytes swallows
    the next frames, as in any MAVLink parser) and still sends heartbeats."""
    for _ in range(8):
        try:
            ack = await peer.command(M.MAV_CMD_REQUEST_MESSAGE, M.MAVLINK_MSG_ID_AUTOPILOT_VERSION, timeout=0.5)
            break
        except TimeoutError:
            continue
    else:
        raise AssertionError("no COMMAND_ACK after 8 tries")
    assert ack.result == M.MAV_RESULT_ACCEPTED
    await peer.wait("HEARTBEAT", timeout=1.5)


def test_garbage_truncated_and_corrupted_frames_are_dropped_and_counted(autopilot):
    async def scenario():
        rng = np.random.default_rng(7)
        async with mock_link(autopilot) as (a, vehicle):
            peer = GcsPeer.on_loopback(a)
            await asyncio.sleep(0.5)
            good = peer.mav.command_long_encode(1, 1, M.MAV_CMD_REQUEST_MESSAGE, 0, 148, 0, 0, 0, 0, 0, 0)
            frame = good.pack(peer.mav)
            for i in range(300):
                kind = i % 5
                if kind == 0:  # random noise, with magic bytes sprinkled in
                    junk = bytearray(rng.integers(0, 256, size=int(rng.integers(1, 400)), dtype=np.uint8))
                    for j in rng.integers(0, len(junk), size=3):
                        junk[j] = 0xFD if rng.random() < 0.5 else 0xFE
                    a.send(bytes(junk))
                elif kind == 1:  # truncated frame
                    a.send(frame[: int(rng.integers(1, len(frame)))])
                elif kind == 2:  # one corrupted byte (bad CRC or bad header)
                    f = bytearray(frame)
                    f[int(rng.integers(0, len(f)))] ^= int(rng.integers(1, 256))
                    a.send(bytes(f))
                elif kind == 3:  # a frame claiming a huge length / unknown incompat flags
                    f = bytearray(frame)
                    f[1] = 255
                    f[2] = 0x80
                    a.send(bytes(f))
                else:  # a frame split over two writes (stream transports do this)
                    cut = int(rng.integers(1, len(frame)))
                    a.send(frame[:cut])
                    a.send(frame[cut:])
                if i % 50 == 0:
                    await asyncio.sleep(0.01)
            await asyncio.sleep(0.5)
            await _still_alive(peer)
            assert vehicle.endpoint.links[0].bad_frames > 0
            return vehicle.sim.t_s

    assert run(scenario(), speedup=VIRTUAL) > 1.0


def test_unknown_and_irrelevant_messages_are_ignored():
    async def scenario():
        dev = devdialect.MAVLink(None, srcSystem=245, srcComponent=190)
        async with mock_link("px4") as (a, _vehicle):
            peer = GcsPeer.on_loopback(a)
            await asyncio.sleep(0.5)
            # a message our dialect does not know (development-only AVAILABLE_MODES)
            unknown = devdialect.MAVLink_available_modes_message(3, 1, 2, 65536, 0, b"WEIRD")
            for _ in range(20):
                a.send(unknown.pack(dev))
            # known but irrelevant messages, also with wild values
            for _ in range(20):
                peer.send(M.MAVLink_manual_control_message(1, 1000, -1000, 500, 0, 0))
                peer.send(M.MAVLink_rc_channels_override_message(1, 1, *([65535] * 8)))
                peer.send(M.MAVLink_gps_inject_data_message(1, 1, 110, [0] * 110))
                peer.send(M.MAVLink_mission_ack_message(1, 1, 0, 0))
            await asyncio.sleep(0.2)
            await _still_alive(peer)

    run(scenario(), speedup=VIRTUAL)


def test_nan_and_huge_setpoints_and_wrong_targets_are_refused_in_flight():
    """In offboard flight: NaN / 1e9 setpoints and foreign targets do not move the vehicle or crash anything."""

    async def scenario():
        async with mock_link("px4", seed=2) as (a, _vehicle):
            peer = GcsPeer.on_loopback(a)
            peer.start_heartbeat()
            await wait_armable(peer)
            await arm(peer)
            assert (await peer.command(M.MAV_CMD_NAV_TAKEOFF, *([math.nan] * 7))).result == 0
            await peer.wait("GLOBAL_POSITION_INT", lambda m: m.relative_alt > 2300, timeout=15)
            await asyncio.sleep(2.0)
            hold = peer.latest["LOCAL_POSITION_NED"]
            bad = [
                dict(vel=(math.nan, 0.0, 0.0)),
                dict(vel=(1e9, 0.0, 0.0)),
                dict(vel=(math.inf, 0, 0)),
                dict(vel=(5.0, 0.0, 0.0), target=(42, 1)),
                dict(vel=(5.0, 0.0, 0.0), target=(1, 99)),
            ]

            async def stream(kw, seconds):
                for _ in range(int(seconds / 0.05)):
                    peer.sptln(VEL_ONLY, **kw)
                    await asyncio.sleep(0.05)

            for kw in bad:
                await stream(kw, 0.6)
            # none of those is proof of life: OFFBOARD must be refused
            ack = await peer.command(M.MAV_CMD_DO_SET_MODE, 1, 6, 0)
            refused = ack.result
            # also NaN/huge in a global setpoint and a global setpoint for somebody else
            for lat in (2**31 - 1, -(2**31)):
                peer.send(
                    M.MAVLink_set_position_target_global_int_message(
                        0,
                        1,
                        1,
                        M.MAV_FRAME_GLOBAL_RELATIVE_ALT_INT,
                        0b110111111000,
                        lat,
                        lat,
                        math.nan,
                        0,
                        0,
                        0,
                        0,
                        0,
                        0,
                        0,
                        0,
                    )
                )
            await asyncio.sleep(1.0)
            now = peer.latest["LOCAL_POSITION_NED"]
            texts = [m.text for _t, m in peer.log if m.get_type() == "STATUSTEXT"]
            await _still_alive(peer)
            peer.stop()
            return hold, now, refused, texts, peer.latest["HEARTBEAT"]

    hold, now, refused, texts, hb = run(scenario(), speedup=VIRTUAL)
    assert refused != M.MAV_RESULT_ACCEPTED
    assert hb.custom_mode != 6 << 16
    assert math.dist((hold.x, hold.y, hold.z), (now.x, now.y, now.z)) < 0.5
    assert any("SET_POSITION_TARGET" in t and "invalid" in t for t in texts), texts


def test_nan_and_out_of_range_command_params_are_refused_and_never_arm():
    async def scenario():
        results = {}
        async with mock_link("ardupilot") as (a, _vehicle):
            peer = GcsPeer.on_loopback(a)
            await asyncio.sleep(0.5)
            results["interval_nan"] = await peer.command(M.MAV_CMD_SET_MESSAGE_INTERVAL, math.nan, math.nan)
            results["interval_unknown"] = await peer.command(M.MAV_CMD_SET_MESSAGE_INTERVAL, 60000, 1e5)
            results["request_nan"] = await peer.command(M.MAV_CMD_REQUEST_MESSAGE, math.nan)
            results["request_huge"] = await peer.command(M.MAV_CMD_REQUEST_MESSAGE, 1e9)
            results["mode_nan"] = await peer.command(M.MAV_CMD_DO_SET_MODE, math.nan, math.nan)
            results["takeoff_huge"] = await peer.command(M.MAV_CMD_NAV_TAKEOFF, 0, 0, 0, 0, 0, 0, 1e9)
            results["arm_nan"] = await peer.command(M.MAV_CMD_COMPONENT_ARM_DISARM, math.nan)
            peer.send(M.MAVLink_param_set_message(1, 1, b"\xff\xfe\x00bad", math.nan, 200))
            peer.send(M.MAVLink_param_request_read_message(1, 1, b"", 30000))
            peer.send(M.MAVLink_request_data_stream_message(1, 1, 250, 65535, 1))
            peer.send(M.MAVLink_set_mode_message(1, 0, 0xFFFFFFFF))
            await asyncio.sleep(0.2)
            await _still_alive(peer)
            results["hb"] = peer.latest["HEARTBEAT"]
        return results

    r = run(scenario(), speedup=VIRTUAL)
    for key in ("interval_nan", "request_nan", "mode_nan", "takeoff_huge", "arm_nan"):
        assert r[key].result != M.MAV_RESULT_ACCEPTED, (key, r[key])
    assert r["interval_unknown"].result in (M.MAV_RESULT_FAILED, M.MAV_RESULT_DENIED)
    assert r["request_huge"].result in (M.MAV_RESULT_UNSUPPORTED, M.MAV_RESULT_DENIED)
    assert not r["hb"].base_mode & M.MAV_MODE_FLAG_SAFETY_ARMED


@settings(max_examples=25, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(chunks=st.lists(st.binary(min_size=0, max_size=300), min_size=1, max_size=20))
def test_property_random_chunks_never_break_the_endpoint(chunks):
    async def scenario():
        async with mock_link("px4") as (a, _vehicle):
            peer = GcsPeer.on_loopback(a)
            for c in chunks:
                a.send(c)
            await asyncio.sleep(0.05)
            await _still_alive(peer)
            return True

    assert run(scenario(), speedup=VIRTUAL)
