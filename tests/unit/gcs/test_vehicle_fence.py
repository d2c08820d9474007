"""gcs.vehicle.geodesy (local north/east <-> lat/lon) and gcs.vehicle.fence (the fence's mission items)."""

from __future__ import annotations

import math

import pytest

from gcs.flight.autopilot_fence import fence_for
from gcs.flight.safety import SafetyConfig
from gcs.vehicle.fence import (
    CIRCLE_INCLUSION,
    POLYGON_VERTEX_INCLUSION,
    FenceItem,
    GeoFence,
    box_around,
    circle_around,
    describe,
    from_items,
    same_items,
)
from gcs.vehicle.geodesy import EARTH_RADIUS_M, north_east_of, offset_lat_lon
from sitl_mock.autopilot.geodesy import LocalFrame

PLACES = [(47.397742, 8.545594), (-35.363261, 149.165230), (0.0, 179.9999), (69.5, -20.0)]


@pytest.mark.parametrize(("lat", "lon"), PLACES)
def test_offsets_round_trip_and_agree_with_the_mocks_projection(lat, lon):
    frame = LocalFrame(lat, lon, 0.0)  # the mock's own copy (PX4's map projection), written independently
    for n, e in [(0.0, 0.0), (100.0, 0.0), (0.0, -250.0), (310.0, 210.0), (-1234.5, 987.6)]:
        la, lo = offset_lat_lon(lat, lon, n, e)
        assert north_east_of(lat, lon, la, lo) == pytest.approx((n, e), abs=1e-6)
        mn, me, _ = frame.to_local(la * 1e7, lo * 1e7, 0.0)
        assert (mn, me) == pytest.approx((n, e), abs=2e-3)
    # one degree of latitude is R * pi / 180 metres north
    la, lo = offset_lat_lon(lat, lon, EARTH_RADIUS_M * math.pi / 180, 0.0)
    assert (la, lo) == pytest.approx((lat + 1.0, lon), abs=1e-9)


def test_circle_and_box_items():
    c = circle_around(47.0, 8.0, 0.0, 0.0, 55.5, 40.0)
    assert c.items() == [FenceItem(CIRCLE_INCLUSION, 55.5, 470000000, 80000000)]
    assert c.kind == "circle" and describe(c).startswith(
        "circle inclusion: centre 47.0000000, 8.0000000, radius 55.5 m"
    )
    b = box_around(47.0, 8.0, (-10.0, 20.0), (-5.0, 15.0), None)
    items = b.items()
    assert [i.command for i in items] == [POLYGON_VERTEX_INCLUSION] * 4 and {i.param1 for i in items} == {4.0}
    corners = [north_east_of(47.0, 8.0, i.x * 1e-7, i.y * 1e-7) for i in items]
    for got, want in zip(corners, [(-10, -5), (20, -5), (20, 15), (-10, 15)], strict=True):
        assert got == pytest.approx(want, abs=0.01)  # 1e-7 deg is at most 1.1 cm
    assert from_items(items) is not None and from_items(items).kind == "polygon"  # type: ignore[union-attr]
    assert from_items([]) is None
    with pytest.raises(ValueError, match="does not write"):
        from_items([FenceItem(5004, 10.0, 1, 1)])


def test_same_items_is_exact_on_integers_and_float32_on_params():
    a = circle_around(47.0, 8.0, 0.0, 0.0, 0.1, None).items()
    f32 = [FenceItem(CIRCLE_INCLUSION, 0.10000000149011612, a[0].x, a[0].y)]  # 0.1 as float32 comes back so
    assert same_items(a, f32)
    assert not same_items(a, [FenceItem(CIRCLE_INCLUSION, 0.1, a[0].x + 1, a[0].y)])
    assert not same_items(a, [FenceItem(CIRCLE_INCLUSION, 0.2, a[0].x, a[0].y)])
    assert not same_items(a, a + a)


def test_fence_for_enlarges_the_envelope_around_the_take_off_point():
    cyl = fence_for(
        SafetyConfig(fence_radius_m=100.0, max_alt_m=20.0, autopilot_fence_margin_m=5.0), 47.0, 8.0, (3.0, 4.0)
    )
    assert cyl is not None and cyl.radius_m == 105.0 and cyl.max_alt_m == 25.0
    assert cyl.center_lat_lon_deg is not None
    assert north_east_of(47.0, 8.0, *cyl.center_lat_lon_deg) == pytest.approx((3.0, 4.0), abs=1e-6)
    box = fence_for(SafetyConfig(fence="box", fence_north_m=(-10.0, 50.0), fence_east_m=(0.0, 30.0)), 47.0, 8.0)
    assert box is not None
    ne = [north_east_of(47.0, 8.0, *v) for v in box.vertices_lat_lon_deg]
    assert ne[0] == pytest.approx((-20.0, -10.0), abs=1e-6) and ne[2] == pytest.approx((60.0, 40.0), abs=1e-6)
    assert fence_for(SafetyConfig(fence="none"), 47.0, 8.0) is None
    with pytest.raises(ValueError, match="autopilot_fence_action"):
        SafetyConfig(autopilot_fence_action="explode")
    with pytest.raises(ValueError, match="one circle or one polygon"):
        GeoFence()
