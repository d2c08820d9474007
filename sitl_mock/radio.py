"""A SiK-like telemetry radio pair between the mock and its endpoint: `--radio sik:air=64,ecc=on,baud=57600,...`.

Owns: `RadioConfig` and its spec parser (`parse_radio_spec`, one-line UserErrors), the link arithmetic (pure:
`serial_bytes_s`, `air_bytes_s`, `received_dbm`, `packet_error`, `rssi_byte`, `txbuf_percent`) and
`RadioLink`, a `VehicleTransport` that puts two radios and the air between the mock's endpoint (the "air" radio on
the vehicle's UART) and any other transport (the "ground" radio on the GCS's UART: a pty, a serial port, UDP,
the loopback pipe). What it models (docs/radio.md; facts in mavlink-notes §9):
- each UART at `baud` (8N1: baud/10 bytes/s) into and out of each radio;
- each radio's serial receive buffer (`buffer_b`, bytes waiting for air time): a host write that does not fit is
  dropped (`overflows`, `overflow_b`; whole, so the frames that do get through stay whole: the mock and the
  GCS write one frame at a time), as a UART without flow control loses what it has no room for; SiK reports
  its free space as RADIO_STATUS.txbuf (percent);
- half-duplex time division: the two radios take turns of at most `window_s` (SiK's MAX_WINDOW) on one channel
  of `air_kbps`, ~90 % of it payload, half of that with ECC (12/24 Golay); a side with nothing to send passes
  the turn at once; a lost packet costs its air time and a window of silence (the other side waits for its
  timer), so a fading link carries less and the buffers fill;
- range: received power falls as free space (20 dB/decade) from the vehicle's distance to home, anchored so
  that at `range_m` it equals the receiver's sensitivity; packet errors rise as the fade margin shrinks, ECC
  corrects part of them (`fixed`), the rest are `rxerrors`; beyond `range_m` nothing arrives;
- random loss per packet (`loss`), fades (`fade` per second, `fade_s` long) and an extra one-way `latency_s`;
- RADIO_STATUS injected into each host's serial stream as a SiK radio does (sysid 51 = '3', compid 68 = 'D'),
  once per `status_period_s` while it sees HEARTBEATs from its host: rssi/noise its own, remrssi/remnoise the
  other radio's (0 when it has not heard it for `REMOTE_STALE_S`), txbuf, rxerrors, fixed.
Time is the loop's (the mock's sim time: scaled with `--speedup`, virtual in the in-process tests).
Must not: understand the MAVLink it carries beyond spotting HEARTBEATs, block the loop, or read another clock.
"""

from __future__ import annotations

import asyncio
import math
from collections import deque
from collections.abc import Callable
from dataclasses import dataclass, field, fields

import numpy as np
from pymavlink.dialects.v20 import ardupilotmega as M

from gcs.core.errors import UserError
from sitl_mock.transports import VehicleTransport

RADIO_SYSID, RADIO_COMPID = 51, 68  # SiK's RADIO_SOURCE_SYSTEM '3', RADIO_SOURCE_COMPONENT 'D'
AIR_RATES_KBPS = (2, 4, 8, 16, 19, 24, 32, 48, 64, 96, 128, 192, 250)
BAUDS = (1200, 2400, 4800, 9600, 19200, 38400, 57600, 115200, 230400)  # SiK SERIAL_SPEED's one-byte forms
PAYLOAD_SHARE = 0.9  # of the air rate: the rest is preamble, sync, header and CRC
MAX_PACKET_B = 252  # one radio packet (MAVLINK=1 framing packs several frames into one)
PASS_S = 0.002  # a turn with nothing to send: a short sync packet hands over
SENSITIVITY_DBM = -105.0  # where the fade margin is 0 (range_m)
NOISE_DBM = -118.0  # the noise floor both radios measure
REMOTE_STALE_S = 2.0  # remrssi/remnoise are 0 once the other radio has not been heard this long


@dataclass(frozen=True, slots=True)
class RadioConfig:
    """One SiK pair; every figure per direction unless said. `range_m` inf: no range limit."""

    air_kbps: int = 64
    ecc: bool = False
    baud: int = 57600
    buffer_b: int = 2048
    window_s: float = 0.131
    latency_s: float = 0.0
    loss: float = 0.0
    fade: float = 0.0  # fades starting per second
    fade_s: float = 0.5
    range_m: float = math.inf
    netid: int = 25
    status_period_s: float = 1.0

    def __post_init__(self) -> None:
        if self.air_kbps not in AIR_RATES_KBPS:
            raise ValueError(f"air rate {self.air_kbps} kbps: SiK offers {', '.join(map(str, AIR_RATES_KBPS))}")
        if self.baud not in BAUDS:
            raise ValueError(f"baud {self.baud}: SiK offers {', '.join(map(str, BAUDS))}")
        if not 256 <= self.buffer_b <= 1 << 20:
            raise ValueError(f"buffer {self.buffer_b} B: must be 256..1048576")
        if not 0.01 <= self.window_s <= 1.0:
            raise ValueError(f"window {self.window_s} s: must be 0.01..1")
        for name in ("loss",):
            if not 0.0 <= getattr(self, name) <= 1.0:
                raise ValueError(f"{name} {getattr(self, name)}: must be 0..1")
        if not (0.0 <= self.latency_s <= 5.0 and 0.0 <= self.fade <= 10.0 and 0.0 < self.fade_s <= 60.0):
            raise ValueError("latency must be 0..5 s, fade 0..10 per s, fade_s in (0, 60] s")
        if not self.range_m > 1.0:
            raise ValueError(f"range {self.range_m} m: must be > 1")
        if not 0 <= self.netid <= 499:
            raise ValueError(f"netid {self.netid}: must be 0..499")
        if not 0.1 <= self.status_period_s <= 10.0:
            raise ValueError(f"status period {self.status_period_s} s: must be 0.1..10")

    @property
    def air_bytes_s(self) -> float:
        return air_bytes_s(self.air_kbps, self.ecc)

    @property
    def serial_bytes_s(self) -> float:
        return serial_bytes_s(self.baud)

    def describe(self) -> str:
        rng = "" if math.isinf(self.range_m) else f",range={self.range_m:g}"
        return f"sik:air={self.air_kbps},ecc={'on' if self.ecc else 'off'},baud={self.baud}{rng}"


_KEYS = {
    "air": ("air_kbps", int),
    "ecc": ("ecc", bool),
    "baud": ("baud", int),
    "buf": ("buffer_b", int),
    "window": ("window_s", float),
    "latency": ("latency_s", float),
    "loss": ("loss", float),
    "fade": ("fade", float),
    "fade_s": ("fade_s", float),
    "range": ("range_m", float),
    "netid": ("netid", int),
    "status": ("status_period_s", float),
}


def parse_radio_spec(text: str, flag: str = "--radio") -> RadioConfig:
    """`sik[:key=value,...]` (keys: air, ecc on|off, baud, buf, window, latency, loss, fade, fade_s, range, netid,
    status) -> RadioConfig; a UserError naming the bad part."""
    kind, _, rest = text.strip().partition(":")
    if kind != "sik":
        raise UserError(f"{flag} {text!r}: expected sik[:air=64,ecc=on,baud=57600,...]")
    kwargs: dict[str, object] = {}
    for part in filter(None, (p.strip() for p in rest.split(","))):
        key, sep, value = part.partition("=")
        if not sep or key not in _KEYS:
            raise UserError(f"{flag} {text!r}: {part!r}: expected KEY=VALUE with KEY one of {', '.join(_KEYS)}")
        name, kind_ = _KEYS[key]
        try:
            if kind_ is bool:
                if value not in ("on", "off", "1", "0"):
                    raise ValueError
                kwargs[name] = value in ("on", "1")
            else:
                kwargs[name] = kind_(value)
        except ValueError:
            raise UserError(f"{flag} {text!r}: {key}={value!r} is not a valid {kind_.__name__}") from None
    try:
        return RadioConfig(**kwargs)  # type: ignore[arg-type]  # names and types checked above
    except ValueError as exc:
        raise UserError(f"{flag} {text!r}: {exc}") from None


# ---------------------------------------------------------------------- the arithmetic (pure)
def serial_bytes_s(baud: int) -> float:
    """A UART's bytes per second, 8N1 (a start and a stop bit per byte)."""
    return baud / 10.0


def air_bytes_s(air_kbps: int, ecc: bool) -> float:
    """Payload bytes per second of air time: ~90 % of the air rate, half of it with ECC (12/24 Golay)."""
    return air_kbps * 1000.0 / 8.0 * PAYLOAD_SHARE * (0.5 if ecc else 1.0)


def received_dbm(distance_m: float, range_m: float) -> float:
    """Received power at `distance_m`: free space (20 dB per decade), `SENSITIVITY_DBM` at `range_m`."""
    if math.isinf(range_m):
        return -40.0
    return SENSITIVITY_DBM + 20.0 * math.log10(range_m / max(distance_m, 1.0))


def packet_error(margin_db: float) -> float:
    """Probability that a packet arrives corrupted at a fade margin of `margin_db` (received - sensitivity):
    ~1 % at 10 dB, ~12 % at 6 dB, ~88 % at 0 dB; nothing arrives below 0 dB (beyond `range_m`)."""
    if margin_db < 0.0:
        return 1.0
    return 1.0 / (1.0 + math.exp((margin_db - 3.0) / 1.5))


def rssi_byte(dbm: float) -> int:
    """SiK's RSSI units (dBm ~ rssi / 1.9 - 127), clamped to 0..254 (255 means unknown)."""
    return int(min(254, max(0, round((dbm + 127.0) * 1.9))))


def txbuf_percent(free_b: int, size_b: int) -> int:
    """RADIO_STATUS.txbuf: the serial receive buffer's free space in percent."""
    return int(max(0, min(100, (100 * free_b) // size_b)))


# ---------------------------------------------------------------------- one radio
@dataclass(slots=True)
class RadioStats:
    """What one radio saw: the numbers it reports, and what it dropped."""

    overflows: int = 0  # host writes (frames) dropped: its serial buffer had no room for them
    overflow_b: int = 0  # their bytes
    serial_overflow_b: int = 0  # bytes dropped on the way out to the host (the air outran the UART)
    packets_sent: int = 0
    packets_lost: int = 0  # sent but never arrived (corrupted beyond ECC, out of range, lost, faded)
    rx_errors: int = 0  # packets received corrupted and dropped
    fixed: int = 0  # packets received corrupted and corrected by ECC
    txbuf_min: int = 100
    statuses_sent: int = 0


@dataclass(slots=True)
class _Radio:
    name: str
    size_b: int
    queue: deque[bytes] = field(default_factory=deque)  # bytes waiting for air time, as the host wrote them
    queued_b: int = 0
    serial_in_free_s: float = 0.0  # when the host's UART is next idle
    serial_out_free_s: float = 0.0  # when our UART towards the host is next idle
    serial_out_b: int = 0  # bytes on their way out to the host
    rssi_dbm: float = NOISE_DBM  # averaged over packets received
    heard_s: float = -math.inf  # last packet received from the other radio
    seen_heartbeat: bool = False
    stats: RadioStats = field(default_factory=RadioStats)

    @property
    def txbuf(self) -> int:
        return txbuf_percent(self.size_b - self.queued_b, self.size_b)

    def take(self, limit_b: int, split: bool) -> bytes:
        """The next radio packet: whole host writes up to `limit_b` (SiK's MAVLINK framing keeps frames whole, so
        nothing it injects can land inside one); `split`: cut the first write if it is too long on its own."""
        out = bytearray()
        while self.queue and len(out) + len(self.queue[0]) <= limit_b:
            out += self.queue.popleft()
        if not out and self.queue and split:
            chunk = self.queue.popleft()
            self.queue.appendleft(chunk[limit_b:])
            out += chunk[:limit_b]
        self.queued_b -= len(out)
        return bytes(out)


def _has_heartbeat(data: bytes) -> bool:
    """Whether `data` holds (the start of) a HEARTBEAT frame: v2 `FD 09 .. .. .. .. .. 00 00 00`, v1 `FE 09 .. ..
    .. 00`. SiK looks for one before it reports."""
    i = data.find(b"\xfd\x09")
    while i >= 0:
        if data[i + 7 : i + 10] == b"\x00\x00\x00":
            return True
        i = data.find(b"\xfd\x09", i + 1)
    i = data.find(b"\xfe\x09")
    while i >= 0:
        if data[i + 5 : i + 6] == b"\x00":
            return True
        i = data.find(b"\xfe\x09", i + 1)
    return False


class RadioLink(VehicleTransport):
    """The mock's side of a SiK radio pair over `inner` (the GCS's side: any started-by-us VehicleTransport).

    The endpoint sends and receives through it exactly as through `inner`; `ground`/`air` hold each radio's
    `RadioStats`. `distance_m` (set by the runner): the vehicle's distance from home, for the range model.
    """

    def __init__(
        self,
        inner: VehicleTransport,
        config: RadioConfig = RadioConfig(),
        rng: np.random.Generator | None = None,
        distance_m: Callable[[], float] | None = None,
    ) -> None:
        # `inner` keeps its own faults (--loss/--latency: between the GCS and its radio, like a bad cable)
        super().__init__(rng=rng if rng is not None else np.random.default_rng(0))
        self.inner = inner
        self.config = config
        self.kind = inner.kind
        self.datagram = inner.datagram
        self.distance_m = distance_m
        self.ground = _Radio("ground", config.buffer_b)
        self.air = _Radio("air", config.buffer_b)
        self._turn_ground = True  # whose turn is next
        self._air_busy = False
        self._fade_until_s = -math.inf
        self._last_turn_s: float | None = None
        self._status_task: asyncio.TimerHandle | None = None
        # each radio numbers its own reports (SiK's seqnum)
        self._mav = {
            r.name: M.MAVLink(None, srcSystem=RADIO_SYSID, srcComponent=RADIO_COMPID) for r in (self.ground, self.air)
        }
        inner.set_receiver(self._from_ground_host)

    # -- VehicleTransport plumbing ----------------------------------------------------------------------
    @property
    def spec(self) -> object:
        return getattr(self.inner, "spec", None)

    @property
    def has_peer(self) -> bool:
        return self.inner.has_peer

    async def start(self) -> None:
        await self.inner.start()
        loop = asyncio.get_running_loop()
        self._status_task = loop.call_later(self.config.status_period_s, self._report)

    def close(self) -> None:
        super().close()
        if self._status_task is not None:
            self._status_task.cancel()
        self.inner.close()

    def describe(self) -> str:
        return self.inner.describe()

    def _send_now(self, data: bytes) -> None:
        """A frame from the vehicle: into the air radio over the vehicle's UART."""
        self._serial_in(self.air, data)

    def _from_ground_host(self, data: bytes, source: object) -> None:
        """Bytes from the GCS: into the ground radio over the GCS's UART."""
        if not self.closed:
            self._serial_in(self.ground, data)

    # -- UARTs ---------------------------------------------------------------------------------------------
    def _serial_in(self, radio: _Radio, data: bytes) -> None:
        loop = asyncio.get_running_loop()
        now = loop.time()
        done = max(now, radio.serial_in_free_s) + len(data) / self.config.serial_bytes_s
        radio.serial_in_free_s = done
        loop.call_at(done, self._buffer, radio, bytes(data))

    def _buffer(self, radio: _Radio, data: bytes) -> None:
        if self.closed:
            return
        if _has_heartbeat(data):
            radio.seen_heartbeat = True
        if len(data) > radio.size_b - radio.queued_b:
            radio.stats.overflows += 1
            radio.stats.overflow_b += len(data)
        else:
            radio.queue.append(data)
            radio.queued_b += len(data)
        radio.stats.txbuf_min = min(radio.stats.txbuf_min, radio.txbuf)
        if not self._air_busy:
            self._air_busy = True
            asyncio.get_running_loop().call_soon(self._turn)

    def _serial_out(self, radio: _Radio, data: bytes) -> None:
        """Bytes for `radio`'s host (from the air, or its own RADIO_STATUS), at the UART's pace."""
        if radio.serial_out_b + len(data) > radio.size_b:
            radio.stats.serial_overflow_b += len(data)
            return
        loop = asyncio.get_running_loop()
        done = max(loop.time(), radio.serial_out_free_s) + len(data) / self.config.serial_bytes_s
        radio.serial_out_free_s = done
        radio.serial_out_b += len(data)
        loop.call_at(done, self._to_host, radio, data)

    def _to_host(self, radio: _Radio, data: bytes) -> None:
        radio.serial_out_b -= len(data)
        if self.closed:
            return
        if radio is self.ground:
            self.inner.send(data)
        else:
            self._deliver(data, self)

    # -- the air ---------------------------------------------------------------------------------------------
    def _margin_db(self) -> float:
        d = self.distance_m() if self.distance_m is not None else 0.0
        return received_dbm(d, self.config.range_m) - SENSITIVITY_DBM

    def _turn(self) -> None:
        """One turn of the radio whose turn it is: send up to a window of its buffer, then hand over."""
        if self.closed:
            self._air_busy = False
            return
        loop = asyncio.get_running_loop()
        now = loop.time()
        tx, rx = (self.ground, self.air) if self._turn_ground else (self.air, self.ground)
        self._turn_ground = not self._turn_ground
        if not tx.queued_b:
            if not rx.queued_b:
                self._air_busy = False  # both idle: the next host write starts the air again
                return
            loop.call_later(PASS_S, self._turn)
            return
        cfg = self.config
        rate = cfg.air_bytes_s
        budget = max(1, int(cfg.window_s * rate))
        t, lost_any = now, False
        margin = self._margin_db()
        self._fade_draw(now)
        while tx.queued_b and t - now < cfg.window_s:
            packet = tx.take(min(MAX_PACKET_B, budget), split=t == now)
            if not packet:
                break  # the next frame does not fit this window
            budget -= len(packet)
            t += len(packet) / rate
            tx.stats.packets_sent += 1
            if self._arrives(tx, rx, margin, t):
                loop.call_at(t + cfg.latency_s, self._serial_out, rx, packet)
            else:
                tx.stats.packets_lost += 1
                lost_any = True
            if budget <= 0:
                break
        # a lost packet: the other side never heard the hand-over and waits out its window
        loop.call_at(t + (cfg.window_s if lost_any else 0.0), self._turn)

    def _fade_draw(self, now: float) -> None:
        cfg = self.config
        if not cfg.fade or now < self._fade_until_s:
            return
        dt = now - self._last_turn_s if self._last_turn_s is not None else 0.0
        self._last_turn_s = now
        if dt > 0 and self.rng.random() < 1.0 - math.exp(-cfg.fade * dt):
            self._fade_until_s = now + cfg.fade_s

    def _arrives(self, tx: _Radio, rx: _Radio, margin_db: float, t: float) -> bool:
        cfg = self.config
        if margin_db < 0.0 or t < self._fade_until_s:
            return False
        if cfg.loss and self.rng.random() < cfg.loss:
            return False
        rx.heard_s = t
        dbm = SENSITIVITY_DBM + margin_db + float(self.rng.normal(0.0, 1.0))
        rx.rssi_dbm += 0.25 * (dbm - rx.rssi_dbm)
        p = packet_error(margin_db)
        if p and self.rng.random() < p:
            if cfg.ecc and self.rng.random() < 0.7:  # Golay corrects most errors of a marginal packet
                rx.stats.fixed += 1
                return True
            rx.stats.rx_errors += 1
            return False
        return True

    # -- RADIO_STATUS ------------------------------------------------------------------------------------------
    def _report(self) -> None:
        """Each radio that saw a HEARTBEAT from its host since its last report tells it how the link is."""
        if self.closed:
            return
        loop = asyncio.get_running_loop()
        now = loop.time()
        for me, other in ((self.ground, self.air), (self.air, self.ground)):
            if not me.seen_heartbeat:
                continue
            me.seen_heartbeat = False
            heard = now - me.heard_s <= REMOTE_STALE_S
            remote_heard = now - other.heard_s <= REMOTE_STALE_S
            msg = M.MAVLink_radio_status_message(
                rssi=rssi_byte(me.rssi_dbm) if heard else rssi_byte(NOISE_DBM),
                remrssi=rssi_byte(other.rssi_dbm) if heard and remote_heard else 0,
                txbuf=me.txbuf,
                noise=rssi_byte(NOISE_DBM),
                remnoise=rssi_byte(NOISE_DBM) if heard else 0,
                rxerrors=me.stats.rx_errors % 65536,
                fixed=me.stats.fixed % 65536,
            )
            mav = self._mav[me.name]
            data = msg.pack(mav)
            mav.seq = (mav.seq + 1) % 256
            me.stats.statuses_sent += 1
            me.stats.txbuf_min = min(me.stats.txbuf_min, me.txbuf)
            self._serial_out(me, data)
        self._status_task = loop.call_later(self.config.status_period_s, self._report)

    def stats(self) -> dict[str, dict[str, int]]:
        """Both radios' counters (`RadioStats`), by radio."""
        return {r.name: {f.name: getattr(r.stats, f.name) for f in fields(RadioStats)} for r in (self.ground, self.air)}
