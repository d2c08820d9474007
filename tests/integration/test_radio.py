"""Flights over the radio emulator (sitl_mock.radio) on virtual time: a SiK pair at 57 600 baud with ECC on.

At air=32 kbps with ECC the air carries ~1800 B/s for both directions together: the default 20 Hz of setpoints
(1300 B/s) and 20 Hz of telemetry do not fit. With the radio-aware streaming on (the default), the setpoints and
the telemetry asked for slow down on the radio's txbuf and its buffer never overflows; with it off the same
flight overflows it. The range sweep flies away from home until the link is gone.
"""

from __future__ import annotations

import math

import pytest

from bci_adapters import registry
from gcs.core import clock
from gcs.flight.build import BciSpec, SharedControlSpec
from gcs.vehicle.session import SessionConfig
from sitl_mock.radio import RadioConfig
from tests.support.mock import fly_on_mock

SLOW_RADIO = RadioConfig(air_kbps=32, ecc=True, baud=57600)
LAP = dict(
    track="runway",
    track_dims=dict(straight_m=20.0, radius_m=10.0),
    speed_m_s=3.0,
    control="shared",
    heartbeat_timeout_s=10,
    ready_timeout_s=60,
)


def _lap(adaptive: bool):
    bci = BciSpec(adapter=lambda ctx: registry.open_adapter("sim:accuracy=0.8,period=1.0,latency=0.3,seed=0", ctx))
    config = dict(LAP, session=SessionConfig(radio_adaptive=adaptive))
    main = fly_on_mock(
        config, "px4", seed=0, control=SharedControlSpec("shared"), bci=bci, radio=SLOW_RADIO, boot_to_armable_s=0.5
    )
    result, flight, vehicle = clock.run(main, math.inf)
    return result, flight, vehicle.radio_stats()


def test_radio_aware_lap_adapts_and_never_overflows_the_radio():
    result, flight, radios = _lap(adaptive=True)
    assert result.completed, result.exit_reason
    r = result.summary()["radio"]
    assert r["adaptive"] and r["reports"] >= 30  # ~1 Hz, from the radio's sysid, never the vehicle's
    assert flight.session.target_system == 1 and (51, 68) in flight.link.senders
    assert r["setpoint_rate_min_hz"] < 10.0 < r["setpoint_rate_mean_hz"] < 20.0  # slowed, and only as needed
    assert r["setpoint_rate_min_hz"] >= r["setpoint_rate_floor_hz"] == 3.0
    assert r["telemetry_rerequests"] > 0  # the telemetry it asks for slowed too
    assert r["overflows"] == 0 and radios["ground"]["overflows"] == 0  # what the radio reported, what it did
    assert r["txbuf_min_pct"] is not None and r["txbuf_min_pct"] > 5


def test_the_same_lap_without_adaptation_overflows_the_radio():
    result, _, radios = _lap(adaptive=False)
    r = result.summary()["radio"]
    assert not r["adaptive"] and r["setpoint_rate_min_hz"] == 20.0
    assert r["setpoint_rate_mean_hz"] == pytest.approx(20.0)
    assert radios["ground"]["overflows"] > 50  # setpoints dropped by the radio, never reaching the vehicle
    assert r["overflows"] > 0 and r["txbuf_min_pct"] == 0  # and the radio said so


def test_range_sweep_rate_falls_before_the_link_is_lost_and_loss_is_handled_as_ever():
    radio = RadioConfig(air_kbps=64, ecc=True, range_m=250.0)
    seen: list[tuple[float, float, int, float, bool]] = []  # (t, distance, rssi, setpoint rate, link ok)

    async def during(flight, vehicle):
        async for st in flight.feed.radio.subscribe(maxsize=1000):
            seen.append(
                (st.t_s, vehicle._distance_m(), st.rssi, flight.streamer.current_rate_hz(), flight.session.link_ok)
            )

    config = dict(
        track="line", track_dims=dict(length_m=400.0), speed_m_s=6.0, heartbeat_timeout_s=10, link_wait_s=20.0
    )
    main = fly_on_mock(config, "px4", seed=0, radio=radio, boot_to_armable_s=0.5, during=during)
    result, _, vehicle = clock.run(main, math.inf)
    r = result.summary()["radio"]
    # link quality reported: the RSSI falls with distance, lost and corrected packets counted
    near = [rssi for _, d, rssi, _, ok in seen if d < 30 and ok]
    far = [rssi for _, d, rssi, _, ok in seen if 180 < d < 250 and ok]
    assert near and far and min(near) > max(far) + 10
    assert r["rxerrors"] > 0 and r["fixed"] > 0
    # the rate fell while the link still held, then the link went (beyond 250 m)
    lost_at = next(t for t, *_, ok in seen if not ok)
    assert any(rate < 20.0 and ok and t < lost_at for t, _, _, rate, ok in seen)
    assert result.link_losses == 1 and not result.completed
    assert result.exit_reason.startswith("link lost"), result.exit_reason
    assert any("failsafe offboard" in text for _, text in vehicle.events)  # PX4's own failsafe took over
