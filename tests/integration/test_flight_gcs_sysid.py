"""ArduCopter's GCS failsafe counts only heartbeats from SYSID_MYGCS: the flight reads it and takes it as its own
sysid (unless the user chose one), so a lost link really triggers the vehicle's failsafe."""

from __future__ import annotations

import asyncio

from gcs.flight.metrics import FlightResult
from tests.support.harness import run_debug
from tests.support.mock import fly_on_mock


def _fly(sysid: int | None) -> tuple[FlightResult, dict]:
    obs: dict = {}

    async def during(flight, vehicle):
        while not (flight.phase == "track" and flight.metrics.duration_s >= 5.0):
            await asyncio.sleep(0.05)
        obs["sysid"] = flight.link.sysid
        vehicle.outage(8.0)  # both directions silent for 8 s
        await asyncio.sleep(7.5)
        obs["mode_in_outage"] = vehicle.autopilot.mode_name

    kw = {} if sysid is None else {"sysid": sysid}
    result, _, _ = run_debug(
        lambda: fly_on_mock(
            dict(track="line", speed_m_s=3.0, link_policy="abort", **kw),
            "ardupilot",
            seed=2,
            during=during,
            params={"FS_GCS_ENABLE": 1, "SYSID_MYGCS": 251},  # RTL when the ground station goes quiet
        )
    )
    return result, obs


def test_default_sysid_becomes_sysid_mygcs_and_the_vehicles_failsafe_fires():
    result, obs = _fly(None)
    assert obs["sysid"] == 251
    assert result.gcs_failsafe == "FS_GCS_ENABLE=1"
    assert obs["mode_in_outage"] == "RTL"  # the vehicle's own failsafe acted on the lost link


def test_a_chosen_sysid_is_kept_and_the_failsafe_cannot_see_it(caplog):
    _, obs = _fly(200)
    assert obs["sysid"] == 200
    assert any("counts only sysid 251" in r.getMessage() for r in caplog.records)
    assert obs["mode_in_outage"] == "GUIDED"  # what a real ArduCopter does: holds, no failsafe
