"""The autopilot's own geofence: the mission protocol (`mission_type` FENCE) against the mock's PX4 and ArduPilot
personalities — upload, download, clear, retries under loss, the mock's refusals — the fence a flight installs
before arming, `brainpilot fence`, and the mock's fence action firing at the uploaded boundary when brainpilot's
own envelope is off (the flight then ends as a takeover). In-process, virtual time."""

from __future__ import annotations

import argparse
import asyncio
import contextlib
import io
import json
import math

import pytest
from pymavlink.dialects.v20 import ardupilotmega as M

from gcs.app import fence as fence_cmd
from gcs.core import clock
from gcs.core.loopback import loopback_pair
from gcs.flight import autopilot_fence as af
from gcs.flight.build import build_flight
from gcs.flight.flight import FlightConfig
from gcs.flight.safety import SafetyConfig
from gcs.flight.supervision import PILOT_TOOK_OVER
from gcs.link import mission
from gcs.link.codec import Autopilot
from gcs.link.mavlink_link import MavlinkLink
from gcs.link.mission import MissionError, MissionItem
from gcs.link.params import wait_autopilot
from gcs.vehicle.fence import box_around, circle_around, from_items, same_items
from gcs.vehicle.geodesy import north_east_of
from sitl_mock.runner import MockVehicle
from tests.support.mock import fly_on_mock, mock_link

AUTOPILOTS = ["px4", "ardupilot"]
AP = {"px4": Autopilot.PX4, "ardupilot": Autopilot.ARDUPILOT}


@contextlib.asynccontextmanager
async def _client(gcs_end):
    """A bare MavlinkLink on `gcs_end`, running, with the vehicle's (sysid, compid) found."""
    link = MavlinkLink(gcs_end)
    await link.open()
    task = asyncio.create_task(link.run())
    try:
        vehicle = await wait_autopilot(link, 10.0)
        assert vehicle is not None
        yield link, vehicle[0], vehicle[1]
    finally:
        task.cancel()
        with contextlib.suppress(asyncio.CancelledError):
            await task
        link.close()


def _home(vehicle) -> tuple[float, float]:
    lat, lon, _ = vehicle.autopilot.home
    return lat, lon


@pytest.mark.parametrize("autopilot", AUTOPILOTS)
@pytest.mark.parametrize("loss", [0.0, 0.25])
def test_circle_and_polygon_upload_read_back_identically_and_clear(autopilot, loss):
    async def main():
        async with mock_link(autopilot, seed=2, loss=loss) as (gcs_end, vehicle), _client(gcs_end) as (link, ts, tc):
            lat, lon = _home(vehicle)
            sent: list[str] = []
            orig = link.send
            link.send = lambda msg: (sent.append(msg.get_type()), orig(msg))[1]  # type: ignore[method-assign]
            for fence in (
                circle_around(lat, lon, 12.0, -7.0, 55.5, 40.0),
                box_around(lat, lon, (-30.0, 80.0), (-25.0, 45.0), 40.0),
            ):
                items = fence.items()
                await mission.upload(link, ts, tc, items)
                back = await mission.download(link, ts, tc)
                assert back == items  # the same integers and float32-exact params
                assert from_items(back, 40.0) is not None and same_items(items, back)
                # what the mock enforces is the uploaded geometry, in its local frame
                (area,) = vehicle.autopilot.uploaded_fence.areas
                if fence.kind == "circle":
                    assert (area.north_m, area.east_m, area.radius_m) == pytest.approx((12.0, -7.0, 55.5), abs=0.02)
                else:
                    want = [(-30.0, -25.0), (80.0, -25.0), (80.0, 45.0), (-30.0, 45.0)]
                    for got, exp in zip(area.vertices_ne_m, want, strict=True):
                        assert got == pytest.approx(exp, abs=0.02)
            await mission.clear(link, ts, tc)
            assert await mission.download(link, ts, tc) == []
            assert vehicle.autopilot.uploaded_fence.empty
            await mission.upload(link, ts, tc, circle_around(lat, lon, 0, 0, 30.0, None).items())
            await mission.upload(link, ts, tc, [])  # count 0 clears too
            assert await mission.download(link, ts, tc) == [] and vehicle.autopilot.uploaded_fence.empty
            # the mission and rally lists stay empty (answered, as QGC's connect sequence needs)
            assert await mission.download(link, ts, tc, mission.MISSION) == []
            assert await mission.download(link, ts, tc, mission.RALLY) == []
            return sent

    sent = clock.run(main(), float("inf"))
    requests = sent.count("MISSION_REQUEST_INT") + sent.count("MISSION_REQUEST_LIST")
    uploads = sent.count("MISSION_COUNT") + sent.count("MISSION_ITEM_INT")
    if loss:  # something was lost and re-sent: more than the lossless exchange needs (11 requests, 10 uploads)
        assert requests + uploads > 11 + 10
    else:
        assert (requests, uploads) == (11, 10)


class _Raw:
    """A raw MAVLink peer on a loopback end: send a message, collect what the vehicle sends back."""

    def __init__(self, gcs_end) -> None:
        self.end = gcs_end
        self.mav = M.MAVLink(None, srcSystem=255, srcComponent=190)
        self.parser = M.MAVLink(None)
        self.got: list = []
        gcs_end.set_receiver(self._on)

    def _on(self, data: bytes) -> None:
        for msg in self.parser.parse_buffer(data) or []:
            if msg.get_type().startswith("MISSION"):
                self.got.append(msg)

    async def ask(self, msg, settle_s: float = 0.2) -> list:
        self.got.clear()
        self.end.send(msg.pack(self.mav))
        await asyncio.sleep(settle_s)
        return [m for m in self.got if m.get_type() != "MISSION_CURRENT"]


def _item(seq: int, command: int = 5003, p1: float = 50.0, frame: int = 5, mtype: int = 1):
    return M.MAVLink_mission_item_int_message(
        1, 1, seq, frame, command, 0, 1, p1, 0, 0, 0, 473977420, 85455940, 0, mtype
    )


@pytest.mark.parametrize("autopilot", AUTOPILOTS)
def test_mock_rejects_bad_sequences_counts_and_items(autopilot):
    async def main():
        async with mock_link(autopilot, seed=1) as (gcs_end, vehicle):
            raw = _Raw(gcs_end)
            await asyncio.sleep(0.5)
            count = lambda n, t=1: M.MAVLink_mission_count_message(1, 1, n, t)  # noqa: E731
            # an item with no upload under way
            (ack,) = await raw.ask(_item(0))
            assert (ack.get_type(), ack.type) == ("MISSION_ACK", M.MAV_MISSION_INVALID_SEQUENCE)
            # too many items
            (ack,) = await raw.ask(count(1000))
            assert (ack.get_type(), ack.type) == ("MISSION_ACK", M.MAV_MISSION_NO_SPACE)
            # out of order: the expected item is re-requested, then the upload goes on
            (req,) = await raw.ask(count(2))
            assert (req.get_type(), req.seq, req.mission_type) == ("MISSION_REQUEST_INT", 0, 1)
            (req,) = await raw.ask(_item(1, 5001, 2))
            assert (req.get_type(), req.seq) == ("MISSION_REQUEST_INT", 0)
            # a polygon of 2 vertices is not a polygon
            (req,) = await raw.ask(_item(0, 5001, 2))
            assert req.seq == 1
            (ack,) = await raw.ask(_item(1, 5001, 2))
            assert (ack.get_type(), ack.type) == ("MISSION_ACK", M.MAV_MISSION_INVALID_PARAM1)
            # a command that is no fence item; a frame that is not global
            await raw.ask(count(1))
            (ack,) = await raw.ask(_item(0, M.MAV_CMD_NAV_WAYPOINT))
            assert ack.type == M.MAV_MISSION_UNSUPPORTED
            await raw.ask(count(1))
            (ack,) = await raw.ask(_item(0, frame=M.MAV_FRAME_LOCAL_NED))
            assert ack.type == M.MAV_MISSION_UNSUPPORTED_FRAME
            assert vehicle.autopilot.uploaded_fence.empty  # nothing of that was installed
            # a mission (type 0) upload of items is unsupported; downloads past the end are refused
            (ack,) = await raw.ask(count(3, 0))
            assert (ack.type, ack.mission_type) == (M.MAV_MISSION_UNSUPPORTED, 0)
            (ack,) = await raw.ask(M.MAVLink_mission_request_int_message(1, 1, 0, 1))
            assert ack.type == M.MAV_MISSION_INVALID_SEQUENCE
            # the legacy forms work like the INT ones; a lost ACK is answered again for the last item
            (req,) = await raw.ask(count(1))
            legacy = M.MAVLink_mission_item_message(1, 1, 0, 0, 5003, 0, 1, 25.0, 0, 0, 0, 47.397742, 8.545594, 0, 1)
            (ack,) = await raw.ask(legacy)
            assert ack.type == M.MAV_MISSION_ACCEPTED and not vehicle.autopilot.uploaded_fence.empty
            (ack,) = await raw.ask(legacy)
            assert ack.type == M.MAV_MISSION_ACCEPTED
            (item,) = await raw.ask(M.MAVLink_mission_request_message(1, 1, 0, 1))
            assert item.get_type() == "MISSION_ITEM" and (item.x, item.y, item.param1) == pytest.approx(
                (47.397742, 8.545594, 25.0)
            )

    clock.run(main(), float("inf"))


@pytest.mark.parametrize("autopilot", AUTOPILOTS)
def test_install_sets_the_parameters_and_a_refusal_is_an_error(autopilot):
    async def main():
        async with mock_link(autopilot, seed=1) as (gcs_end, vehicle), _client(gcs_end) as (link, ts, tc):
            lat, lon = _home(vehicle)
            safety = SafetyConfig(fence="box", autopilot_fence_margin_m=7.0, autopilot_fence_action="land")
            fence = af.fence_for(safety, lat, lon)
            assert fence is not None and fence.kind == "polygon" and fence.max_alt_m == 37.0
            await af.install(link, ts, tc, AP[autopilot], fence, "land")
            p = vehicle.params.get
            if autopilot == "px4":
                assert (p("GF_ACTION"), p("GF_MAX_VER_DIST")) == (5, 37.0)
            else:
                assert (p("FENCE_ENABLE"), p("FENCE_ACTION"), p("FENCE_ALT_MAX")) == (1, 2, 37.0)
                assert int(p("FENCE_TYPE")) & 5 == 5
            # the box enlarged by the margin, around home
            back = await af.read_back(link, ts, tc, AP[autopilot])
            assert back is not None and back.max_alt_m == 37.0
            corners = [north_east_of(lat, lon, *v) for v in back.vertices_lat_lon_deg]
            want = [(-107.0, -107.0), (307.0, -107.0), (307.0, 207.0), (-107.0, 207.0)]
            for got, exp in zip(corners, want, strict=True):
                assert got == pytest.approx(exp, abs=0.05)
            if autopilot == "ardupilot":
                with pytest.raises(af.AutopilotFenceError, match="no fence action 'terminate'"):
                    await af.install(link, ts, tc, AP[autopilot], fence, "terminate")
            # a vehicle that refuses the upload: one line, typed
            bad = [MissionItem(5003, -1.0, 473977420, 85455940)]
            with pytest.raises(MissionError, match="invalid param1") as err:
                await mission.upload(link, ts, tc, bad)
            assert err.value.result == M.MAV_MISSION_INVALID_PARAM1

    clock.run(main(), float("inf"))


def test_a_silent_vehicle_times_out_after_the_retries():
    async def main():
        gcs_end, _vehicle_end = loopback_pair()  # nobody on the vehicle's end
        link = MavlinkLink(gcs_end)
        await link.open()
        loop = asyncio.get_running_loop()
        started = loop.time()
        try:
            with pytest.raises(MissionError, match="no answer from the vehicle after 5 retries") as err:
                await mission.upload(link, 1, 1, [MissionItem(5003, 10.0, 1, 1)])
            assert err.value.result is None
            assert loop.time() - started == pytest.approx(6 * mission.TIMEOUT_S)
            with pytest.raises(MissionError, match="no answer"):
                await mission.download(link, 1, 1)
        finally:
            link.close()

    clock.run(main(), float("inf"))


@pytest.mark.parametrize("autopilot", AUTOPILOTS)
def test_a_flight_installs_its_fence_before_arming(autopilot):
    safety = SafetyConfig(fence_radius_m=120.0, autopilot_fence_action="hold")
    result, _, vehicle = clock.run(
        fly_on_mock(dict(track="hover", duration_s=3.0, safety=safety, autopilot_fence=True), autopilot, seed=1),
        float("inf"),
    )
    assert result.completed, result.exit_reason
    assert result.autopilot_fence == "circle"
    (area,) = vehicle.autopilot.uploaded_fence.areas
    assert (area.north_m, area.east_m, area.radius_m) == pytest.approx((0.0, 0.0, 130.0), abs=0.02)
    events = [e for _, e in vehicle.events]
    uploaded = next(i for i, e in enumerate(events) if e.startswith("fence uploaded"))
    armed = next(i for i, e in enumerate(events) if e.startswith("armed"))
    assert uploaded < armed
    p = vehicle.params.get
    assert (p("GF_ACTION") == 2) if autopilot == "px4" else (p("FENCE_ENABLE"), p("FENCE_ACTION")) == (1, 4)


def test_a_fence_the_vehicle_refuses_keeps_it_on_the_ground():
    async def main():
        async with mock_link("px4", seed=1) as (gcs_end, vehicle):
            vehicle.endpoint.missions.MAX_FENCE_ITEMS = 0  # a vehicle with no room for a fence
            config = FlightConfig(connect=gcs_end, track="hover", duration_s=3.0, autopilot_fence=True)
            result = await build_flight(config, None).run()
            return result, vehicle

    result, vehicle = clock.run(main(), float("inf"))
    assert not result.completed
    assert (
        result.exit_reason
        == "not arming: autopilot fence: mission upload (1 items, type 1): the vehicle answered no space"
    )
    assert not any(e.startswith("armed") for _, e in vehicle.events)


# -- the mock's fence action at the uploaded boundary ----------------------------------------------------------

BREACH = {  # autopilot: (fence shape, action, the mode that action flies)
    "px4": ("cylinder", "hold", "AUTO.LOITER"),
    "ardupilot": ("box", "rtl", "RTL"),
}


@pytest.mark.parametrize("autopilot", AUTOPILOTS)
def test_the_autopilot_fence_catches_a_vehicle_brainpilot_lets_out(autopilot):
    """brainpilot's own envelope off (fence = none); another ground station (a second link to the mock) installed
    the autopilot fence; the track runs 100 m north, through it. The mock's fence action fires where the vehicle
    crosses the uploaded boundary, and the flight ends as a takeover: nothing commanded after it."""
    shape, action, mode = BREACH[autopilot]

    async def main():
        gcs_end, vehicle_end = loopback_pair()
        other_end, other_vehicle_end = loopback_pair("qgc", "vehicle2")
        async with MockVehicle(autopilot, [vehicle_end, other_vehicle_end], seed=1) as vehicle:
            lat, lon = _home(vehicle)
            geometry = SafetyConfig(
                fence=shape, fence_radius_m=30.0, fence_north_m=(-20.0, 35.0), fence_east_m=(-20.0, 20.0)
            )
            fence = af.fence_for(geometry, lat, lon)  # + 10 m: a circle of 40 m, a box to 45 m north
            async with _client(other_end) as (link, ts, tc):
                await af.install(link, ts, tc, AP[autopilot], fence, action)
            breach: dict = {}
            inbound: list[tuple[float, int, str]] = []
            handle = vehicle.endpoint.handle

            def recording(link, msg):
                if msg.get_type() in ("SET_POSITION_TARGET_LOCAL_NED", "COMMAND_LONG", "SET_MODE", "COMMAND_INT"):
                    inbound.append((vehicle.t_s, msg.get_srcSystem(), msg.get_type()))
                handle(link, msg)

            vehicle.endpoint.handle = recording

            async def watch(feed) -> None:
                while "t" not in breach:
                    if vehicle.autopilot.fence_breached:
                        breach["t"] = vehicle.t_s
                        breach["pos"] = vehicle.sim.state().pos_ned_m
                    await asyncio.sleep(0.005)
                while vehicle.autopilot.mode_name != mode:
                    await asyncio.sleep(0.005)
                breach["mode_t"] = vehicle.t_s
                await asyncio.sleep(3.0)
                breach["mode_after_3s"] = vehicle.autopilot.mode_name
                flight.abort.request("test over")  # the operator quits the watch (the vehicle is the pilot's)
                await asyncio.Event().wait()

            config = FlightConfig(
                connect=gcs_end,
                track="line",
                speed_m_s=3.0,
                safety=SafetyConfig(fence="none"),
                heartbeat_timeout_s=10.0,
            )
            flight = build_flight(config, None, tasks=[watch])
            async with asyncio.timeout(300.0):  # virtual seconds: a hang fails instead of spinning
                result = await flight.run()
            return result, flight, vehicle, breach, inbound

    result, flight, vehicle, breach, inbound = clock.run(main(), float("inf"))
    assert result.exit_reason.startswith(PILOT_TOOK_OVER), result.exit_reason
    assert mode in result.exit_reason
    n, e, _ = breach["pos"]
    if shape == "cylinder":
        assert math.hypot(n, e) == pytest.approx(40.0, abs=0.5)
    else:
        assert n == pytest.approx(45.0, abs=0.5) and abs(e) < 20.0
    assert breach["mode_t"] - breach["t"] < 0.1 and breach["mode_after_3s"] == mode
    texts = [t for _, t in vehicle.endpoint.statustexts_sent]
    assert any(("Geofence violated" if autopilot == "px4" else "Fence Breached: polygon") in t for t in texts), texts
    # the pilot (here the autopilot's failsafe) wins: nothing commanded from us once the mode was out
    mode_seen = breach["mode_t"] + 1.05  # at most one heartbeat later brainpilot knows
    assert [r for r in inbound if r[1] == flight.link.sysid and r[0] > mode_seen] == []
    assert [r for r in inbound if r[1] == flight.link.sysid and r[0] < breach["t"]], "it did fly"


# -- brainpilot fence ------------------------------------------------------------------------------------------


def _args(*argv: str) -> argparse.Namespace:
    parser = argparse.ArgumentParser()
    fence_cmd.configure(parser)
    args = parser.parse_args(list(argv))
    fence_cmd.check(args)
    return args


@pytest.mark.parametrize("autopilot", AUTOPILOTS)
def test_fence_cli_upload_download_clear(autopilot, tmp_path):
    cfg = tmp_path / "b.toml"
    cfg.write_text('[safety]\nfence = "cylinder"\nfence_radius_m = 80.0\nautopilot_fence_margin_m = 5.0\n')

    async def run(gcs_end, *argv: str) -> tuple[int, str, str]:
        out, err = io.StringIO(), io.StringIO()
        code = await fence_cmd.run_async(_args(*argv), connect=gcs_end, out=out, err=err)
        return code, out.getvalue(), err.getvalue()

    async def main():
        async with mock_link(autopilot, seed=1) as (gcs_end, vehicle):
            code, out, err = await run(gcs_end, "--config", str(cfg), "upload")
            assert code == 0 and out.startswith("circle inclusion: centre") and "radius 85 m" in out
            assert "read back identical" in err
            code, out, _ = await run(gcs_end, "download", "--json")
            got = json.loads(out)
            lat, lon = _home(vehicle)
            assert got["kind"] == "circle" and got["radius_m"] == 85.0 and got["max_alt_m"] == 35.0
            assert got["center_lat_lon_deg"] == pytest.approx([lat, lon], abs=1e-7)
            code, out, err = await run(gcs_end, "clear")
            assert code == 0 and "fence cleared" in err
            code, out, _ = await run(gcs_end, "download")
            assert out.strip() == "no fence" and vehicle.autopilot.uploaded_fence.empty

    clock.run(main(), float("inf"))


def test_fence_cli_usage_errors(tmp_path):
    cfg = tmp_path / "none.toml"
    cfg.write_text('[safety]\nfence = "none"\n')
    with pytest.raises(fence_cmd.UserError, match=r"\[safety\] fence = none: there is no fence to upload"):
        _args("--config", str(cfg), "upload")
    with pytest.raises(fence_cmd.UserError, match="--json: only for download"):
        _args("--json", "clear")
    bad = tmp_path / "bad.toml"
    bad.write_text('[safety]\nautopilot_fence_action = "explode"\n')
    with pytest.raises(fence_cmd.UserError, match="autopilot_fence_action"):
        _args("--config", str(bad), "upload")


def test_fence_cli_against_sim_subprocess():
    import subprocess
    import sys

    from tests.support.procs import SimProcess

    with SimProcess("--autopilot", "px4", "--mavlink", "tcpin:127.0.0.1:0") as sim:
        port = sim.endpoints[0].rsplit(":", 1)[1]
        cmd = [sys.executable, "-m", "gcs", "fence", "--connect", f"tcp:127.0.0.1:{port}", "--timeout", "10"]
        done = subprocess.run([*cmd, "upload"], capture_output=True, text=True, timeout=60)
        assert done.returncode == 0, done.stderr
        assert "radius 310 m, max altitude 40 m" in done.stdout and "read back identical" in done.stderr
        done = subprocess.run([*cmd, "download", "--json"], capture_output=True, text=True, timeout=60)
        assert done.returncode == 0 and json.loads(done.stdout)["radius_m"] == 310.0, done
        done = subprocess.run([*cmd, "--json", "upload"], capture_output=True, text=True, timeout=60)
        assert done.returncode == 2 and done.stderr.count("\n") == 1 and "--json" in done.stderr, done.stderr
