"""The vehicle's clock against ours: the in-process mock with its clock at k x the loop's (`clock_rate`), the way a
1x SITL looks to `brainpilot fly --speedup 5` (k = 0.2) or a 7x one to a GCS at 1x (k = 7), on virtual time."""

import logging

import pytest

from gcs.core import clock
from gcs.vehicle.session import clock_mismatch_text
from tests.support.mock import fly_on_mock, session_on_mock

VIRTUAL = float("inf")


def _listen(rate: float, seconds: float = 15.0):
    async def main():
        async with session_on_mock("px4", seed=1, boot_to_armable_s=0.2, clock_rate=rate) as rig:
            await rig.session.wait_heartbeat(5.0)
            await rig.vehicle.run_for(seconds)
            s = rig.session
            return s.vclock.rate, s.clock_mismatch, s.rate_rerequests

    return clock.run(main(), VIRTUAL)


@pytest.mark.parametrize("rate", [0.2, 0.5, 3.0])
def test_a_vehicle_clock_off_ours_is_one_warning_naming_both_rates_and_not_another_gcs(rate, caplog):
    caplog.set_level(logging.WARNING)
    measured, mismatch, rerequests = _listen(rate)
    assert measured == pytest.approx(rate, rel=0.01)
    warnings = [r.getMessage() for r in caplog.records if r.levelno >= logging.WARNING]
    assert mismatch is not None and warnings.count(mismatch) == 1, warnings
    assert f"runs at {rate:.2f}x brainpilot's" in mismatch and "virtual time" in mismatch
    assert not any("another GCS" in w for w in warnings), warnings  # the clock explains the rates
    assert rerequests == 0


def test_a_vehicle_at_our_pace_gives_no_clock_warning(caplog):
    caplog.set_level(logging.WARNING)
    measured, mismatch, rerequests = _listen(1.0)
    assert measured == pytest.approx(1.0, abs=1e-3)
    assert mismatch is None and rerequests == 0
    assert not [r for r in caplog.records if r.levelno >= logging.WARNING]


def test_the_warning_on_a_scaled_loop_names_the_vehicle_and_our_speedups():
    text = clock_mismatch_text(0.2, 9.8, 5.0)
    assert text == (
        "the vehicle's clock runs at 1.0x real time (measured over 10 s), brainpilot at 5.0x (--speedup 5): "
        "use --speedup 1 or --speedup auto"
    )
    text = clock_mismatch_text(0.61, 9.8, 10.0)
    assert "runs at 6.1x real time" in text and "brainpilot at 10.0x" in text and "--speedup 6 or" in text


def test_a_vehicle_at_half_our_pace_flies_the_track_as_well_as_at_ours():
    """The reference runs on the vehicle's clock (time_boot_ms), so a vehicle that runs slower than the GCS
    slows the reference with it: the same lap in the same vehicle time (twice the session time), the same tracking."""

    async def fly(rate):
        result, flight, _ = await fly_on_mock(
            dict(track="runway", speed_m_s=5.0, laps=1), "px4", seed=1, clock_rate=rate
        )
        return result, flight.session.clock_mismatch

    same, _ = clock.run(fly(1.0), VIRTUAL)
    half, mismatch = clock.run(fly(0.5), VIRTUAL)
    assert same.completed and half.completed, (same.exit_reason, half.exit_reason)
    assert half.rms_cross_track_m == pytest.approx(same.rms_cross_track_m, abs=0.1), (same.summary(), half.summary())
    assert half.max_cross_track_m < same.max_cross_track_m + 0.5
    assert half.duration_s == pytest.approx(same.duration_s, rel=0.02)  # vehicle seconds on the track
    assert mismatch is not None and "0.50x" in mismatch
