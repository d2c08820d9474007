"""The telemetry radio as the ground station sees it: RADIO_STATUS, and how fast the radio lets us talk.

Owns: reading RADIO_STATUS (and SiK's older RADIO) from whoever sends it — a SiK radio injects its own with sysid 51
('3') / compid 68 ('D') — into `RadioStatus` on a Topic (never counted as the vehicle: `gcs.vehicle.watch` only
accepts the vehicle's own sysid/compid, and the vehicle's own RADIO_STATUS, about its side, is ignored here),
the link-quality counts a flight summarises (`RadioReport`), and the flow-control law on the radio's buffer
(`TxbufThrottle`): ArduPilot's GCS_MAVLink `handle_radio_status` for its own side [notes §9] — every report with
txbuf < 20 % adds 60 ms to the slowdown, < 50 % adds 20 ms, > 95 % takes 40 ms off (above 200 ms), > 90 % takes
20 ms off, capped at 2 s; a report older than `STALE_S` ends it. The slowdown is added to each periodic
interval the ground station keeps (setpoints: `gcs.flight.streamer`; the telemetry it asks for:
`gcs.vehicle.streams`), each with its floor (`adapted_hz`).
Must not: send anything, decide policy, block, or read a clock but the loop's.
"""

from __future__ import annotations

import logging
import math
from collections.abc import Callable
from dataclasses import dataclass
from typing import Any

from gcs.core.clock import now
from gcs.core.topic import Topic

log = logging.getLogger(__name__)

SIK_SYSID, SIK_COMPID = 51, 68
STALE_S = 5.0  # ArduPilot drops a radio's flow control after this long without a report
MAX_SLOWDOWN_S = 2.0
FULL_PCT = 5  # less free than this: the radio's serial buffer is full (less than a frame or two left in 2 kB)
_RADIO_TYPES = ("RADIO_STATUS", "RADIO")


@dataclass(frozen=True, slots=True)
class RadioStatus:
    """One report of the local radio. RSSI and noise in SiK units (dBm ~ value / 1.9 - 127; 255 unknown),
    `txbuf_pct` the free space of its serial buffer, `rxerrors`/`fixed` its packet counters (16-bit, wrapping)."""

    t_s: float  # session clock
    sysid: int
    compid: int
    rssi: int
    remrssi: int
    noise: int
    remnoise: int
    txbuf_pct: int
    rxerrors: int
    fixed: int
    slowdown_s: float = 0.0  # the flow control's slowdown after this report (0 with adaptation off)

    @property
    def rssi_dbm(self) -> float | None:
        return sik_dbm(self.rssi)

    @property
    def remrssi_dbm(self) -> float | None:
        return sik_dbm(self.remrssi)


def sik_dbm(value: int) -> float | None:
    """SiK's RSSI units in dBm (None for 255, unknown)."""
    return None if value >= 255 else value / 1.9 - 127.0


class TxbufThrottle:
    """ArduPilot's stream slowdown on the radio's txbuf (see the module docstring); pure but for its state."""

    def __init__(self) -> None:
        self.slowdown_s = 0.0

    def update(self, txbuf_pct: int) -> float:
        s = self.slowdown_s
        if txbuf_pct < 20 and s < MAX_SLOWDOWN_S:
            s += 0.060
        elif txbuf_pct < 50 and s < MAX_SLOWDOWN_S:
            s += 0.020
        elif txbuf_pct > 95 and s > 0.200:
            s -= 0.040
        elif txbuf_pct > 90 and s > 0.0:
            s -= 0.020
        self.slowdown_s = min(MAX_SLOWDOWN_S, max(0.0, round(s, 6)))
        return self.slowdown_s

    def reset(self) -> None:
        self.slowdown_s = 0.0


def adapted_hz(rate_hz: float, slowdown_s: float, floor_hz: float) -> float:
    """A periodic stream asked for at `rate_hz` with the slowdown added to its interval, never below `floor_hz`
    (nor above `rate_hz`)."""
    if slowdown_s <= 0.0:
        return rate_hz
    return max(min(floor_hz, rate_hz), 1.0 / (1.0 / rate_hz + slowdown_s))


@dataclass(slots=True)
class RadioReport:
    """The link quality over a session: the summary's `radio` block (with the streamer's figures added)."""

    reports: int = 0
    rssi_min: int | None = None
    remrssi_min: int | None = None
    txbuf_min_pct: int | None = None
    rxerrors: int = 0  # the radio's counters as last reported
    fixed: int = 0
    slowdown_max_s: float = 0.0
    full_reports: int = 0  # reports with under FULL_PCT free: the buffer was full, the radio dropping bytes

    def add(self, st: RadioStatus) -> None:
        self.reports += 1
        self.full_reports += st.txbuf_pct < FULL_PCT
        if st.rssi < 255:
            self.rssi_min = st.rssi if self.rssi_min is None else min(self.rssi_min, st.rssi)
        if st.remrssi < 255:
            self.remrssi_min = st.remrssi if self.remrssi_min is None else min(self.remrssi_min, st.remrssi)
        self.txbuf_min_pct = st.txbuf_pct if self.txbuf_min_pct is None else min(self.txbuf_min_pct, st.txbuf_pct)
        self.rxerrors, self.fixed = st.rxerrors, st.fixed
        self.slowdown_max_s = max(self.slowdown_max_s, st.slowdown_s)


class RadioWatch:
    """The local radio's reports on one link. `on_message` every message (the session routes them); `slowdown_s`
    is what the streams add to their intervals (0 with `adaptive` off, before any report, or once reports stop)."""

    def __init__(
        self,
        adaptive: bool = True,
        own_sysid: Callable[[], int] | None = None,
        vehicle: Callable[[], tuple[int, int]] | None = None,
    ) -> None:
        self.adaptive = bool(adaptive)
        self.status: Topic[RadioStatus] = Topic("radio_status")
        self.throttle = TxbufThrottle()
        self.report = RadioReport()
        self.latest: RadioStatus | None = None
        self._own_sysid = own_sysid  # our sysid now (it may change: ArduPilot's SYSID_MYGCS)
        # the vehicle's own RADIO_STATUS (PX4 forwards its side's radio) is not about our radio: ignored
        self._vehicle = vehicle

    def on_message(self, msg: Any) -> bool:
        """True when `msg` was a report of our radio (taken)."""
        if msg.get_type() not in _RADIO_TYPES:
            return False
        src = (msg.get_srcSystem(), msg.get_srcComponent())
        if (self._vehicle is not None and src == self._vehicle()) or (
            self._own_sysid is not None and src[0] == self._own_sysid()
        ):
            return False
        legacy = msg.get_type() == "RADIO"  # SiK before RADIO_STATUS: txbuf in bytes, no noise figures
        txbuf = min(100, int(msg.txbuf))
        slowdown = self.throttle.update(txbuf) if self.adaptive else 0.0
        st = RadioStatus(
            now(),
            *src,
            rssi=int(msg.rssi),
            remrssi=int(msg.remrssi),
            noise=255 if legacy else int(msg.noise),
            remnoise=255 if legacy else int(msg.remnoise),
            txbuf_pct=txbuf,
            rxerrors=int(msg.rxerrors),
            fixed=int(msg.fixed),
            slowdown_s=slowdown,
        )
        self.latest = st
        self.report.add(st)
        self.status.publish(st)
        return True

    @property
    def slowdown_s(self) -> float:
        """The slowdown now: 0 without a report for STALE_S (the radio went quiet: nothing to go by)."""
        st = self.latest
        if not self.adaptive or st is None:
            return 0.0
        if now() - st.t_s > STALE_S:
            if self.throttle.slowdown_s:
                log.info("radio: no RADIO_STATUS for %.0f s: rates back to normal", STALE_S)
                self.throttle.reset()
            return 0.0
        return self.throttle.slowdown_s

    def close(self) -> None:
        self.status.close()


def describe(st: RadioStatus) -> str:
    """One line: `RSSI 150/148 (-48/-49 dBm), noise 17/16, txbuf 84%, rxerrors 3, fixed 12`."""

    def dbm(v: float | None) -> str:
        return "?" if v is None or not math.isfinite(v) else f"{v:.0f}"

    return (
        f"RSSI {st.rssi}/{st.remrssi} ({dbm(st.rssi_dbm)}/{dbm(st.remrssi_dbm)} dBm), noise {st.noise}/{st.remnoise}, "
        f"txbuf {st.txbuf_pct}%, rxerrors {st.rxerrors}, fixed {st.fixed}"
    )
