"""Link sharing (`fly --out`), end to end: `brainpilot sim` (PX4) over UDP, brainpilot flying it with an `--out`
URL, and a second ground station (sysid 255 like QGroundControl, on its own UDP socket) on that URL. The
station sees the vehicle's heartbeats and telemetry; its DO_SET_MODE (to RTL) is refused while brainpilot
flies under `watch` (`brainpilot fly` in its own process, the station pymavlink's mavutil in this one: the
vehicle never leaves OFFBOARD, the refusals are in the summary's `out` block and on stderr) and passes under
`full` (the flight in-process: the vehicle goes to RTL, the station gets the vehicle's ACK, brainpilot sees
the takeover and sends nothing more)."""

from __future__ import annotations

import asyncio
import json
import subprocess
import sys
import time
from pathlib import Path

from pymavlink.dialects.v20 import ardupilotmega as mavlink

from gcs.flight.build import build_flight
from gcs.flight.flight import FlightConfig
from gcs.flight.topics import FlightPhase
from tests.support.harness import run_debug
from tests.support.ports import free_port
from tests.support.procs import SimProcess, spawned

SPEEDUP = 2.0  # two processes on a loaded machine: at 10x ACKs came later than their timeout
PX4_RTL = (4, 5)  # main_mode AUTO, sub_mode RTL
PX4_OFFBOARD = 6 << 16
VENV_BIN = Path(sys.executable).parent


class _Client(asyncio.DatagramProtocol):
    """A second ground station on brainpilot's --out: records what it hears, sends as QGC does (255/190)."""

    def __init__(self) -> None:
        self.rx = mavlink.MAVLink(None)
        self.rx.robust_parsing = True
        self.tx = mavlink.MAVLink(None, srcSystem=255, srcComponent=190)
        self.msgs: list = []
        self.addr = None
        self.transport: asyncio.DatagramTransport | None = None

    def connection_made(self, transport) -> None:
        self.transport = transport

    def datagram_received(self, data: bytes, addr) -> None:
        self.addr = addr
        self.msgs.extend(m for m in (self.rx.parse_buffer(data) or []) if m.get_type() != "BAD_DATA")

    def send(self, msg) -> None:
        assert self.transport is not None and self.addr is not None
        self.transport.sendto(msg.pack(self.tx), self.addr)


def _client_task(port: int, client: _Client):
    async def client_station(feed) -> None:
        loop = asyncio.get_running_loop()
        tr, _ = await loop.create_datagram_endpoint(lambda: client, local_addr=("127.0.0.1", port))
        try:
            while feed.phase.latest() != FlightPhase.TRACK or client.addr is None:
                await asyncio.sleep(0.1)
            client.send(client.tx.heartbeat_encode(mavlink.MAV_TYPE_GCS, mavlink.MAV_AUTOPILOT_INVALID, 192, 0, 4))
            await asyncio.sleep(1.0)
            for confirmation in range(3):  # QGC's three tries
                client.send(
                    client.tx.command_long_encode(
                        1, 1, mavlink.MAV_CMD_DO_SET_MODE, confirmation, 1, *PX4_RTL, 0, 0, 0, 0
                    )
                )
                await asyncio.sleep(0.5)
            await asyncio.Event().wait()
        finally:
            tr.close()

    return client_station


def _fly_shared(policy: str) -> tuple:
    sim_port, client_port = free_port(), free_port()
    client = _Client()
    with SimProcess(
        "--autopilot", "px4", "--mavlink", f"udpout:127.0.0.1:{sim_port}", "--speedup", str(SPEEDUP), "--seed", "3"
    ) as sim:

        async def main():
            config = FlightConfig(
                connect=f"udpin:127.0.0.1:{sim_port}",
                track="hover",
                duration_s=8.0,
                heartbeat_timeout_s=60.0,
                outs=(f"udpout:127.0.0.1:{client_port}",),
                out_policy=policy,
            )
            flight = build_flight(config, tasks=[_client_task(client_port, client)])
            return await flight.run()

        result = run_debug(main, speedup=SPEEDUP)
        sim.wait_for_line(r"disarmed", 10.0)
        log = sim.output()
    return result, client, log


def _heard(client: _Client, sysid: int) -> set[str]:
    return {m.get_type() for m in client.msgs if m.get_srcSystem() == sysid}


def test_under_full_a_second_stations_mode_change_passes_and_brainpilot_stands_by():
    policy = "full"
    result, client, log = _fly_shared(policy)
    out = result.summary()["out"]
    (url,) = out
    stats = out[url]
    assert {"HEARTBEAT", "LOCAL_POSITION_NED", "ATTITUDE"} <= _heard(client, 1), _heard(client, 1)  # the vehicle
    assert not _heard(client, 245)  # brainpilot's own frames are not forwarded
    assert stats["to_client"] > 100 and stats["client_sysids"] == [255]
    acks = [  # the vehicle's answers to the client (brainpilot's own, to 245, reach it too: it sees all traffic)
        m
        for m in client.msgs
        if m.get_type() == "COMMAND_ACK" and m.command == mavlink.MAV_CMD_DO_SET_MODE and m.target_system == 255
    ]
    assert stats["refused"] == 0 and stats["forwarded"] >= 2, stats
    assert "-> AUTO.RTL" in log, log[-2000:]
    assert acks and acks[0].result == mavlink.MAV_RESULT_ACCEPTED
    assert not result.completed and result.exit_reason.startswith("pilot took over"), result.exit_reason
    assert "AUTO.RTL" in result.exit_reason and result.landing == "none"


def test_brainpilot_fly_out_with_a_pymavlink_station_in_another_process_refuses_its_mode_change(tmp_path):
    """Three processes: the mock, `brainpilot fly --out udpout:...` and this test as a pymavlink ground station
    (mavutil, sysid 255, listening like QGroundControl on its port). It watches the flight, tries to switch
    the vehicle to RTL three times while brainpilot flies in OFFBOARD; `watch` refuses all three."""
    from pymavlink import mavutil

    sim_port, client_port = free_port(), free_port()
    summary = tmp_path / "summary.json"
    station = mavutil.mavlink_connection(f"udpin:127.0.0.1:{client_port}", source_system=255, source_component=190)
    heard: set[str] = set()
    acks = []
    try:
        with (
            SimProcess(
                "--autopilot", "px4", "--mavlink", f"udpout:127.0.0.1:{sim_port}", "--speedup", str(SPEEDUP)
            ) as sim,
            spawned(
                [
                    str(VENV_BIN / "brainpilot"),
                    *("fly", "--connect", f"udpin:127.0.0.1:{sim_port}", "--track", "hover", "--duration", "8"),
                    *("--speedup", str(SPEEDUP), "--status", "off", "--summary-json", str(summary)),
                    *("--out", f"udpout:127.0.0.1:{client_port}"),
                ],
                stdout=subprocess.PIPE,
                stderr=subprocess.PIPE,
                text=True,
            ) as fly,
        ):

            def listen(until) -> bool:
                deadline = time.monotonic() + 60.0
                while time.monotonic() < deadline and fly.poll() is None:
                    m = station.recv_match(blocking=True, timeout=0.2)
                    if m is None:
                        continue
                    if m.get_srcSystem() == 1:
                        heard.add(m.get_type())
                    if m.get_type() == "COMMAND_ACK" and m.target_system == 255:
                        acks.append(m)
                    if until(m):
                        return True
                return False

            assert listen(
                lambda m: m.get_type() == "HEARTBEAT" and m.get_srcSystem() == 1 and m.custom_mode == PX4_OFFBOARD
            )
            for confirmation in range(3):  # QGroundControl's three tries, 0.5 s apart
                station.mav.command_long_send(
                    1, 1, mavutil.mavlink.MAV_CMD_DO_SET_MODE, confirmation, 1, *PX4_RTL, 0, 0, 0, 0
                )
                listen(lambda m, t=time.monotonic() + 0.5: time.monotonic() > t)
            _, err = fly.communicate(timeout=120)
            sim.wait_for_line(r"disarmed", 10.0)
            log = sim.output()
    finally:
        station.close()
    assert fly.returncode == 0, err[-2000:]
    data = json.loads(summary.read_text())
    (stats,) = data["out"].values()
    assert stats["refused_by_message"] == {"COMMAND_LONG:176": 3} and stats["client_sysids"] == [255], stats
    assert stats["to_client"] > 100 and stats["policy"] == "watch"
    assert f"--out udpout:127.0.0.1:{client_port}: " in err and "3 refused (3 COMMAND_LONG:176)" in err, err
    assert {"HEARTBEAT", "LOCAL_POSITION_NED", "ATTITUDE"} <= heard, heard
    assert "AUTO.RTL" not in log and not acks  # the vehicle never heard the station's command
