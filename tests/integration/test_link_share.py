"""gcs.link.share on virtual time: what a client on `--out` may send under `watch` while brainpilot flies (reads
pass and are answered, everything that changes the vehicle is refused and counted), frames passing byte for byte
both ways (signatures included), a client held to its share of the budget, unsigned client frames dropped on a
signed link, and nothing refused once brainpilot no longer flies (the pilot took over)."""

from __future__ import annotations

import asyncio
import math
import socket

from pymavlink.dialects.v20 import ardupilotmega as mavlink

from gcs.core import clock
from gcs.core.loopback import loopback_pair
from gcs.flight.topics import FlightPhase
from gcs.link.mavlink_link import MavlinkLink
from gcs.link.share import OUT_BUDGET_B_S, LinkShare
from gcs.link.signing import SigningConfig, now_timestamp
from tests.support.mock import fly_on_mock
from tests.support.peer import GcsPeer

M = mavlink
KEY = bytes(range(32))


def _client_batch(peer: GcsPeer) -> None:
    """What a QGroundControl does on connect (reads), then what would change the vehicle."""
    tx = peer.mav
    for msg in (
        tx.heartbeat_encode(M.MAV_TYPE_GCS, M.MAV_AUTOPILOT_INVALID, 192, 0, 4),
        tx.param_request_read_encode(1, 1, b"MPC_XY_VEL_MAX", -1),
        tx.mission_request_list_encode(1, 1, 0),
        tx.command_long_encode(
            1, 1, M.MAV_CMD_REQUEST_MESSAGE, 0, M.MAVLINK_MSG_ID_AUTOPILOT_VERSION, 0, 0, 0, 0, 0, 0
        ),
        # refused:
        tx.command_long_encode(1, 1, M.MAV_CMD_COMPONENT_ARM_DISARM, 0, 0, 21196, 0, 0, 0, 0, 0),  # force disarm
        tx.set_mode_encode(1, 1, (4 << 16) | (5 << 24)),  # AUTO.RTL
        tx.param_set_encode(1, 1, b"MPC_XY_VEL_MAX", 1.0, M.MAV_PARAM_TYPE_REAL32),
        tx.set_position_target_local_ned_encode(0, 1, 1, 1, 0b110111000111, 0, 0, 0, 5.0, 0, 0, 0, 0, 0, 0, 0),
        tx.command_int_encode(1, 1, 0, M.MAV_CMD_DO_REPOSITION, 0, 0, -1, 0, 0, math.nan, 0, 0, 10.0),
        tx.request_data_stream_encode(1, 1, 0, 50, 1),
        tx.mission_count_encode(1, 1, 0, 0),
    ):
        peer.send(msg)


def test_watch_passes_reads_and_refuses_every_change_while_brainpilot_flies():
    client_end, share_end = loopback_pair("client", "share")
    peer = GcsPeer.on_loopback(client_end, sysid=255)
    before: dict = {}

    async def during(flight, vehicle):
        while flight.phase != FlightPhase.TRACK:
            await asyncio.sleep(0.1)
        before["vel"] = vehicle.params.get("MPC_XY_VEL_MAX")
        _client_batch(peer)
        await asyncio.sleep(2.0)
        before["armed"], before["mode"] = vehicle.autopilot.armed, vehicle.autopilot.mode_name

    async def main():
        return await fly_on_mock(dict(track="hover", duration_s=6.0, outs=(share_end,)), "px4", seed=2, during=during)

    result, _, vehicle = clock.run(main(), math.inf)
    assert result.completed, result.exit_reason
    (stats,) = result.summary()["out"].values()
    assert stats["policy"] == "watch" and stats["client_sysids"] == [255]
    assert stats["refused_by_message"] == {
        "COMMAND_LONG:400": 1,
        "SET_MODE": 1,
        "PARAM_SET": 1,
        "SET_POSITION_TARGET_LOCAL_NED": 1,
        "COMMAND_INT:192": 1,
        "REQUEST_DATA_STREAM": 1,
        "MISSION_COUNT": 1,
    }
    assert stats["refused"] == 7 and stats["forwarded"] == 4 and stats["from_client"] == 11
    # the reads were answered, to the client: it sees everything the vehicle sends
    assert any(m.get_type() == "PARAM_VALUE" and m.param_id == "MPC_XY_VEL_MAX" for _, m in peer.log)
    assert any(m.get_type() == "MISSION_COUNT" and m.target_system == 255 for _, m in peer.log)
    assert any(m.get_type() == "AUTOPILOT_VERSION" for _, m in peer.log)
    assert {"HEARTBEAT", "LOCAL_POSITION_NED", "ATTITUDE"} <= peer.types()
    # none of the changes reached the vehicle
    assert (
        before["armed"] is True
        and before["mode"] == "OFFBOARD"
        and vehicle.params.get("MPC_XY_VEL_MAX") == before["vel"] != 1.0
    )
    assert not any(m.get_type() == "COMMAND_ACK" and m.target_system == 255 and m.command == 400 for _, m in peer.log)


async def _share_rig(signing: SigningConfig | None = None, budget: float | None = None):
    vehicle_gcs, vehicle_end = loopback_pair()
    client_end, share_end = loopback_pair("client", "share")
    link = MavlinkLink(vehicle_gcs, signing=signing)
    await link.open()
    flying = [True]
    share = LinkShare(link, [share_end], budget_b_s=budget, flying=lambda: flying[0])
    await share.open()
    at_vehicle: list[bytes] = []
    at_client: list[bytes] = []
    vehicle_end.set_receiver(at_vehicle.append)
    client_end.set_receiver(at_client.append)
    return link, share, flying, vehicle_end, client_end, at_vehicle, at_client


def test_frames_pass_byte_for_byte_and_nothing_is_refused_once_brainpilot_no_longer_flies():
    async def main():
        link, share, flying, vehicle_end, client_end, at_vehicle, at_client = await _share_rig()
        vehicle = M.MAVLink(None, srcSystem=1, srcComponent=1)
        client = M.MAVLink(None, srcSystem=255, srcComponent=190)
        hb = vehicle.heartbeat_encode(M.MAV_TYPE_QUADROTOR, M.MAV_AUTOPILOT_PX4, 129, 6 << 16, 4).pack(vehicle)
        vehicle_end.send(hb)
        disarm = client.command_long_encode(1, 1, 400, 0, 0, 21196, 0, 0, 0, 0, 0).pack(client)
        client_end.send(disarm)
        await asyncio.sleep(0.1)
        assert at_client == [hb] and at_vehicle == []  # the vehicle's frame as it was; the disarm refused
        flying[0] = False  # the pilot took over: brainpilot sends nothing, a client's commands pass
        client_end.send(disarm)
        await asyncio.sleep(0.1)
        assert at_vehicle == [disarm]
        assert link.packets_forwarded == 1
        stats = share.summary()["loopback:share"]
        share.close()
        link.close()
        return stats

    stats = clock.run(main(), math.inf)
    assert (stats["refused"], stats["forwarded"], stats["to_client"]) == (1, 1, 1)


def test_a_client_is_held_to_its_share_of_the_budget():
    async def main():
        link, share, _, _, client_end, at_vehicle, _ = await _share_rig(budget=OUT_BUDGET_B_S)
        client = M.MAVLink(None, srcSystem=255, srcComponent=190)
        for _ in range(10):  # 21 B each: a burst of 210 B against 64 B/s
            client_end.send(client.heartbeat_encode(6, 8, 192, 0, 4).pack(client))
        await asyncio.sleep(0.01)
        first = len(at_vehicle)
        await asyncio.sleep(1.0)
        for _ in range(10):
            client_end.send(client.heartbeat_encode(6, 8, 192, 0, 4).pack(client))
        await asyncio.sleep(0.01)
        stats = share.summary()["loopback:share"]
        share.close()
        link.close()
        return first, len(at_vehicle), stats

    first, total, stats = clock.run(main(), math.inf)
    assert first == 3 and total == 6  # 3 x 21 B fit 64 B; a second later the bucket is full again
    assert stats["over_budget"] == 14 and stats["bytes_forwarded"] == 6 * 21


def test_on_a_signed_link_unsigned_client_frames_are_dropped_and_signed_ones_pass_as_they_are():
    async def main():
        link, share, flying, vehicle_end, client_end, at_vehicle, at_client = await _share_rig(SigningConfig(KEY))
        flying[0] = False  # the policy lets everything through: only signing decides here
        plain = M.MAVLink(None, srcSystem=255, srcComponent=190)
        keyed = M.MAVLink(None, srcSystem=254, srcComponent=190)
        keyed.signing.secret_key, keyed.signing.sign_outgoing, keyed.signing.link_id = KEY, True, 3
        keyed.signing.timestamp = 1
        client_end.send(plain.heartbeat_encode(6, 8, 192, 0, 4).pack(plain))
        signed = keyed.heartbeat_encode(6, 8, 192, 0, 4).pack(keyed)
        client_end.send(signed)
        vehicle = M.MAVLink(None, srcSystem=1, srcComponent=1)
        vehicle.signing.secret_key, vehicle.signing.sign_outgoing, vehicle.signing.timestamp = (
            KEY,
            True,
            now_timestamp(),
        )
        from_vehicle = vehicle.heartbeat_encode(2, 12, 129, 0, 4).pack(vehicle)
        vehicle_end.send(from_vehicle)
        await asyncio.sleep(0.1)
        stats = share.summary()["loopback:share"]
        share.close()
        link.close()
        return signed, from_vehicle, at_vehicle, at_client, stats

    signed, from_vehicle, at_vehicle, at_client, stats = clock.run(main(), math.inf)
    assert len(signed) == 21 + 13 and at_vehicle == [signed]  # the client's signature untouched, not re-signed
    assert at_client == [from_vehicle]  # the vehicle's signed frame forwarded as received
    assert stats["unsigned_dropped"] == 1 and stats["forwarded"] == 1


async def test_a_tcp_server_out_serves_every_client_that_connects():
    """`--out tcpin:H:P` (a QGroundControl TCP link connects to brainpilot), on a real loop and real sockets."""
    from tests.support.ports import free_port

    port = free_port(socket.SOCK_STREAM)
    vehicle_gcs, vehicle_end = loopback_pair()
    link = MavlinkLink(vehicle_gcs)
    await link.open()
    share = LinkShare(link, [f"tcpin:127.0.0.1:{port}"], flying=lambda: True)
    await share.open()
    at_vehicle: list[bytes] = []
    vehicle_end.set_receiver(at_vehicle.append)
    try:
        readers = [await asyncio.open_connection("127.0.0.1", port) for _ in range(2)]
        await asyncio.sleep(0.05)
        vehicle = M.MAVLink(None, srcSystem=1, srcComponent=1)
        hb = vehicle.heartbeat_encode(M.MAV_TYPE_QUADROTOR, M.MAV_AUTOPILOT_PX4, 129, 6 << 16, 4).pack(vehicle)
        vehicle_end.send(hb)
        for reader, _ in readers:  # both clients get the vehicle's frame
            assert await asyncio.wait_for(reader.readexactly(len(hb)), 2) == hb
        client = M.MAVLink(None, srcSystem=255, srcComponent=190)
        mine = client.heartbeat_encode(6, 8, 192, 0, 4).pack(client)
        refused = client.set_mode_encode(1, 1, 4 << 16).pack(client)
        readers[1][1].write(mine + refused)
        await readers[1][1].drain()
        for _ in range(100):
            if at_vehicle:
                break
            await asyncio.sleep(0.01)
        await asyncio.sleep(0.05)
        assert at_vehicle == [mine]
        (stats,) = share.summary().values()
        assert stats["refused_by_message"] == {"SET_MODE": 1} and stats["to_client"] == 1  # frames, not copies
    finally:
        for _, writer in readers:
            writer.close()
        share.close()
        link.close()
