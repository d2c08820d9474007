"""MAVLink 2 message signing on the ground station's side (pymavlink's implementation, with one fix).

Owns: the key file (`keygen`: 32 random bytes as 64 hex digits, mode 0600; `load_key` refuses a key file that
other users can read), the signing timestamp that survives restarts (`TimestampStore`: KEY.timestamp next to
the key, the last timestamp used; a new session starts at max(now, stored + 1) so no frame is ever signed
with a timestamp the vehicle has seen), `SigningConfig` and `apply(mav, config)`, which makes a pymavlink
`MAVLink` sign every frame it packs and check every frame it parses.
Incoming: a frame that is unsigned or badly signed is accepted only for the message ids the config allows
(RADIO_STATUS and RADIO from the radio by default, or everything with `allow_unsigned`); the rest are
rejected and counted (`SigningStats`). pymavlink records a stream's timestamp before checking the signature,
so one forged frame with a far-future timestamp would lock the real sender out; `checked` verifies the
signature first.
Must not: send SETUP_SIGNING (that is a vehicle command, `gcs.app.signing`) or do I/O beyond the two files.
"""

from __future__ import annotations

import hashlib
import os
import secrets
import stat
import struct
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from gcs.core.errors import UserError

EPOCH_2015_S = 1420070400  # MAVLink signing timestamps: units of 10 µs since 2015-01-01 00:00 UTC
KEY_BYTES = 32
RADIO_STATUS_IDS = frozenset({109, 166})  # RADIO_STATUS, RADIO: sent by the telemetry radio itself, unsigned


def now_timestamp() -> int:
    """Now, in MAVLink signing units (10 µs since 2015)."""
    return int((time.time() - EPOCH_2015_S) * 100_000)


def keygen(path: str | Path) -> Path:
    """A new random key in `path` (64 hex digits, mode 0600). Refuses to overwrite an existing file."""
    p = Path(path)
    try:
        fd = os.open(p, os.O_WRONLY | os.O_CREAT | os.O_EXCL, 0o600)
    except FileExistsError:
        raise UserError(f"{p}: exists; refusing to overwrite a key (delete it first if you mean it)") from None
    except OSError as exc:
        raise UserError(f"{p}: cannot create ({exc.strerror or exc})") from None
    with os.fdopen(fd, "w") as f:
        f.write(secrets.token_bytes(KEY_BYTES).hex() + "\n")
    return p


def load_key(path: str | Path) -> bytes:
    """The 32-byte key in `path` (64 hex digits); UserError if missing, malformed or readable by others."""
    p = Path(path)
    try:
        st = p.stat()
        text = p.read_text().strip()
    except OSError as exc:
        raise UserError(f"{p}: cannot read the signing key ({exc.strerror or exc})") from None
    if st.st_mode & (stat.S_IRWXG | stat.S_IRWXO):
        raise UserError(f"{p}: the signing key is readable by other users (mode {st.st_mode & 0o777:o}); chmod 600 it")
    try:
        key = bytes.fromhex(text)
    except ValueError:
        key = b""
    if len(key) != KEY_BYTES:
        raise UserError(
            f"{p}: expected a {KEY_BYTES}-byte key as {2 * KEY_BYTES} hex digits (brainpilot signing keygen)"
        )
    return key


@dataclass
class TimestampStore:
    """The last signing timestamp used with a key, in KEY.timestamp (created 0600 beside the key)."""

    path: Path

    @classmethod
    def beside(cls, key_path: str | Path) -> TimestampStore:
        return cls(Path(str(key_path) + ".timestamp"))

    def start(self) -> int:
        """Where a new session's timestamps begin: after everything used before, and not before now."""
        try:
            stored = int(self.path.read_text().strip())
        except (OSError, ValueError):
            stored = 0
        return max(now_timestamp(), stored + 1)

    def save(self, timestamp: int) -> None:
        try:
            fd = os.open(self.path, os.O_WRONLY | os.O_CREAT | os.O_TRUNC, 0o600)
            with os.fdopen(fd, "w") as f:
                f.write(f"{int(timestamp)}\n")
        except OSError:
            pass  # the next start still begins at now or later


@dataclass(frozen=True, slots=True)
class SigningConfig:
    key: bytes
    link_id: int = 0
    allow_unsigned: bool = False  # accept unsigned / badly signed frames from the vehicle (counted)
    unsigned_ids: frozenset[int] = RADIO_STATUS_IDS  # always accepted unsigned
    key_path: str | None = None  # where the timestamp is kept (beside it)

    @classmethod
    def from_file(cls, path: str | Path, *, allow_unsigned: bool = False, link_id: int = 0) -> SigningConfig:
        return cls(load_key(path), link_id=link_id, allow_unsigned=allow_unsigned, key_path=str(path))


@dataclass
class SigningStats:
    """What signing did on one link (the summary's `signing`)."""

    signed_out: int = 0
    good_in: int = 0
    bad_in: int = 0  # signed, but wrongly (another key, a replayed or old timestamp)
    unsigned_in: int = 0  # accepted unsigned (allowed ids, or allow_unsigned)
    rejected_in: int = 0
    extra: dict[str, Any] = field(default_factory=dict)


def checked(mav: Any, msgbuf: bytearray, src_system: int, src_component: int) -> bool:
    """pymavlink's check_signature with the signature checked before the stream's timestamp is recorded."""
    signing = mav.signing
    if signing.secret_key is None or len(msgbuf) < 13:
        return False
    h = hashlib.new("sha256")
    h.update(signing.secret_key)
    h.update(msgbuf[:-6])
    if h.digest()[:6] != bytes(msgbuf[-6:]):
        return False
    link_id = msgbuf[-13]
    tlow, thigh = struct.unpack("<IH", bytes(msgbuf[-12:-6]))
    timestamp = tlow + (thigh << 32)
    stream = (link_id, src_system, src_component)
    last = signing.stream_timestamps.get(stream)
    if last is not None and timestamp <= last:
        return False  # a replay, or a timestamp going back
    if last is None and timestamp + 6_000_000 < signing.timestamp:
        return False  # a new stream more than a minute behind our clock
    signing.stream_timestamps[stream] = timestamp
    signing.timestamp = max(signing.timestamp, timestamp)
    return True


def apply(mav: Any, config: SigningConfig, timestamp: int) -> None:
    """Make `mav` (a pymavlink MAVLink) sign what it sends and check what it receives."""
    signing = mav.signing
    signing.secret_key = config.key
    signing.link_id = config.link_id
    signing.timestamp = int(timestamp)
    signing.sign_outgoing = True
    allowed = config.unsigned_ids

    def allow_unsigned(_mav: Any, msg_id: int) -> bool:
        return config.allow_unsigned or msg_id in allowed

    signing.allow_unsigned_callback = allow_unsigned
    mav.check_signature = lambda msgbuf, sys_, comp: checked(mav, msgbuf, sys_, comp)


def stats_of(mav: Any, signed_out: int) -> SigningStats:
    s = mav.signing
    return SigningStats(
        signed_out=signed_out,
        good_in=s.goodsig_count,
        bad_in=s.badsig_count,
        unsigned_in=s.unsigned_count,
        rejected_in=s.reject_count,
    )
