"""MAVLink 2 signing on the mock's side, enforced as the real autopilots do [mavlink-notes §8].

Owns: the vehicle's key (`brainpilot sim --signing-key FILE`, or set by SETUP_SIGNING: an all-zero key turns
signing off; kept for the vehicle's life, across reboots), signing everything the vehicle sends once it has a
key, and the incoming policy per link:
- ArduPilot: with a key, unsigned or badly signed frames are accepted only on a secure channel (channel 0, the
  USB port: `secure_links`) or for RADIO_STATUS / RADIO; without a key everything is accepted.
- PX4 (`MAV_SIGN_CFG`): 0 signing optional (unsigned accepted); 1 required except on USB (the secure links);
  2 always. RADIO_STATUS, ADSB_VEHICLE and COLLISION are always accepted unsigned; with signing required and
  no key, only the secure links accept unsigned frames (so SETUP_SIGNING can provision a key).
A signed frame is checked signature first, then its stream's timestamp (a replay or a timestamp going back is
rejected; pymavlink records the timestamp before checking the signature, which would let one forged frame lock
the real sender out). Rejections are counted per reason.
Must not: share code with `gcs.link` (the mock is an independent peer), or read a clock but the wall time
signing timestamps are defined in.
"""

from __future__ import annotations

import hashlib
import struct
import time
from collections import Counter
from dataclasses import dataclass, field
from typing import Any

EPOCH_2015_S = 1420070400
ALWAYS_UNSIGNED = {"ardupilot": frozenset({109, 166}), "px4": frozenset({109, 246, 247})}


def read_key_file(path: str) -> bytes:
    """A key file: 64 hex digits (32 bytes). ValueError saying what is wrong."""
    try:
        with open(path) as f:
            text = f.read().strip()
    except OSError as exc:
        raise ValueError(f"cannot read ({exc.strerror or exc})") from None
    try:
        key = bytes.fromhex(text)
    except ValueError:
        key = b""
    if len(key) != 32:
        raise ValueError("expected a 32-byte key as 64 hex digits")
    return key


def _now_ts() -> int:
    return int((time.time() - EPOCH_2015_S) * 100_000)


@dataclass
class VehicleSigning:
    personality: str
    key: bytes | None = None
    secure_links: frozenset[int] = frozenset({0})  # link indexes treated as USB
    counts: Counter = field(default_factory=Counter)  # accepted_signed, accepted_unsigned, rejected_*
    _parsers: list[tuple[Any, int]] = field(default_factory=list)  # (pymavlink MAVLink, link index)
    _encoders: list[Any] = field(default_factory=list)
    _streams: dict[int, dict[tuple[int, int, int], int]] = field(default_factory=dict)  # per link
    _local_ts: dict[int, int] = field(default_factory=dict)

    # ---------------------------------------------------------------------------- wiring
    def attach_encoder(self, mav: Any) -> None:
        self._encoders.append(mav)
        self._arm_encoder(mav)

    def attach_parser(self, mav: Any, link_index: int, params: Any) -> None:
        self._parsers.append((mav, link_index))
        self._arm_parser(mav, link_index, params)

    def set_key(self, key: bytes | None, params: Any, initial_timestamp: int = 0) -> None:
        """A new key (SETUP_SIGNING, or None / all zeros: signing off) for every link from now on."""
        self.key = key if key and any(key) else None
        for mav in self._encoders:
            self._arm_encoder(mav, initial_timestamp)
        for mav, index in self._parsers:
            self._arm_parser(mav, index, params)

    # ---------------------------------------------------------------------------- policy
    def _required(self, link_index: int, params: Any) -> bool:
        secure = link_index in self.secure_links
        if self.personality == "px4":
            cfg = int(params.get("MAV_SIGN_CFG")) if params is not None and "MAV_SIGN_CFG" in params else 0
            if cfg == 0:
                return False
            if self.key is None:
                return not secure
            return cfg == 2 or not secure
        return self.key is not None and not secure  # ArduPilot: a stored key, except on channel 0

    def _arm_encoder(self, mav: Any, initial_timestamp: int = 0) -> None:
        s = mav.signing
        s.secret_key = self.key
        s.sign_outgoing = self.key is not None
        s.timestamp = max(s.timestamp, initial_timestamp, _now_ts())

    def _arm_parser(self, mav: Any, link_index: int, params: Any) -> None:
        s = mav.signing
        s.secret_key = self.key if self.key is not None else b"\0" * 32
        s.timestamp = max(s.timestamp, _now_ts())
        always = ALWAYS_UNSIGNED.get(self.personality, frozenset())

        def allow(_mav: Any, msg_id: int) -> bool:
            ok = msg_id in always or not self._required(link_index, params)
            self.counts["accepted_unsigned" if ok else "rejected"] += 1
            return ok

        s.allow_unsigned_callback = allow
        mav.check_signature = lambda buf, sys_, comp: self._check(link_index, buf, sys_, comp)

    def _check(self, link_index: int, buf: bytearray, src_system: int, src_component: int) -> bool:
        """Per link (channel), as the autopilots keep it: every sender on a link shares its streams' timestamps,
        so a frame replayed from another address on the same link is still a replay."""
        streams = self._streams.setdefault(link_index, {})
        if self.key is None or len(buf) < 13:
            self.counts["bad_signature"] += 1
            return False
        h = hashlib.new("sha256")
        h.update(self.key)
        h.update(buf[:-6])
        if h.digest()[:6] != bytes(buf[-6:]):
            self.counts["bad_signature"] += 1
            return False
        tlow, thigh = struct.unpack("<IH", bytes(buf[-12:-6]))
        ts = tlow + (thigh << 32)
        stream = (buf[-13], src_system, src_component)
        last = streams.get(stream)
        local = self._local_ts.get(link_index, _now_ts())
        if (last is not None and ts <= last) or (last is None and ts + 6_000_000 < local):
            self.counts["replayed_or_old"] += 1
            return False
        streams[stream] = ts
        self._local_ts[link_index] = max(local, ts)
        self.counts["accepted_signed"] += 1
        return True

    @property
    def rejected(self) -> int:
        return self.counts["rejected"]
