"""ArduCopter's GCS failsafe counts only heartbeats from SYSID_MYGCS: the flight reads it and takes it as its own
sysid (unless the user chose one), so a lost link really triggers the vehicle's failsafe."""

from __future__ import annotations

import asyncio

from gcs.core.loopback import loopback_pair
from gcs.flight.build import build_flight
from gcs.flight.flight import FlightConfig
from sitl_mock.runner import MockVehicle
from tests.support.harness import run_debug


def _fly(sysid: int | None):  # type: ignore[no-untyped-def]
    obs: dict = {}

    async def main():
        a, b = loopback_pair()
        async with MockVehicle("ardupilot", [b], seed=2) as vehicle:
            vehicle.params.set("FS_GCS_ENABLE", 1)  # RTL when the ground station goes quiet
            vehicle.params.set("SYSID_MYGCS", 251)

            async def during(feed):
                while not (flight.phase == "track" and flight.metrics.duration_s >= 5.0):
                    await asyncio.sleep(0.05)
                obs["sysid"] = flight.link.sysid
                vehicle.outage(8.0)  # both directions silent for 8 s
                await asyncio.sleep(7.5)
                obs["mode_in_outage"] = vehicle.autopilot.mode_name
                await asyncio.Event().wait()

            kw = {} if sysid is None else {"sysid": sysid}
            flight = build_flight(
                FlightConfig(connect=a, track="line", speed_m_s=3.0, link_policy="abort", **kw), tasks=[during]
            )
            result = await flight.run()
            return result

    result = run_debug(main)
    return result, obs


def test_default_sysid_becomes_sysid_mygcs_and_the_vehicles_failsafe_fires():
    result, obs = _fly(None)
    assert obs["sysid"] == 251
    assert result.gcs_failsafe == "FS_GCS_ENABLE=1"
    assert obs["mode_in_outage"] == "RTL"  # the vehicle's own failsafe acted on the lost link


def test_a_chosen_sysid_is_kept_and_the_failsafe_cannot_see_it(caplog):
    result, obs = _fly(200)
    assert obs["sysid"] == 200
    assert any("counts only sysid 251" in r.getMessage() for r in caplog.records)
    assert obs["mode_in_outage"] == "GUIDED"  # what a real ArduCopter does: holds, no failsafe
