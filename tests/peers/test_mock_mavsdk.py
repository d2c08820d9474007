"""End to end: MAVSDK 4.x (native ctypes binding, `mavsdk.asyncio`) flies `brainpilot sim --autopilot px4`.

The mock is a subprocess sending to MAVSDK's `udpin://` port like PX4 SITL sends to 14540. MAVSDK's own
timeouts are wall-clock, so the sim runs at a modest speedup; simulated durations are divided by SPEEDUP.
"""

from __future__ import annotations

import asyncio

import pytest

from tests.support.ports import free_port
from tests.support.procs import SimProcess

pytestmark = pytest.mark.needs("mavsdk")

SPEEDUP = 3.0


def _wall(sim_s: float) -> float:
    return sim_s / SPEEDUP


async def _first(agen, pred, sim_timeout_s: float):
    async def scan():
        async for item in agen:
            if pred(item):
                return item

    try:
        return await asyncio.wait_for(scan(), _wall(sim_timeout_s))
    finally:
        await agen.aclose()


async def _fly(port: int) -> dict:
    from mavsdk.asyncio import ComponentType, Configuration, Mavsdk
    from mavsdk.asyncio.plugins.action import ActionAsync
    from mavsdk.asyncio.plugins.offboard import OffboardAsync, VelocityNedYaw
    from mavsdk.asyncio.plugins.telemetry import FlightMode, TelemetryAsync

    out: dict = {}
    config = Configuration.create_with_component_type(ComponentType.GROUND_STATION)
    async with Mavsdk(config) as sdk:
        await sdk.add_any_connection(f"udpin://127.0.0.1:{port}")
        system = await sdk.first_autopilot(timeout_s=10.0)
        assert system is not None, "MAVSDK discovered no autopilot"
        out["autopilot"] = await system.autopilot_type()
        telemetry, action, offboard = TelemetryAsync(system), ActionAsync(system), OffboardAsync(system)
        try:
            health = await _first(
                telemetry.subscribe_health(),
                lambda h: h.is_global_position_ok and h.is_home_position_ok and h.is_armable,
                40,
            )
            out["health"] = health
            await action.arm()
            await _first(telemetry.subscribe_armed(), bool, 3)
            await action.takeoff()
            # climb ends: hold (AUTO.LOITER) at MIS_TAKEOFF_ALT
            await _first(telemetry.subscribe_flight_mode(), lambda m: m == FlightMode.TAKEOFF, 3)
            await _first(telemetry.subscribe_flight_mode(), lambda m: m == FlightMode.HOLD, 20)
            pos0 = await _first(telemetry.subscribe_position_velocity_ned(), lambda p: True, 2)
            out["takeoff_down_m"] = pos0.position.down_m

            await offboard.set_velocity_ned(VelocityNedYaw(0.0, 0.0, 0.0, 0.0))
            await offboard.start()
            await _first(telemetry.subscribe_flight_mode(), lambda m: m == FlightMode.OFFBOARD, 3)
            start = await _first(telemetry.subscribe_position_velocity_ned(), lambda p: True, 2)
            await offboard.set_velocity_ned(VelocityNedYaw(2.0, 0.0, 0.0, 0.0))
            await asyncio.sleep(_wall(5.0))
            end = await _first(telemetry.subscribe_position_velocity_ned(), lambda p: True, 2)
            out["north_m"] = end.position.north_m - start.position.north_m
            out["vx_m_s"] = end.velocity.north_m_s
            await offboard.set_velocity_ned(VelocityNedYaw(0.0, 0.0, 0.0, 0.0))
            await offboard.stop()
            await _first(telemetry.subscribe_flight_mode(), lambda m: m != FlightMode.OFFBOARD, 3)

            await action.land()
            await _first(telemetry.subscribe_armed(), lambda armed: not armed, 40)
            out["disarmed"] = True
            out["final_down_m"] = (
                await _first(telemetry.subscribe_position_velocity_ned(), lambda p: True, 2)
            ).position.down_m
        finally:
            for plugin in (offboard, action, telemetry):
                destroy = getattr(plugin, "destroy", None)
                if destroy is not None:
                    destroy()
    return out


def test_mavsdk_arms_takes_off_offboard_north_lands_and_disarms():
    port = free_port()
    with SimProcess(
        "--autopilot",
        "px4",
        "--mavlink",
        f"udpout:127.0.0.1:{port}",
        "--speedup",
        str(SPEEDUP),
        "--boot-time",
        "2",
        "--seed",
        "5",
    ) as sim:
        out = asyncio.run(asyncio.wait_for(_fly(port), 60))
        log = sim.output()
    from mavsdk.asyncio import Autopilot

    assert out["autopilot"] == Autopilot.PX4
    assert out["health"].is_global_position_ok and out["health"].is_home_position_ok
    assert -3.0 < out["takeoff_down_m"] < -2.0  # MIS_TAKEOFF_ALT 2.5 m
    assert out["north_m"] >= 5.0, out
    assert out["disarmed"]
    assert abs(out["final_down_m"]) < 0.3
    assert "OFFBOARD" in log  # the mock logged the mode change
