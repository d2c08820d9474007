"""XDF replay: a decoder's marker or probability stream from a lab's recording (LabRecorder), with its timing.

Spec: `xdf:FILE[,stream=NAME][,speed=X][,loop]`. The file is read with pyxdf (the `xdf` extra); the stream is
the one named `stream=` or, without it, the only stream a decoder could have written (string or integer
markers, or class probabilities: one float channel per class with channel labels). Each sample is decoded as
an LSL sample would be (`bci_adapters.lsl_decode.SampleDecoder`: `label`, `label:confidence`, a JSON record,
an integer code, probabilities) and validated as strictly as the replay format (`parse_record`: labels in the
vocabulary, confidences in [0, 1], probabilities summing to 1); the first bad sample is one line,
`FILE: stream 'NAME' sample N: ...`. Times are the samples' XDF stamps (clock offsets applied by pyxdf) minus
the first one, so the commands play back with the recording's own timing (`ReplayAdapter`).
`python -m bci_adapters.replay convert FILE.xdf [--stream NAME] [--out FILE.jsonl]` writes our replay format.

Owns: choosing the stream, decoding and validating its samples into a `ReplayFile`, the adapter.
Must not: pace playback itself (the replay adapter does), or import pyxdf before it is used.
"""

from __future__ import annotations

import math
from collections.abc import Mapping
from pathlib import Path
from typing import Any, Self

from gcs.core.errors import UserError
from gcs.core.extras import require

from . import labels
from .base import AdapterContext, parse_kv
from .lsl_decode import CHANNEL_FORMATS, SampleDecoder
from .replay import ReplayAdapter, _positive
from .replay_format import MAX_FILE_BYTES, VERSION, RecordError, ReplayFile, parse_record

DECODER_KINDS = ("strings", "codes", "probabilities")


def _first(info: Mapping[str, Any], key: str, default: str = "") -> str:
    """pyxdf's StreamHeader values are one-element lists of strings."""
    value = info.get(key)
    if isinstance(value, list):
        value = value[0] if value else None
    return default if value is None else str(value)


def _channel_labels(info: Mapping[str, Any]) -> list[str]:
    try:
        desc = info["desc"][0]
        channels = desc["channels"][0]["channel"]
        return [str(ch.get("label", [""])[0]) for ch in channels]
    except (KeyError, IndexError, TypeError, AttributeError):
        return []


def _describe(stream: Mapping[str, Any]) -> str:
    info = stream.get("info", {})
    return (
        f"{_first(info, 'name')!r} (type {_first(info, 'type')!r}, {_first(info, 'channel_count')} x "
        f"{_first(info, 'channel_format')}, {len(stream.get('time_stamps', []))} samples)"
    )


def _decoder_for(info: Mapping[str, Any]) -> SampleDecoder | None:
    fmt = CHANNEL_FORMATS.get(_first(info, "channel_format"))
    try:
        count = int(_first(info, "channel_count", "0"))
        srate = float(_first(info, "nominal_srate", "0"))
    except ValueError:
        return None
    if fmt is None or count < 1 or not math.isfinite(srate):
        return None
    decoder = SampleDecoder(fmt, count, _channel_labels(info), None, None, nominal_srate=srate)
    if decoder.problem:
        return None
    if decoder.kind == "probabilities" and not all(labels.map_label(c) is not None for c in decoder.classes):
        return None  # float channels not named after commands: a signal (EEG, EMG), not a decoder's output
    return decoder


def load_xdf(path: str | Path, stream: str | None = None) -> ReplayFile:
    """Read `path` (XDF) and turn one stream into a validated ReplayFile; UserError (one line) otherwise."""
    p = str(path)
    try:
        size = Path(p).stat().st_size
    except OSError as exc:
        raise UserError(f"{p}: cannot read ({exc.strerror or exc})") from None
    if size > MAX_FILE_BYTES * 64:
        raise UserError(f"{p}: XDF file too large for a command replay ({size} bytes)")
    with open(p, "rb") as f:
        if f.read(4) != b"XDF:":
            raise UserError(f"{p}: not an XDF file (it does not start with 'XDF:')")
    require("pyxdf", "--bci xdf")
    import pyxdf

    try:
        streams, _header = pyxdf.load_xdf(p, dejitter_timestamps=False, verbose=False)
    except Exception as exc:  # noqa: BLE001 - pyxdf raises anything on a damaged file: one line naming it
        raise UserError(f"{p}: not a readable XDF file ({type(exc).__name__}: {exc})") from None
    if not streams:
        raise UserError(f"{p}: the XDF file holds no stream")
    if stream is not None:
        chosen = [s for s in streams if _first(s.get("info", {}), "name") == stream]
        if not chosen:
            names = ", ".join(_describe(s) for s in streams)
            raise UserError(f"{p}: no stream named {stream!r} (the file holds {names})")
        if len(chosen) > 1:
            raise UserError(f"{p}: {len(chosen)} streams are named {stream!r}; rename one in the recording")
    else:
        chosen = [s for s in streams if _decoder_for(s.get("info", {})) is not None]
        if len(chosen) != 1:
            names = ", ".join(_describe(s) for s in streams)
            what = "no stream a decoder could have written" if not chosen else "several decoder-like streams"
            raise UserError(f"{p}: {what} (the file holds {names}); pick one with stream=NAME")
    s = chosen[0]
    info = s.get("info", {})
    name = _first(info, "name")
    decoder = _decoder_for(info)
    if decoder is None:
        raise UserError(
            f"{p}: stream {name!r} is not a marker or probability stream ({_describe(s)}; probabilities need "
            "one float channel per class with channel labels)"
        )
    stamps = [float(t) for t in s.get("time_stamps", [])]
    series = s.get("time_series", [])
    if not stamps:
        raise UserError(f"{p}: stream {name!r} holds no samples")
    t0 = stamps[0]
    entries = []
    last_t = 0.0
    for i, (stamp, sample) in enumerate(zip(stamps, series, strict=False), 1):
        where = f"{p}: stream {name!r} sample {i}"
        values = list(sample) if not isinstance(sample, str) else [sample]
        if not math.isfinite(stamp):
            raise UserError(f"{where}: time stamp {stamp!r} is not finite")
        t = stamp - t0
        if t < last_t:
            raise UserError(f"{where}: time stamp goes back ({t:.6f} s after {last_t:.6f} s)")
        last_t = t
        try:
            label, confidence, probs = decoder([v.item() if hasattr(v, "item") else v for v in values])
            record: dict[str, Any] = {"t_s": t, "label": label, "confidence": confidence, "source": "xdf"}
            if probs:
                record["probabilities"] = dict(probs)
            entries.append(parse_record(record))
        except RecordError as exc:
            raise UserError(f"{where}: {exc.field}: {exc}") from None
        except (ValueError, TypeError) as exc:
            raise UserError(f"{where}: {exc}") from None
    return ReplayFile(p, "xdf", VERSION, tuple(entries))


class XdfAdapter(ReplayAdapter):
    """Plays one stream of an XDF recording with its original timing (see the module docstring)."""

    name = "xdf"

    @classmethod
    def from_spec(cls, args: str, context: AdapterContext | None = None) -> Self:
        parts = [p.strip() for p in args.split(",")] if args else []
        path = parts[0] if parts and "=" not in parts[0] and parts[0] != "loop" else None
        rest = ",".join(parts[1:] if path is not None else parts)
        opts = parse_kv(rest, "xdf", {"stream": str, "speed": _positive, "path": str}, flags=frozenset({"loop"}))
        path = opts.get("path", path)
        if not path:
            raise UserError("--bci xdf: expected xdf:FILE[,stream=NAME][,speed=X][,loop]")
        return cls(load_xdf(path, opts.get("stream")), speed=opts.get("speed", 1.0), loop=opts.get("loop", False))
