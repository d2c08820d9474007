"""The flight frame is anchored at the take-off point, not at the autopilot's local origin.

A real autopilot's LOCAL_POSITION_NED is relative to its EKF origin (ArduPilot: the first GPS fix, never moved;
PX4: z drifts with the baro), so a vehicle carried after power-on sits metres from (0, 0, 0) on the ground. The
mock's `local_offset_ned_m` reproduces that at its MAVLink boundary; the flight must still take off where it
stands, fly the track from there at the asked height, keep the fence around that point and never command a
jump back to the local origin.
"""

from __future__ import annotations

import asyncio
import math

import pytest

from gcs.flight.build import SharedControlSpec, build_flight
from gcs.flight.flight import Flight, FlightConfig
from gcs.flight.metrics import FlightResult
from tests.support.harness import run_debug
from tests.support.mock import fly_on_mock, mock_link

OFFSET = (40.0, -25.0, 0.8)  # 40 m north, 25 m west of the EKF origin, ground 0.8 m below it


def _fly(autopilot: str, control: str) -> tuple[FlightResult, Flight, list[tuple[float, float, float]]]:
    truth: list[tuple[float, float, float]] = []

    async def sample(flight, vehicle):
        while True:
            if flight.feed.phase.latest() == "track":
                truth.append(tuple(vehicle.sim.state().pos_ned_m))
            await asyncio.sleep(0.2)

    result, flight, _ = run_debug(
        lambda: fly_on_mock(
            dict(track="line", altitude_m=5.0, speed_m_s=4.0, control=control, track_dims={"length_m": 60.0}),
            autopilot,
            seed=3,
            control=None if control == "autopilot" else SharedControlSpec(control),
            during=sample,
            local_offset_ned_m=OFFSET,
        )
    )
    return result, flight, truth


@pytest.mark.parametrize("autopilot,control", [("px4", "autopilot"), ("ardupilot", "auto")])
def test_track_fence_and_altitude_are_relative_to_the_take_off_point(autopilot, control):
    result, flight, truth = _fly(autopilot, control)
    assert result.completed, result.exit_reason
    origin = flight.session.origin_ned_m
    assert origin == pytest.approx(OFFSET, abs=0.3)  # where the vehicle stood, in its local frame
    assert len(truth) > 50
    # ground truth (sim frame, take-off point at 0,0): the 60 m line north at 5 m, never towards the EKF origin
    assert max(abs(e) for _, e, _ in truth) < 1.5
    assert min(n for n, _, _ in truth) > -1.5
    assert max(n for n, _, _ in truth) > 55.0
    alts = [-d for _, _, d in truth[len(truth) // 4 :]]
    assert sum(alts) / len(alts) == pytest.approx(5.0, abs=0.5)
    assert result.rms_cross_track_m < 1.0
    # the envelope saw a vehicle inside its fence and never a far position to pull in
    assert flight.envelope.fence_clamps == 0
    assert flight.envelope.clamps["position_lead"] == 0
    assert math.isfinite(result.rms_altitude_error_m) and result.rms_altitude_error_m < 0.5
    assert flight.session.rate_rerequests == 0  # every stream at its rate: no false alarms


def test_an_autopilot_reboot_mid_flight_ends_the_flight_with_a_clear_reason():
    """time_boot_ms stepping back means the autopilot restarted (in the air: it lost its state and its
    setpoints): the flight must end, saying so, not keep streaming a track into a fresh autopilot."""

    async def main():
        async with mock_link("px4", seed=1) as (gcs_end, first):

            async def reboot(feed):
                while not (flight.phase == "track" and flight.metrics.duration_s >= 6.0):
                    await asyncio.sleep(0.05)
                await first.stop()
                # the same autopilot, booted again, on the same link: stopped when the flight ends its tasks
                async with mock_link("px4", seed=2, vehicle_end=gcs_end.peer, boot_to_armable_s=0.2):
                    await asyncio.Event().wait()

            flight = build_flight(FlightConfig(connect=gcs_end, track="line", speed_m_s=3.0), tasks=[reboot])
            return await flight.run(), flight

    result, flight = run_debug(main)
    assert not result.completed
    assert "rebooted" in result.exit_reason
    assert flight.session.reboots == 1
