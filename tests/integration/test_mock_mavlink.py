"""The mock autopilot's MAVLink face, in-process: VirtualTimeLoop + loopback, so long flights take < 1 s wall.

The client is `tests.support.peer.GcsPeer`, a tiny independent MAVLink client (pymavlink codec only).
"""

from __future__ import annotations

import asyncio
import math
import os
import struct
import time

import pytest
from pymavlink.dialects.v20 import ardupilotmega as mavlink

from gcs.core.clock import run
from gcs.core.errors import UserError
from sitl_mock.runner import MockVehicle
from sitl_mock.transports import parse_vehicle_url
from tests.support.mock import mock_link
from tests.support.peer import (
    POS_ONLY,
    PX4_LOITER,
    PX4_OFFBOARD,
    VEL_ONLY,
    GcsPeer,
    arm,
    local_pos,
    wait_armable,
)
from tests.support.ports import free_port

M = mavlink
VIRTUAL = float("inf")


# ---------------------------------------------------------------------------------------------------- flights
def test_px4_60s_flight_lockstep_takeoff_offboard_land():
    """Takeoff, 40 s of offboard velocity/position, land: on virtual time, finishing in a few s of wall time."""

    async def scenario():
        loop = asyncio.get_running_loop()
        async with mock_link("px4", seed=1) as (gcs_end, vehicle):
            peer = GcsPeer.on_loopback(gcs_end)
            peer.start_heartbeat()
            t_start = loop.time()
            await wait_armable(peer)
            await arm(peer)
            ack = await peer.command(M.MAV_CMD_NAV_TAKEOFF, *([math.nan] * 7))
            assert ack.result == M.MAV_RESULT_ACCEPTED
            await peer.wait("GLOBAL_POSITION_INT", lambda m: m.relative_alt > 2200, timeout=15)
            await asyncio.sleep(3.0)
            assert peer.latest["HEARTBEAT"].base_mode & M.MAV_MODE_FLAG_SAFETY_ARMED

            # offboard: stream first (proof of life), then switch
            setpoint = {"mask": VEL_ONLY, "vel": (2.0, 0.0, 0.0), "pos": (0.0, 0.0, 0.0)}

            async def stream():
                while True:
                    peer.sptln(setpoint["mask"], pos=setpoint["pos"], vel=setpoint["vel"])
                    await asyncio.sleep(0.05)

            streamer = asyncio.ensure_future(stream())
            await asyncio.sleep(1.2)
            ack = await peer.command(M.MAV_CMD_DO_SET_MODE, 1, 6, 0)
            assert ack.result == M.MAV_RESULT_ACCEPTED
            await peer.wait("HEARTBEAT", lambda m: m.custom_mode == PX4_OFFBOARD, timeout=2)
            x0 = local_pos(peer)[0]
            await asyncio.sleep(10.0)
            x1, y1, z1 = local_pos(peer)
            assert x1 - x0 > 15.0, (x0, x1)  # 2 m/s for 10 s, minus the acceleration phase
            assert abs(y1) < 1.5 and -4.0 < z1 < -1.0
            # fly back to a position and hold there
            setpoint.update(mask=POS_ONLY, pos=(5.0, -5.0, -4.0))
            await asyncio.sleep(25.0)
            x, y, z = local_pos(peer)
            assert math.dist((x, y, z), (5.0, -5.0, -4.0)) < 0.5, (x, y, z)
            lp = peer.latest["LOCAL_POSITION_NED"]
            assert math.hypot(lp.vx, lp.vy) < 0.3
            # echo of the setpoint we fly
            pt = await peer.wait("POSITION_TARGET_LOCAL_NED", timeout=1)
            assert abs(pt.x - 5.0) < 1e-3 and abs(pt.y + 5.0) < 1e-3
            ack = await peer.command(M.MAV_CMD_NAV_LAND, 0, 0, 0, math.nan, math.nan, math.nan, math.nan)
            assert ack.result == M.MAV_RESULT_ACCEPTED
            streamer.cancel()
            await peer.wait("HEARTBEAT", lambda m: not m.base_mode & M.MAV_MODE_FLAG_SAFETY_ARMED, timeout=30)
            x, y, z = local_pos(peer)
            assert abs(z) < 0.3 and math.dist((x, y), (5.0, -5.0)) < 1.5
            assert peer.latest["EXTENDED_SYS_STATE"].landed_state == M.MAV_LANDED_STATE_ON_GROUND
            peer.stop()
            return loop.time() - t_start, vehicle

    wall0 = time.perf_counter()
    sim_s, vehicle = run(scenario(), speedup=VIRTUAL)
    wall = time.perf_counter() - wall0
    assert sim_s > 50.0
    # lock-step on virtual time: a real-time runner would need > 50 s here
    assert wall < sim_s / 3, f"{sim_s:.0f} sim s took {wall:.1f} s wall"
    events = " ".join(e for _t, e in vehicle.events).lower()
    assert "arm" in events


def test_telemetry_rate_follows_set_message_interval():
    async def scenario():
        loop = asyncio.get_running_loop()
        async with mock_link("px4") as (gcs_end, _vehicle):
            peer = GcsPeer.on_loopback(gcs_end)
            peer.start_heartbeat()
            await asyncio.sleep(1.0)
            ack = await peer.command(M.MAV_CMD_SET_MESSAGE_INTERVAL, M.MAVLINK_MSG_ID_ATTITUDE, 100_000)
            assert ack.result == M.MAV_RESULT_ACCEPTED
            t0 = loop.time()
            await asyncio.sleep(10.0)
            n_att = peer.count("ATTITUDE", t0 + 0.01, t0 + 10.0)
            n_lpn = peer.count("LOCAL_POSITION_NED", t0, t0 + 10.0)
            n_hb = peer.count("HEARTBEAT", t0, t0 + 10.0)
            ack = await peer.command(M.MAV_CMD_SET_MESSAGE_INTERVAL, M.MAVLINK_MSG_ID_ATTITUDE, -1)
            assert ack.result == M.MAV_RESULT_ACCEPTED
            t1 = loop.time()
            await asyncio.sleep(2.0)
            n_off = peer.count("ATTITUDE", t1 + 0.05)
            # time_boot_ms follows vehicle time
            att = [m for t, m in peer.log if m.get_type() == "ATTITUDE"]
            dts = [(b.time_boot_ms - a.time_boot_ms) for a, b in zip(att[-20:], att[-19:])]
            peer.stop()
            return n_att, n_lpn, n_hb, n_off, dts

    n_att, n_lpn, n_hb, n_off, dts = run(scenario(), speedup=VIRTUAL)
    assert 99 <= n_att <= 101
    assert 290 <= n_lpn <= 310  # PX4 ONBOARD default 30 Hz
    assert 9 <= n_hb <= 11
    assert n_off == 0
    assert all(96 <= d <= 104 for d in dts), dts


def test_ardupilot_sends_only_heartbeat_until_asked_then_streams_groups():
    async def scenario():
        loop = asyncio.get_running_loop()
        async with mock_link("ardupilot") as (gcs_end, _vehicle):
            peer = GcsPeer.on_loopback(gcs_end, sysid=255, compid=190)
            peer.start_heartbeat()
            await asyncio.sleep(5.0)
            quiet = peer.types()
            hb = peer.latest["HEARTBEAT"]
            peer.send(M.MAVLink_request_data_stream_message(1, 1, M.MAV_DATA_STREAM_POSITION, 4, 1))
            peer.send(M.MAVLink_request_data_stream_message(1, 1, M.MAV_DATA_STREAM_EXTRA1, 10, 1))
            t0 = loop.time()
            await asyncio.sleep(5.0)
            counts = {
                k: peer.count(k, t0, t0 + 5.0)
                for k in ("GLOBAL_POSITION_INT", "LOCAL_POSITION_NED", "ATTITUDE", "VFR_HUD", "SYS_STATUS")
            }
            peer.send(M.MAVLink_request_data_stream_message(1, 1, M.MAV_DATA_STREAM_ALL, 2, 1))
            t1 = loop.time()
            await asyncio.sleep(3.0)
            all_types = peer.types(t1 + 0.01)
            peer.stop()
            return quiet, hb, counts, all_types

    quiet, hb, counts, all_types = run(scenario(), speedup=VIRTUAL)
    assert quiet == {"HEARTBEAT"}
    assert hb.autopilot == M.MAV_AUTOPILOT_ARDUPILOTMEGA and hb.type == M.MAV_TYPE_QUADROTOR
    assert hb.base_mode & M.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED
    assert 19 <= counts["GLOBAL_POSITION_INT"] <= 21 and 19 <= counts["LOCAL_POSITION_NED"] <= 21
    assert 49 <= counts["ATTITUDE"] <= 51
    assert counts["VFR_HUD"] == 0 and counts["SYS_STATUS"] == 0
    assert {"SYS_STATUS", "GPS_RAW_INT", "VFR_HUD", "SYSTEM_TIME", "BATTERY_STATUS", "EKF_STATUS_REPORT"} <= all_types


def test_timesync_answered_with_our_clock_and_mirrored_ts1():
    async def scenario():
        async with mock_link("px4") as (gcs_end, _vehicle):
            peer = GcsPeer.on_loopback(gcs_end)
            await asyncio.sleep(2.5)
            replies = []
            for ts1 in (123456789, 987654321012):
                w = asyncio.ensure_future(peer.wait("TIMESYNC", lambda m, ts1=ts1: m.ts1 == ts1, 0.5))
                await asyncio.sleep(0)
                peer.send(M.MAVLink_timesync_message(0, ts1))
                replies.append(await w)
                await asyncio.sleep(1.0)
            # a reply (tc1 != 0) from someone else is not answered
            peer.send(M.MAVLink_timesync_message(5, 42))
            await asyncio.sleep(0.5)
            return replies, peer.count("TIMESYNC")

    replies, n = run(scenario(), speedup=VIRTUAL)
    assert n == 2
    assert 2.4e9 < replies[0].tc1 < 2.6e9  # our ns clock (time since boot)
    assert 0.9e9 < replies[1].tc1 - replies[0].tc1 < 1.1e9


def _decode_px4_int(value: float) -> int:
    return struct.unpack("<i", struct.pack("<f", value))[0]


def test_param_list_complete_stable_read_and_set(autopilot):
    async def scenario():
        async with mock_link(autopilot) as (gcs_end, vehicle):
            peer = GcsPeer.on_loopback(gcs_end)
            table = vehicle.params
            downloads = []
            for _ in range(2):
                t0 = asyncio.get_running_loop().time()
                peer.send(M.MAVLink_param_request_list_message(1, 1))
                await asyncio.sleep(2.0)
                downloads.append([m for t, m in peer.log if m.get_type() == "PARAM_VALUE" and t >= t0])
            # read by index and by name
            idx = 3
            w = asyncio.ensure_future(peer.wait("PARAM_VALUE", lambda m: m.param_index == idx, 1))
            await asyncio.sleep(0)
            peer.send(M.MAVLink_param_request_read_message(1, 1, b"", idx))
            by_index = await w
            name = table.name_at(5)
            w = asyncio.ensure_future(peer.wait("PARAM_VALUE", lambda m: m.param_id == name, 1))
            await asyncio.sleep(0)
            peer.send(M.MAVLink_param_request_read_message(1, 1, name.encode(), -1))
            by_name = await w
            # set an integer and a float parameter with the autopilot's encoding
            int_name = next(
                n
                for n in table.names()
                if table.type_of(n) != M.MAV_PARAM_TYPE_REAL32 and table.spec(n).max - table.spec(n).min >= 2
            )
            spec = table.spec(int_name)
            new_int = spec.min + 1 if table.get(int_name) != spec.min + 1 else spec.min
            wire = struct.unpack("<f", struct.pack("<i", int(new_int)))[0] if autopilot == "px4" else float(new_int)
            w = asyncio.ensure_future(peer.wait("PARAM_VALUE", lambda m: m.param_id == int_name, 1))
            await asyncio.sleep(0)
            peer.send(M.MAVLink_param_set_message(1, 1, int_name.encode(), wire, table.type_of(int_name)))
            set_reply = await w
            stored = table.get(int_name)
            # unknown name: nothing changes, nothing crashes
            peer.send(M.MAVLink_param_set_message(1, 1, b"NO_SUCH_PARAM", 1.0, M.MAV_PARAM_TYPE_REAL32))
            await asyncio.sleep(0.2)
            return table, downloads, by_index, by_name, int_name, new_int, set_reply, stored

    table, downloads, by_index, by_name, _int_name, new_int, set_reply, stored = run(scenario(), speedup=VIRTUAL)
    n = table.count
    for d in downloads:
        assert sorted(m.param_index for m in d) == list(range(n))
        assert {m.param_count for m in d} == {n}
        assert [m.param_id for m in sorted(d, key=lambda m: m.param_index)] == table.names()
    assert [(m.param_id, m.param_index) for m in downloads[0]] == [(m.param_id, m.param_index) for m in downloads[1]]
    assert by_index.param_id == table.name_at(3)
    assert by_name.param_index == 5
    assert stored == new_int
    if autopilot == "px4":
        assert set_reply.param_type == M.MAV_PARAM_TYPE_INT32
        assert _decode_px4_int(set_reply.param_value) == new_int
        assert {m.param_type for m in downloads[0]} <= {M.MAV_PARAM_TYPE_INT32, M.MAV_PARAM_TYPE_REAL32}
    else:
        assert set_reply.param_value == new_int


def test_missions_empty_and_clear_all_acked():
    async def scenario():
        async with mock_link("ardupilot") as (gcs_end, _vehicle):
            peer = GcsPeer.on_loopback(gcs_end)
            counts = []
            for mt in (0, 1, 2):
                w = asyncio.ensure_future(peer.wait("MISSION_COUNT", lambda m, mt=mt: m.mission_type == mt, 1))
                await asyncio.sleep(0)
                peer.send(M.MAVLink_mission_request_list_message(1, 1, mt))
                counts.append(await w)
            w = asyncio.ensure_future(peer.wait("MISSION_ACK", timeout=1))
            await asyncio.sleep(0)
            peer.send(M.MAVLink_mission_clear_all_message(1, 1, 0))
            ack = await w
            return counts, ack

    counts, ack = run(scenario(), speedup=VIRTUAL)
    assert [c.count for c in counts] == [0, 0, 0]
    assert all(c.target_system == 245 and c.target_component == 190 for c in counts)
    assert ack.type == M.MAV_MISSION_ACCEPTED


def test_commands_acked_fast_unknown_unsupported_duplicates_tolerated(autopilot):
    async def scenario():
        loop = asyncio.get_running_loop()
        out = {}
        async with mock_link(autopilot) as (gcs_end, _vehicle):
            peer = GcsPeer.on_loopback(gcs_end)
            await asyncio.sleep(1.0)
            t0 = loop.time()
            out["unknown"] = await peer.command(31337, 1, 2, 3)
            out["latency"] = loop.time() - t0
            dup = [await peer.command(M.MAV_CMD_REQUEST_MESSAGE, M.MAVLINK_MSG_ID_AUTOPILOT_VERSION) for _ in range(2)]
            out["dup"] = dup
            out["version"] = peer.latest["AUTOPILOT_VERSION"]
            out["protocol_version"] = await peer.command(M.MAV_CMD_REQUEST_MESSAGE, 300)
            out["home_req"] = await peer.command(M.MAV_CMD_REQUEST_MESSAGE, M.MAVLINK_MSG_ID_HOME_POSITION)
            out["caps"] = await peer.command(M.MAV_CMD_REQUEST_AUTOPILOT_CAPABILITIES, 1)
            out["get_home"] = await peer.command(M.MAV_CMD_GET_HOME_POSITION)
            await asyncio.sleep(0.1)
            out["home"] = peer.latest.get("HOME_POSITION")
            out["n_version"] = peer.count("AUTOPILOT_VERSION")
            # COMMAND_INT goes through the same path
            w = asyncio.ensure_future(peer.wait("COMMAND_ACK", lambda m: m.command == 31338, 1))
            await asyncio.sleep(0)
            peer.send(M.MAVLink_command_int_message(1, 1, 0, 31338, 0, 0, 0, 0, 0, 0, 0, 0, 0))
            out["int_unknown"] = await w
            # wrong target: ignored (no ack at all)
            with pytest.raises(asyncio.TimeoutError):
                await peer.command(M.MAV_CMD_REQUEST_MESSAGE, 148, target=(42, 1), timeout=0.5)
            # SET_MODE message
            custom = 4 if autopilot == "ardupilot" else PX4_LOITER
            w = asyncio.ensure_future(peer.wait("COMMAND_ACK", lambda m: m.command in (11, 176), 1))
            await asyncio.sleep(0)
            peer.send(M.MAVLink_set_mode_message(1, M.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED, custom))
            out["set_mode"] = await w
        return out

    out = run(scenario(), speedup=VIRTUAL)
    assert out["unknown"].result == M.MAV_RESULT_UNSUPPORTED
    assert out["int_unknown"].result == M.MAV_RESULT_UNSUPPORTED
    assert out["latency"] < 0.1
    assert [d.result for d in out["dup"]] == [M.MAV_RESULT_ACCEPTED] * 2
    assert out["n_version"] == 3
    v = out["version"]
    if autopilot == "px4":
        assert v.capabilities == 58607
    else:
        assert v.capabilities & M.MAV_PROTOCOL_CAPABILITY_MAVLINK2
        assert v.capabilities & M.MAV_PROTOCOL_CAPABILITY_SET_POSITION_TARGET_LOCAL_NED
    assert v.flight_sw_version & 0xFF == M.FIRMWARE_VERSION_TYPE_OFFICIAL and v.flight_sw_version >> 24 >= 1
    assert out["protocol_version"].result == M.MAV_RESULT_UNSUPPORTED
    assert out["caps"].result == M.MAV_RESULT_ACCEPTED
    assert out["home_req"].result == out["get_home"].result == M.MAV_RESULT_ACCEPTED
    assert out["home"] is not None and out["home"].latitude != 0
    assert out["set_mode"].command == (11 if autopilot == "ardupilot" else 176)
    assert out["set_mode"].result in (
        M.MAV_RESULT_ACCEPTED,
        M.MAV_RESULT_TEMPORARILY_REJECTED,
        M.MAV_RESULT_DENIED,
        M.MAV_RESULT_FAILED,
    )


def test_link_outage_silences_both_directions_then_recovers():
    async def scenario():
        loop = asyncio.get_running_loop()
        async with mock_link("px4") as (gcs_end, vehicle):
            peer = GcsPeer.on_loopback(gcs_end)
            await asyncio.sleep(1.0)
            vehicle.outage(3.0)
            t0 = loop.time()
            peer.send(M.MAVLink_command_long_message(1, 1, 31337, 0, 0, 0, 0, 0, 0, 0, 0))
            await asyncio.sleep(3.0)
            during = peer.count("HEARTBEAT", t0, t0 + 2.99) + peer.count("COMMAND_ACK")
            await asyncio.sleep(1.5)
            after = peer.count("HEARTBEAT", t0 + 3.0)
            ack = await peer.command(31337)
            return during, after, ack

    during, after, ack = run(scenario(), speedup=VIRTUAL)
    assert during == 0
    assert after >= 1
    assert ack.result == M.MAV_RESULT_UNSUPPORTED


def test_link_loss_and_latency_drop_and_delay_both_directions():
    async def scenario():
        loop = asyncio.get_running_loop()
        async with mock_link("px4", seed=3, loss=0.3, latency_s=0.2) as (gcs_end, _vehicle):
            peer = GcsPeer.on_loopback(gcs_end)
            await asyncio.sleep(20.0)
            n = peer.count("ATTITUDE")
            acks, lat = 0, []
            for _ in range(20):
                t0 = loop.time()
                try:
                    await peer.command(31337, timeout=1.0)
                    acks += 1
                    lat.append(loop.time() - t0)
                except TimeoutError:
                    pass
            return n, acks, lat

    n, acks, lat = run(scenario(), speedup=VIRTUAL)
    assert 0.6 * 50 * 20 < n < 0.8 * 50 * 20  # 30 % lost of ~1000 (the first 0.2 s are in flight)
    assert 5 <= acks <= 17  # each way 30 % → ~49 % round trips arrive
    assert all(0.39 < x < 0.45 for x in lat)  # 0.2 s each way


def test_position_held_against_wind_and_a_failed_motor_brings_it_down():
    async def scenario():
        async with mock_link("px4", wind=(4.0, 0.0, 0.0), gust=0.5) as (gcs_end, vehicle):
            peer = GcsPeer.on_loopback(gcs_end)
            peer.start_heartbeat()
            await wait_armable(peer)
            await arm(peer)
            assert (await peer.command(M.MAV_CMD_NAV_TAKEOFF, *([math.nan] * 7))).result == 0
            await peer.wait("GLOBAL_POSITION_INT", lambda m: m.relative_alt > 2300, timeout=15)
            await asyncio.sleep(5.0)
            hold = local_pos(peer)
            tilt = peer.latest["ATTITUDE"].pitch
            vehicle.fail_motor(0)
            await asyncio.sleep(3.0)
            crashed = local_pos(peer)
            peer.stop()
            return hold, tilt, crashed

    hold, tilt, crashed = run(scenario(), speedup=VIRTUAL)
    assert math.hypot(hold[0], hold[1]) < 1.5  # position hold against 4 m/s wind
    assert tilt > 0.02  # nose down... pitched into the wind from the north
    assert crashed[2] > hold[2] + 1.0  # a dead motor: it comes down


# ---------------------------------------------------------------------------------------------------- transports
async def _udp_client(port: int):
    loop = asyncio.get_running_loop()
    q: asyncio.Queue = asyncio.Queue()

    class P(asyncio.DatagramProtocol):
        def datagram_received(self, data, addr):
            q.put_nowait((data, addr))

    transport, _ = await loop.create_datagram_endpoint(P, local_addr=("127.0.0.1", port))
    return transport, q


def test_udpout_udpin_tcpin_and_serial_each_carry_heartbeats_and_command_acks():
    """Each transport kind carries a heartbeat out and a command + ack round trip, over real sockets and a pty."""

    async def scenario():
        results = {}
        loop = asyncio.get_running_loop()
        # udpout: we listen, the vehicle sends first
        port = free_port()
        udp, q = await _udp_client(port)
        pty_master, pty_slave = os.openpty()
        tcp_port = free_port(1)
        udpin_port = free_port()
        urls = [
            f"udpout:127.0.0.1:{port}",
            f"udpin:127.0.0.1:{udpin_port}",
            f"tcpin:127.0.0.1:{tcp_port}",
            f"{os.ttyname(pty_slave)},57600",
        ]
        async with MockVehicle("ardupilot", urls, wake_wall_s=0.01) as vehicle:
            assert vehicle.endpoints()[2] == f"tcpin:127.0.0.1:{tcp_port}"
            # udpout
            peer = GcsPeer(lambda d: None)
            data, addr = await asyncio.wait_for(q.get(), 3.0)
            peer._send_bytes = lambda d, addr=addr: udp.sendto(d, addr)
            peer.feed(data)
            w = asyncio.ensure_future(peer.wait("COMMAND_ACK", timeout=2))
            await asyncio.sleep(0)
            peer.send(M.MAVLink_command_long_message(1, 1, 31337, 0, 0, 0, 0, 0, 0, 0, 0))
            while not w.done():
                try:
                    d, _ = await asyncio.wait_for(q.get(), 2.0)
                except TimeoutError:
                    break
                peer.feed(d)
            results["udpout"] = (await w).result
            udp.close()
            # udpin: silent until we send, then answers us
            udp2, q2 = await _udp_client(0)
            peer2 = GcsPeer(lambda d: udp2.sendto(d, ("127.0.0.1", udpin_port)))
            peer2.send(M.MAVLink_heartbeat_message(6, 8, 0, 0, 4, 3))
            d, _ = await asyncio.wait_for(q2.get(), 3.0)
            peer2.feed(d)
            results["udpin"] = peer2.log[0][1].get_type()
            udp2.close()
            # tcpin: two clients at once
            readers = []
            for _ in range(2):
                r, w_ = await asyncio.open_connection("127.0.0.1", tcp_port)
                readers.append((r, w_))
            for r, w_ in readers:
                p = GcsPeer(w_.write)
                fut = asyncio.ensure_future(p.wait("HEARTBEAT", timeout=3))
                while not fut.done():
                    try:
                        chunk = await asyncio.wait_for(r.read(4096), 3.0)
                    except TimeoutError:
                        break
                    p.feed(chunk)
                results.setdefault("tcpin", []).append((await fut).autopilot)
                w_.close()
            # serial over a pty: bytes in both directions
            os.set_blocking(pty_master, False)
            ps = GcsPeer(lambda d: os.write(pty_master, d))
            got = asyncio.Event()
            loop.add_reader(pty_master, lambda: (ps.feed(os.read(pty_master, 4096)), got.set()))
            fut = asyncio.ensure_future(ps.wait("COMMAND_ACK", timeout=3))
            await asyncio.sleep(0)
            ps.send(M.MAVLink_command_long_message(1, 1, 31337, 0, 0, 0, 0, 0, 0, 0, 0))
            results["serial"] = (await fut).result
            loop.remove_reader(pty_master)
        os.close(pty_master)
        os.close(pty_slave)
        return results

    results = run(scenario(), speedup=5.0)  # real sockets, scaled clock: heartbeats come 5x faster
    assert results["udpout"] == M.MAV_RESULT_UNSUPPORTED
    assert results["udpin"] == "HEARTBEAT"
    assert results["tcpin"] == [M.MAV_AUTOPILOT_ARDUPILOTMEGA] * 2
    assert results["serial"] == M.MAV_RESULT_UNSUPPORTED


def test_transport_url_errors_name_the_problem():
    for bad in (
        "udpout:127.0.0.1",
        "tcpin:127.0.0.1:http",
        "udpin:nohost:14550",
        "tcp:127.0.0.1:5760",
        "/dev/ttyUSB0,12345",
        "bogus",
    ):
        with pytest.raises(UserError, match="--mavlink"):
            parse_vehicle_url(bad)
    assert str(parse_vehicle_url("udp:127.0.0.1:14550")) == "udpin:127.0.0.1:14550"
    assert parse_vehicle_url("/dev/ttyS0,57600").baud == 57600


def test_px4_on_serial_is_silent_until_it_hears_a_heartbeat():
    """PX4 >= 1.13 stays quiet on a serial port until a heartbeat arrives, then streams (notes §10)."""

    async def scenario():
        loop = asyncio.get_running_loop()
        master, slave = os.openpty()
        os.set_blocking(master, False)
        peer = GcsPeer(lambda d: os.write(master, d))
        loop.add_reader(master, lambda: peer.feed(os.read(master, 65536)))
        try:
            async with MockVehicle("px4", [f"{os.ttyname(slave)},921600"], wake_wall_s=0.01):
                await asyncio.sleep(3.0)
                before = len(peer.log)
                peer.send(M.MAVLink_heartbeat_message(M.MAV_TYPE_GCS, M.MAV_AUTOPILOT_INVALID, 0, 0, 4, 3))
                await asyncio.sleep(2.0)
                return before, peer.types()
        finally:
            loop.remove_reader(master)
            os.close(master)
            os.close(slave)

    before, types = run(scenario(), speedup=5.0)
    assert before == 0
    assert {"HEARTBEAT", "ATTITUDE", "LOCAL_POSITION_NED", "SYS_STATUS"} <= types


def test_ardupilot_announces_a_moved_home():
    async def scenario():
        async with mock_link("ardupilot", boot_to_armable_s=1.0) as (gcs_end, vehicle):
            peer = GcsPeer.on_loopback(gcs_end, sysid=255)
            await asyncio.sleep(3.0)
            quiet = peer.count("HOME_POSITION")
            lat, lon, alt = vehicle.home
            ack = await peer.command(M.MAV_CMD_DO_SET_HOME, 0, 0, 0, 0, lat + 0.001, lon, alt + 10)
            await asyncio.sleep(1.5)
            homes = [m for _t, m in peer.log if m.get_type() == "HOME_POSITION"]
            return quiet, ack, homes, lat

    quiet, ack, homes, lat = run(scenario(), speedup=VIRTUAL)
    assert quiet == 0
    assert ack.result == M.MAV_RESULT_ACCEPTED
    assert len(homes) == 1 and abs(homes[0].latitude * 1e-7 - (lat + 0.001)) < 1e-5  # float32 param
