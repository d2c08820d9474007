"""sitl_mock.autopilot.geofence: the uploaded fence's geometry, validation and each firmware's breach rule."""

from __future__ import annotations

from sitl_mock.autopilot import geofence as g
from sitl_mock.autopilot.geofence import Circle, FenceItem, Polygon, UploadedFence


def _item(command: int, p1: float, n: float, e: float) -> FenceItem:
    return FenceItem(5, command, p1, 0.0, 0.0, 0.0, round(n), round(e), 0.0)


def _local(x: int, y: int) -> tuple[float, float]:  # the tests' "lat/lon" are metres already
    return float(x), float(y)


def test_px4_needs_any_inclusion_area_ardupilot_every_one_and_exclusions_always_count():
    fence = UploadedFence((Circle(0.0, 0.0, 10.0, True), Circle(30.0, 0.0, 10.0, True), Circle(30.0, 0.0, 2.0, False)))
    assert fence.breached(5.0, 0.0, any_inclusion=True) is None  # inside the first circle: enough for PX4
    assert fence.breached(5.0, 0.0, any_inclusion=False) == "circle"  # ArduPilot: not inside the second
    assert fence.breached(15.0, 0.0, any_inclusion=True) == "circle"  # between them: outside both
    assert fence.breached(30.5, 0.0, any_inclusion=True) == "circle"  # in the exclusion circle
    assert UploadedFence().breached(1e6, 1e6, any_inclusion=False) is None


def test_polygon_inside_outside():
    square = Polygon(((0.0, 0.0), (10.0, 0.0), (10.0, 10.0), (0.0, 10.0)), True)
    assert square.inside(5.0, 5.0) and not square.inside(10.5, 5.0) and not square.inside(5.0, -0.1)
    concave = Polygon(((0.0, 0.0), (10.0, 0.0), (10.0, 10.0), (5.0, 5.0), (0.0, 10.0)), True)
    assert concave.inside(2.0, 2.0) and concave.inside(8.0, 5.0) and not concave.inside(5.0, 8.0)  # the notch


def test_build_validates_like_a_mission_ack():
    square = [_item(g.POLYGON_INCLUSION, 4, n, e) for n, e in ((0, 0), (10, 0), (10, 10), (0, 10))]
    result, fence = g.build([*square, _item(g.CIRCLE_EXCLUSION, 2.0, 5, 5)], _local)
    assert result == g.ACCEPTED and fence is not None and len(fence.areas) == 2
    assert (
        fence.breached(5.0, 5.0, any_inclusion=True) == "circle"
        and fence.breached(1.0, 1.0, any_inclusion=True) is None
    )
    assert g.build(square[:3], _local)[0] == g.INVALID_PARAM1  # 3 of the 4 vertices announced
    assert g.build([_item(g.CIRCLE_INCLUSION, 0.0, 0, 0)], _local)[0] == g.INVALID_PARAM1
    assert g.build([_item(16, 0.0, 0, 0)], _local) == (g.UNSUPPORTED, None)  # a waypoint is no fence item
    assert g.build([], _local) == (g.ACCEPTED, UploadedFence())
