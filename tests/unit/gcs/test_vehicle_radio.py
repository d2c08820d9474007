"""The ground station's side of the radio (gcs.vehicle.radio): the flow-control law and whose reports count."""

from __future__ import annotations

import asyncio
import math

import pytest
from pymavlink.dialects.v20 import ardupilotmega as M

from gcs.core import clock
from gcs.vehicle.radio import MAX_SLOWDOWN_S, STALE_S, RadioWatch, TxbufThrottle, adapted_hz


def test_the_law_is_arducopters_slow_down_fast_recover_slowly():
    t = TxbufThrottle()
    assert [t.update(10) for _ in range(3)] == pytest.approx([0.06, 0.12, 0.18])  # < 20 %: +60 ms
    assert t.update(40) == pytest.approx(0.20)  # < 50 %: +20 ms
    assert t.update(70) == pytest.approx(0.20)  # 50..90 %: hold
    assert t.update(93) == pytest.approx(0.18)  # > 90 %: -20 ms
    assert t.update(99) == pytest.approx(0.16)  # > 95 % but not above 200 ms: -20 ms
    for _ in range(100):
        t.update(0)
    assert t.slowdown_s == pytest.approx(MAX_SLOWDOWN_S)  # capped
    for _ in range(200):
        t.update(100)
    assert t.slowdown_s == 0.0  # and all the way back, never below 0


def test_adapted_rate_never_goes_below_its_floor():
    assert adapted_hz(20.0, 0.0, 3.0) == 20.0  # no slowdown: the rate as asked, to the bit
    assert adapted_hz(20.0, 0.05, 3.0) == pytest.approx(10.0)  # 50 ms + 50 ms
    assert adapted_hz(20.0, 2.0, 3.0) == 3.0  # the floor
    assert adapted_hz(2.0, 2.0, 3.0) == 2.0  # a rate under the floor stays what it was


def _status(txbuf: int, src: tuple[int, int] = (51, 68)) -> M.MAVLink_message:
    mav = M.MAVLink(None, srcSystem=src[0], srcComponent=src[1])
    buf = M.MAVLink_radio_status_message(150, 140, txbuf, 20, 21, 3, 9).pack(mav)
    parser = M.MAVLink(None)
    return parser.parse_char(buf)


def test_only_our_radio_counts_and_a_silent_radio_stops_the_slowdown():
    async def main():
        w = RadioWatch(True, own_sysid=lambda: 255, vehicle=lambda: (1, 1))
        assert not w.on_message(_status(10, src=(1, 1)))  # the vehicle's own report is about its side
        assert not w.on_message(_status(10, src=(255, 190)))  # an echo of our own sysid
        assert w.report.reports == 0 and w.slowdown_s == 0.0
        assert w.on_message(_status(10)) and w.on_message(_status(30))
        st = w.latest
        assert (st.rssi, st.remrssi, st.txbuf_pct, st.rxerrors, st.fixed) == (150, 140, 30, 3, 9)
        assert st.rssi_dbm == pytest.approx(150 / 1.9 - 127) and w.slowdown_s == pytest.approx(0.08)
        assert w.report.txbuf_min_pct == 10 and w.report.slowdown_max_s == pytest.approx(0.08)
        await asyncio.sleep(STALE_S + 0.1)
        assert w.slowdown_s == 0.0  # no report for 5 s: nothing to go by
        off = RadioWatch(False)
        off.on_message(_status(0))
        assert off.slowdown_s == 0.0 and off.report.full_reports == 1  # reported, never acted on

    clock.run(main(), math.inf)
