"""`gcs.vehicle.vclock.VehicleClock`: the vehicle's clock rate from synthetic time_boot_ms sequences."""

import numpy as np
import pytest

from gcs.vehicle.vclock import VehicleClock


def _feed(clock, rate, seconds, hz=20.0, start_s=0.0, boot_s=100.0, jitter_s=0.0, loss=0.0, seed=0):
    """Samples sent every 1/hz vehicle seconds, received at session time start_s + vehicle elapsed / rate
    (+ a random delay of up to jitter_s; a fraction `loss` never arrives). Returns the last session time."""
    rng = np.random.default_rng(seed)
    n = round(seconds * rate * hz)  # vehicle samples in `seconds` of session time
    now = start_s
    for i in range(n + 1):
        vehicle_s = i / hz
        now = start_s + vehicle_s / rate + rng.uniform(0, jitter_s)
        if rng.random() < loss:
            continue
        clock.add(round((boot_s + vehicle_s) * 1000), now)
    return now


@pytest.mark.parametrize("rate", [1.0, 0.5, 7.0, 0.2])
def test_rate_is_measured_for_a_vehicle_at_our_pace_half_of_it_or_seven_times_it(rate):
    clock = VehicleClock()
    end = _feed(clock, rate, 12.0)
    assert clock.rate == pytest.approx(rate, rel=1e-3)
    reading = clock.reading()
    assert reading is not None and 9.9 <= reading.span_s <= 10.0  # the window: the newest 10 s
    assert clock.vehicle_time_s(end + 1.0) == pytest.approx(100.0 + 12.0 * rate + rate, rel=1e-4)


def test_no_rate_until_the_window_spans_its_minimum():
    clock = VehicleClock(min_span_s=2.0)
    assert clock.rate is None and clock.vehicle_time_s(5.0) is None
    _feed(clock, 0.5, 1.5)
    assert clock.rate is None  # 1.5 s of session time: not yet
    assert clock.vehicle_time_s(1.5) == pytest.approx(100.75, abs=0.05)  # newest sample + elapsed meanwhile
    _feed(clock, 0.5, 3.0)
    assert clock.rate == pytest.approx(0.5, rel=1e-3)
    assert clock.reading(min_span_s=5.0) is None  # a caller asking for a longer measure waits for it


def test_jitter_and_loss_average_out():
    """Up to 80 ms of random arrival delay on a 20 Hz stream and 30 % loss: the fit still reads the rate
    within 0.5 %."""
    for rate in (1.0, 0.2, 5.0):
        clock = VehicleClock()
        _feed(clock, rate, 12.0, jitter_s=0.08, loss=0.3, seed=3)
        assert clock.rate == pytest.approx(rate, rel=0.005), rate


def test_duplicates_and_reordered_samples_are_ignored():
    clock = VehicleClock()
    _feed(clock, 1.0, 5.0)
    n = clock.samples
    assert clock.add(104_000, 5.1) is False  # older than the newest (105 000 ms)
    assert clock.add(105_000, 5.1) is False  # a duplicate
    assert clock.samples == n
    assert clock.rate == pytest.approx(1.0, rel=1e-3)


def test_a_reboot_starts_the_fit_again():
    """time_boot_ms stepping back more than 5 s is a new boot: the old clock's samples are dropped, and the
    new clock (here twice as fast, after the vehicle was restarted with another speedup) is measured alone."""
    clock = VehicleClock()
    _feed(clock, 1.0, 10.0, boot_s=300.0)
    assert clock.rate == pytest.approx(1.0, rel=1e-3)
    assert clock.add(500, 10.5) is True  # 310 s -> 0.5 s
    assert clock.resets == 1 and clock.samples == 1 and clock.rate is None
    _feed(clock, 2.0, 5.0, start_s=10.5, boot_s=0.5)
    assert clock.rate == pytest.approx(2.0, rel=1e-3)


def test_reset_forgets_and_a_rate_change_shows_within_a_window():
    """A vehicle that falls behind (from 1x to 0.6x our pace) shows as the new rate once the window holds only
    the new pace; `reset` (our own clock changed its rate) forgets at once."""
    clock = VehicleClock()
    end = _feed(clock, 1.0, 10.0)
    _feed(clock, 0.6, 10.5, start_s=end, boot_s=110.0)
    assert clock.rate == pytest.approx(0.6, rel=1e-2)
    clock.reset()
    assert clock.rate is None and clock.samples == 0
    with pytest.raises(ValueError):
        VehicleClock(window_s=1.0, min_span_s=2.0)


def test_a_receiver_backlog_does_not_bend_the_rate():
    """A GCS that was busy for 1.5 s and then drained its socket: those samples arrive late, up to 1.5 s, then
    all at once. Samples are late, never early: the fit follows the least-delayed ones, so the rate stays."""
    clock = VehicleClock()
    rate, hz = 5.0, 20.0
    for i in range(round(10.0 * rate * hz)):
        vehicle_s = i / hz
        sent = vehicle_s / rate
        arrival = 4.5 if 3.0 <= sent < 4.5 else sent  # the backlog, delivered at 4.5 s
        clock.add(round((100.0 + vehicle_s) * 1000), arrival + 0.002)
    assert clock.rate == pytest.approx(rate, rel=1e-3)
    assert clock.vehicle_time_s(10.0) == pytest.approx(100.0 + 10.0 * rate - 0.002 * rate, abs=1e-3)


def test_delay_is_how_late_the_newest_sample_is_against_the_least_delayed():
    """A receiver falling behind: the newest samples queue up. `delay_s` says by how much (the session warns
    when it stays above 0.25 s of wall time); on time it reads ~0."""
    clock = VehicleClock()
    assert clock.delay_s() is None
    _feed(clock, 2.0, 8.0, jitter_s=0.01)
    assert clock.delay_s() == pytest.approx(0.0, abs=0.011)
    for i in range(1, 21):  # the next second of samples, each 30 ms later than the one before
        clock.add(round((116.0 + i * 0.1) * 1000), 8.0 + i * 0.05 + i * 0.03)
    assert clock.delay_s() == pytest.approx(0.6, abs=0.02)
