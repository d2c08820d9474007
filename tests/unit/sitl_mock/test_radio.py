"""The radio emulator (sitl_mock.radio): its arithmetic, its spec, and the link it makes, on virtual time."""

from __future__ import annotations

import asyncio
import math

import pytest
from pymavlink.dialects.v20 import ardupilotmega as M

from gcs.core import clock
from gcs.core.errors import UserError
from gcs.core.loopback import loopback_pair
from sitl_mock.radio import (
    RADIO_COMPID,
    RADIO_SYSID,
    SENSITIVITY_DBM,
    RadioConfig,
    RadioLink,
    air_bytes_s,
    packet_error,
    parse_radio_spec,
    received_dbm,
    rssi_byte,
    serial_bytes_s,
    txbuf_percent,
)
from sitl_mock.transports import VehicleLoopbackTransport


def test_link_arithmetic_matches_the_notes():
    assert serial_bytes_s(57600) == 5760.0  # 8N1: ten bits a byte
    assert air_bytes_s(64, ecc=False) == pytest.approx(7200.0)  # ~90 % of 8000 B/s
    assert air_bytes_s(64, ecc=True) == pytest.approx(3600.0)  # Golay halves it
    assert received_dbm(500.0, 500.0) == pytest.approx(SENSITIVITY_DBM)
    assert received_dbm(50.0, 500.0) == pytest.approx(SENSITIVITY_DBM + 20.0)  # free space: 20 dB a decade
    assert packet_error(20.0) < 0.001 < packet_error(6.0) < packet_error(0.0) < 1.0 == packet_error(-4.0)
    assert rssi_byte(-127.0) == 0 and rssi_byte(0.0) == 241 and rssi_byte(10.0) == 254 and rssi_byte(-48.0) == 150
    assert txbuf_percent(2048, 2048) == 100 and txbuf_percent(1000, 2048) == 48 and txbuf_percent(0, 2048) == 0


def test_spec_parses_and_names_what_is_wrong():
    cfg = parse_radio_spec("sik:air=32,ecc=on,baud=57600,buf=1024,range=400,loss=0.01")
    assert (cfg.air_kbps, cfg.ecc, cfg.baud, cfg.buffer_b, cfg.range_m, cfg.loss) == (32, True, 57600, 1024, 400, 0.01)
    assert parse_radio_spec("sik") == RadioConfig() and math.isinf(RadioConfig().range_m)
    for bad, says in (
        ("sik:air=65", "SiK offers"),
        ("sik:ecc=maybe", "ecc='maybe'"),
        ("sik:colour=red", "KEY=VALUE"),
        ("lora:air=64", "expected sik"),
        ("sik:baud=12345", "baud 12345"),
    ):
        with pytest.raises(UserError, match=says):
            parse_radio_spec(bad)


def test_sim_flag_is_one_line_exit_2(capsys):
    from sitl_mock.cli import main

    assert main(["--radio", "sik:air=70"]) == 2
    err = capsys.readouterr().err.strip()
    assert err.startswith("sitl_mock: error: --radio 'sik:air=70': air rate 70 kbps") and "\n" not in err


def _heartbeat(mav: M.MAVLink) -> bytes:
    return M.MAVLink_heartbeat_message(M.MAV_TYPE_GCS, M.MAV_AUTOPILOT_INVALID, 0, 0, 0, 3).pack(mav)


async def _pump(config: RadioConfig, uplink_b_s: float, seconds: float) -> tuple[RadioLink, list, int]:
    """The GCS writes `uplink_b_s` of 65-byte frames (a heartbeat a second) into the radio; returns what the
    vehicle got (bytes) and the RADIO_STATUS the GCS got."""
    gcs_end, vehicle_end = loopback_pair()
    radio = RadioLink(VehicleLoopbackTransport(vehicle_end), config)
    got = bytearray()
    radio.set_receiver(lambda data, source: got.extend(data))
    statuses = []
    parser = M.MAVLink(None)
    parser.robust_parsing = True

    def on_gcs(data: bytes) -> None:
        for msg in parser.parse_buffer(data) or []:
            if msg.get_type() == "RADIO_STATUS":
                statuses.append(msg)

    gcs_end.set_receiver(on_gcs)
    await radio.start()
    mav = M.MAVLink(None, srcSystem=255, srcComponent=190)
    loop = asyncio.get_running_loop()
    t0 = loop.time()
    frame = bytes(65)
    n = 0
    while loop.time() - t0 < seconds:
        if n % max(1, round(uplink_b_s / 65)) == 0:
            gcs_end.send(_heartbeat(mav))
        gcs_end.send(frame)
        n += 1
        await asyncio.sleep(65 / uplink_b_s)
    await asyncio.sleep(1.0)
    radio.close()
    return radio, statuses, len(got)


def test_air_capacity_and_buffer_overflow_on_virtual_time():
    cfg = RadioConfig(air_kbps=32, ecc=True)  # 1800 B/s of payload, one way when the other is idle
    radio, statuses, got = clock.run(_pump(cfg, 1200.0, 10.0), math.inf)
    assert radio.ground.stats.overflows == 0 and got >= 10 * 1200 * 0.95  # it fits: everything arrives
    assert statuses and all(s.get_srcSystem() == RADIO_SYSID and s.get_srcComponent() == RADIO_COMPID for s in statuses)
    assert min(s.txbuf for s in statuses) > 50
    seqs = [s.get_seq() for s in statuses]
    assert seqs == list(range(seqs[0], seqs[0] + len(seqs)))  # the ground radio numbers its own reports

    radio, statuses, got = clock.run(_pump(cfg, 3000.0, 10.0), math.inf)
    assert radio.ground.stats.overflows > 0  # more than the air carries: the buffer fills and drops
    assert got <= 11 * cfg.air_bytes_s  # never more than the air rate (10 s + the drain)
    assert min(s.txbuf for s in statuses) < 10  # and the radio says so


def test_range_fades_the_link_and_ends_it():
    async def at(distance_m: float):
        gcs_end, vehicle_end = loopback_pair()
        radio = RadioLink(
            VehicleLoopbackTransport(vehicle_end), RadioConfig(range_m=300.0), distance_m=lambda: distance_m
        )
        got = []
        radio.set_receiver(lambda data, source: got.append(data))
        await radio.start()
        for _ in range(200):
            gcs_end.send(bytes(40))
            await asyncio.sleep(0.05)
        await asyncio.sleep(1.0)
        radio.close()
        return len(got), radio.air.rssi_dbm

    near, rssi_near = clock.run(at(30.0), math.inf)
    edge, rssi_edge = clock.run(at(280.0), math.inf)
    beyond, _ = clock.run(at(400.0), math.inf)
    assert near == 200 and rssi_near > rssi_edge + 15  # ~20 dB between 30 m and 280 m
    assert 0 < edge < near  # the fade margin is under 1 dB: most packets are lost
    assert beyond == 0


def test_random_loss_and_fades_lose_their_share_of_packets():
    async def delivered(config: RadioConfig, n: int = 2000) -> tuple[float, float]:
        gcs_end, vehicle_end = loopback_pair()
        radio = RadioLink(VehicleLoopbackTransport(vehicle_end), config)
        got = []
        radio.set_receiver(lambda data, source: got.append(data))
        await radio.start()
        for _ in range(n):
            gcs_end.send(bytes(40))
            await asyncio.sleep(0.05)
        await asyncio.sleep(1.0)
        radio.close()
        st = radio.ground.stats
        return len(got) / n, st.packets_lost / st.packets_sent

    frames, packets = clock.run(delivered(RadioConfig(loss=0.2)), math.inf)
    assert packets == pytest.approx(0.2, abs=0.03)
    # a lost packet costs a window of silence, and the frames queued meanwhile share the next packet's fate
    assert 0.5 < frames < 0.8
    # a fade every 2 s on average, 1 s long: a third of the time faded (lambda d / (1 + lambda d)), and the
    # turns lost at its start and end batch more frames into lost packets
    frames, packets = clock.run(delivered(RadioConfig(fade=0.5, fade_s=1.0)), math.inf)
    assert 0.3 < frames < 0.67 and packets > 0.2
