"""One MAVLink 2 link: pymavlink's generated codec driven by one of our transports, plus the GCS heartbeat and tlog.

Owns: framing/parsing (only through `pymavlink.dialects.v20.ardupilotmega`), our system/component ids, the 1 Hz
GCS HEARTBEAT (type GCS, autopilot INVALID), per-sender packet-loss estimates from sequence numbers (a late or
duplicate copy is counted and logged but not handed on), and the
`.tlog` of both directions (8-byte big-endian µs timestamp + raw frame, the MAVProxy/QGC format).
Must not: interpret messages (that is `gcs.vehicle.session`), block the loop, or read any clock but the loop's.

Ids: default sysid 245 / compid 190, MAVSDK's GCS ids, so a QGroundControl (255/190) on the same vehicle is not
confused with us. ArduCopter's GCS failsafe only counts traffic from SYSID_MYGCS (default 255): pass
`sysid=255` if this GCS must keep that failsafe timer alive.
"""

from __future__ import annotations

import asyncio
import contextlib
import logging
import struct
import time
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from pymavlink.dialects.v20 import ardupilotmega as mavlink

from gcs.link.signing import SigningConfig, SigningStats, TimestampStore, apply, now_timestamp, stats_of
from gcs.link.transport import Transport, make_transport

log = logging.getLogger(__name__)

DEFAULT_SYSID = 245
DEFAULT_COMPID = 190
HEARTBEAT_PERIOD_S = 1.0
TLOG_FLUSH_PERIOD_S = 0.5

Handler = Callable[[Any], None]


LONG_GAP_S = 0.5  # silence after which lost frames are estimated from the sender's rate, not seq alone
_RATE_ALPHA = 0.05  # EWMA weight of one inter-arrival time in the rate estimate
_RATE_MIN_SAMPLES = 10


@dataclass(slots=True)
class SenderStats:
    """Sequence-number bookkeeping for one (sysid, compid) sender.

    A short gap counts `(seq - last - 1) mod 256` frames lost. After a silence of more than LONG_GAP_S (an
    outage: 256 or more frames may be gone, which seq alone cannot tell) the count is the one congruent to
    the seq gap mod 256 that is nearest to what the sender's observed rate (corrected for loss) would have
    sent meanwhile. A frame behind the newest (duplicate via a redundant link, reordered) counts in
    `duplicates`, neither received nor lost; three such frames in a row in order are a sender restart.
    `update` says whether the frame is new (False: a late or duplicate copy, which the link does not hand on).
    """

    received: int = 0
    lost: int = 0
    duplicates: int = 0
    last_seq: int | None = None
    last_rx_s: float | None = None
    _mean_dt_s: float | None = None
    _dt_samples: int = 0
    _behind_seq: int | None = None
    _behind_run: int = 0

    @property
    def loss(self) -> float:
        total = self.received + self.lost
        return self.lost / total if total else 0.0

    @property
    def rate_hz(self) -> float:
        """Frames per second received from this sender (0 until enough frames were seen)."""
        if self._dt_samples < _RATE_MIN_SAMPLES or not self._mean_dt_s:
            return 0.0
        return 1.0 / self._mean_dt_s

    def update(self, seq: int, now_s: float | None = None) -> bool:
        if self.last_seq is None:
            self._accept(seq, now_s, None)
            return True
        gap = (seq - self.last_seq - 1) % 256
        dt = now_s - self.last_rx_s if now_s is not None and self.last_rx_s is not None else 0.0
        if dt > LONG_GAP_S and self.rate_hz > 0:
            sent_between = self.rate_hz / max(0.1, 1.0 - self.loss) * dt - 1.0
            k = max(0, round((sent_between - gap) / 256))
            if gap < 128 or k > 0 or sent_between >= 64:
                self.lost += gap + 256 * k
                self._accept(seq, now_s, None)
                return True
        elif gap < 128:
            self.lost += gap
            self._accept(seq, now_s, dt if dt <= LONG_GAP_S else None)
            return True
        return self._behind(seq, now_s)

    def _accept(self, seq: int, now_s: float | None, dt: float | None) -> None:
        self.last_seq = seq
        self.received += 1
        self._behind_seq, self._behind_run = None, 0
        if now_s is not None:
            if dt is not None and self.last_rx_s is not None:
                self._mean_dt_s = (
                    dt if self._mean_dt_s is None else self._mean_dt_s + _RATE_ALPHA * (dt - self._mean_dt_s)
                )
                self._dt_samples += 1
            self.last_rx_s = now_s

    def _behind(self, seq: int, now_s: float | None) -> bool:
        """A frame at or behind the newest: a duplicate or late copy, unless the sender restarted its seq."""
        run_on = self._behind_seq is not None and seq == (self._behind_seq + 1) % 256
        self._behind_run = self._behind_run + 1 if run_on else 1
        self._behind_seq = seq
        if self._behind_run < 3:
            self.duplicates += 1
            return False
        self.duplicates -= 2  # the two before were the restart's first frames, not copies
        self.received += 2
        self._accept(seq, now_s, None)
        return True


class TlogWriter:
    """Append-only .tlog: each frame prefixed by its µs timestamp (big-endian uint64)."""

    def __init__(self, path: str | Path) -> None:
        self.path = Path(path)
        self.path.parent.mkdir(parents=True, exist_ok=True)
        self._file = open(self.path, "wb")  # noqa: SIM115 - closed in close()
        # Timestamps are wall time at open + session time since then, so a tlog of a 20x flight has 1x stamps
        # relative to each other in session seconds. Wall time is read once, for the log only.
        self._epoch_us = int(time.time() * 1e6)
        self._t0: float | None = None
        self.frames = 0
        self.failed: str | None = None  # why writing stopped (a full disk): one warning, the flight goes on

    def write(self, frame: bytes, now_s: float) -> None:
        if self._file.closed:
            return
        if self._t0 is None:
            self._t0 = now_s
        stamp = self._epoch_us + int((now_s - self._t0) * 1e6)
        try:
            self._file.write(struct.pack(">Q", stamp) + frame)
        except OSError as exc:
            self._fail(exc)
            return
        self.frames += 1

    def flush(self) -> None:
        """Every TLOG_FLUSH_PERIOD_S of session time (the link's run task): a killed process loses at most that."""
        if not self._file.closed:
            try:
                self._file.flush()
            except OSError as exc:
                self._fail(exc)

    def close(self) -> None:
        if not self._file.closed:
            with contextlib.suppress(OSError):
                self._file.flush()
            with contextlib.suppress(OSError):
                self._file.close()

    def _fail(self, exc: OSError) -> None:
        """A write failed (ENOSPC, EIO): say so once and stop writing; what is on disk stays readable."""
        self.failed = exc.strerror or str(exc)
        log.warning("tlog %s: write failed (%s): the tlog ends here, the flight goes on", self.path, self.failed)
        with contextlib.suppress(OSError):
            self._file.close()


class _Writer:
    """File-like sink pymavlink writes packed frames into: one frame per call."""

    def __init__(self, link: MavlinkLink) -> None:
        self.link = link

    def write(self, buf: bytes) -> None:
        self.link._on_outgoing(bytes(buf))


class MavlinkLink:
    """A transport + pymavlink codec. Call `await open()`, run `run()` as a long-lived task, `send(msg)`."""

    def __init__(
        self,
        target: Any,
        sysid: int = DEFAULT_SYSID,
        compid: int = DEFAULT_COMPID,
        tlog: str | Path | None = None,
        heartbeat_period_s: float = HEARTBEAT_PERIOD_S,
        signing: SigningConfig | None = None,
    ) -> None:
        if not 1 <= sysid <= 255 or not 1 <= compid <= 255:
            raise ValueError(f"sysid/compid must be 1..255, got {sysid}/{compid}")
        self.transport: Transport = target if _is_transport(target) else make_transport(target)
        self.sysid = sysid
        self.compid = compid
        self.heartbeat_period_s = heartbeat_period_s
        self.mav = mavlink.MAVLink(_Writer(self), srcSystem=sysid, srcComponent=compid)
        self.mav.robust_parsing = True
        self.tlog = TlogWriter(tlog) if tlog else None
        self.signing = signing
        self._timestamps = None
        if signing is not None:  # every frame signed from the first; the vehicle's checked (gcs.link.signing)
            self._timestamps = TimestampStore.beside(signing.key_path) if signing.key_path else None
            apply(self.mav, signing, self._timestamps.start() if self._timestamps else now_timestamp())
        self._handlers: list[Handler] = []
        self.senders: dict[tuple[int, int], SenderStats] = {}
        self.packets_received = 0
        self.packets_sent = 0
        self.packets_forwarded = 0  # frames of other programs sent on (`forward`)
        self.bad_frames = 0
        self.late_frames = 0  # late or duplicate copies (seq behind the newest), recorded in the tlog, not handed on
        self.last_rx_s: float | None = None
        self.send_enabled = True
        self._loop: asyncio.AbstractEventLoop | None = None

    # -- lifecycle ----------------------------------------------------------------------------------------------
    async def open(self) -> None:
        self._loop = asyncio.get_running_loop()
        self.transport.set_receiver(self._on_bytes)
        await self.transport.open()

    async def run(self) -> None:
        """Long-lived: GCS heartbeat at 1 Hz and tlog flushing. Cancel to stop."""
        loop = asyncio.get_running_loop()
        next_hb = loop.time()
        next_flush = loop.time() + TLOG_FLUSH_PERIOD_S
        while True:
            now = loop.time()
            if now >= next_hb:
                self.send_heartbeat()
                if self._timestamps is not None:  # with the heartbeat, once a second: a crash loses nothing
                    self._timestamps.save(self.mav.signing.timestamp)
                next_hb += self.heartbeat_period_s
                if next_hb < now:
                    next_hb = now + self.heartbeat_period_s
            if self.tlog is not None and now >= next_flush:
                self.tlog.flush()
                next_flush = now + TLOG_FLUSH_PERIOD_S
            wake = min(next_hb, next_flush) if self.tlog is not None else next_hb
            await asyncio.sleep(max(0.0, wake - loop.time()))

    def close(self) -> None:
        self.transport.close()
        if self.tlog is not None:
            self.tlog.close()
        if self._timestamps is not None:
            self._timestamps.save(self.mav.signing.timestamp)

    def signing_stats(self) -> SigningStats | None:
        """What signing did on this link (None without a key)."""
        return None if self.signing is None else stats_of(self.mav, self.packets_sent)

    # -- receive ------------------------------------------------------------------------------------------------
    def add_handler(self, handler: Handler) -> None:
        self._handlers.append(handler)

    def remove_handler(self, handler: Handler) -> None:
        with contextlib.suppress(ValueError):
            self._handlers.remove(handler)

    def _on_bytes(self, data: bytes) -> None:
        try:
            msgs = self.mav.parse_buffer(data)
        except mavlink.MAVError as exc:  # robust parsing makes this rare; never let it kill the receiver
            self.bad_frames += 1
            log.debug("mavlink parse error: %s", exc)
            return
        if not msgs:
            return
        now = self._now()
        for msg in msgs:
            if msg.get_type() == "BAD_DATA":
                self.bad_frames += 1
                continue
            self.packets_received += 1
            self.last_rx_s = now
            if self.tlog is not None:
                self.tlog.write(msg.get_msgbuf(), now)
            key = (msg.get_srcSystem(), msg.get_srcComponent())
            stats = self.senders.get(key)
            if stats is None:
                stats = self.senders[key] = SenderStats()
            if not stats.update(msg.get_seq(), now):
                # a late or duplicate copy (reordered, or via a second path): handing it on would replay old
                # state, e.g. a HEARTBEAT from before a mode change read as the vehicle leaving that mode
                self.late_frames += 1
                continue
            for handler in list(self._handlers):
                try:
                    handler(msg)
                except Exception:  # a buggy reader must not take the link down
                    log.exception("handler %r failed on %s", handler, msg.get_type())

    def set_sysid(self, sysid: int) -> None:
        """Our MAVLink system id from now on (frames we send, and the target our ACKs are addressed to)."""
        if not 1 <= int(sysid) <= 255:
            raise ValueError(f"sysid must be 1..255, got {sysid!r}")
        self.sysid = int(sysid)
        self.mav.srcSystem = int(sysid)

    def pin_sender(self) -> None:
        """From a handler: the peer that sent the message being handled is the vehicle; on transports with
        several peers (udpin) replies go only there from now on."""
        pin = getattr(self.transport, "pin_current_source", None)
        if pin is not None:
            pin()

    def loss_of(self, sysid: int, compid: int) -> float:
        stats = self.senders.get((sysid, compid))
        return stats.loss if stats else 0.0

    # -- send ---------------------------------------------------------------------------------------------------
    def send(self, msg: Any) -> None:
        """Frame and send a pymavlink message (sequence numbers, CRC and signing are pymavlink's job)."""
        if not self.send_enabled:
            return
        self.mav.send(msg)

    def forward(self, frame: bytes) -> None:
        """Send a frame another program made (`gcs.link.share`: a `--out` client's), as it is: not re-framed,
        re-numbered or signed; in the tlog like our own."""
        if not self.send_enabled:
            return
        self.packets_forwarded += 1
        if self.tlog is not None:
            self.tlog.write(frame, self._now())
        self.transport.send(frame)

    def _on_outgoing(self, frame: bytes) -> None:
        self.packets_sent += 1
        if self.tlog is not None:
            self.tlog.write(frame, self._now())
        self.transport.send(frame)

    def send_heartbeat(self) -> None:
        self.mav.send(
            self.mav.heartbeat_encode(
                mavlink.MAV_TYPE_GCS, mavlink.MAV_AUTOPILOT_INVALID, 0, 0, mavlink.MAV_STATE_ACTIVE
            )
        )

    def _now(self) -> float:
        loop = self._loop or asyncio.get_running_loop()
        return loop.time()


def _is_transport(obj: Any) -> bool:
    return all(hasattr(obj, a) for a in ("open", "send", "set_receiver", "close", "description"))
