"""A minimal XDF writer for tests, following the XDF 1.0 specification
(https://github.com/sccn/xdf/wiki/Specifications): the magic `XDF:`, then chunks `[NumLengthBytes][Length]
[Tag:uint16][Content]` — FileHeader (1), StreamHeader (2), Samples (3), ClockOffset (4), StreamFooter (6).
pyxdf (and LabRecorder's readers) read what it writes; brainpilot itself only reads XDF."""

from __future__ import annotations

import struct
from dataclasses import dataclass, field
from pathlib import Path
from xml.sax.saxutils import escape

_NUMERIC = {"float32": "<f", "double64": "<d", "int32": "<i", "int16": "<h", "int8": "<b", "int64": "<q"}


def _varlen(n: int) -> bytes:
    if n < 256:
        return struct.pack("<BB", 1, n)
    if n < 2**32:
        return struct.pack("<BI", 4, n)
    return struct.pack("<BQ", 8, n)


def _chunk(tag: int, content: bytes) -> bytes:
    return _varlen(len(content) + 2) + struct.pack("<H", tag) + content


@dataclass
class XdfStream:
    name: str
    type: str
    channel_format: str  # string | float32 | double64 | int32 | int16 | int8 | int64
    channel_labels: list[str]
    nominal_srate: float = 0.0
    source_id: str = ""
    samples: list[tuple[float, list]] = field(default_factory=list)  # (time stamp, values)

    def header_xml(self) -> bytes:
        channels = "".join(f"<channel><label>{escape(c)}</label></channel>" for c in self.channel_labels)
        return (
            '<?xml version="1.0"?><info>'
            f"<name>{escape(self.name)}</name><type>{escape(self.type)}</type>"
            f"<channel_count>{len(self.channel_labels)}</channel_count>"
            f"<nominal_srate>{self.nominal_srate}</nominal_srate>"
            f"<channel_format>{self.channel_format}</channel_format>"
            f"<source_id>{escape(self.source_id)}</source_id><created_at>0</created_at>"
            f"<desc><channels>{channels}</channels></desc></info>"
        ).encode()

    def sample_bytes(self, stamp: float, values: list) -> bytes:
        out = struct.pack("<B", 8) + struct.pack("<d", stamp)
        if self.channel_format == "string":
            for v in values:
                raw = str(v).encode()
                out += _varlen(len(raw)) + raw
        else:
            fmt = _NUMERIC[self.channel_format]
            out += b"".join(struct.pack(fmt, v) for v in values)
        return out


def write_xdf(path: str | Path, streams: list[XdfStream], *, chunk: int = 4) -> Path:
    """Write `streams` to `path`: headers, samples in chunks of `chunk` (interleaved), zero clock offsets,
    footers."""
    out = bytearray(b"XDF:")
    out += _chunk(1, b'<?xml version="1.0"?><info><version>1.0</version></info>')
    for sid, s in enumerate(streams, 1):
        out += _chunk(2, struct.pack("<I", sid) + s.header_xml())
    longest = max((len(s.samples) for s in streams), default=0)
    for start in range(0, longest, chunk):
        for sid, s in enumerate(streams, 1):
            part = s.samples[start : start + chunk]
            if not part:
                continue
            body = struct.pack("<I", sid) + _varlen(len(part)) + b"".join(s.sample_bytes(t, v) for t, v in part)
            out += _chunk(3, body)
    for sid, s in enumerate(streams, 1):
        if s.samples:
            t_end = s.samples[-1][0]
            out += _chunk(4, struct.pack("<I", sid) + struct.pack("<dd", t_end, 0.0))
            footer = (
                f'<?xml version="1.0"?><info><first_timestamp>{s.samples[0][0]}</first_timestamp>'
                f"<last_timestamp>{t_end}</last_timestamp><sample_count>{len(s.samples)}</sample_count></info>"
            ).encode()
            out += _chunk(6, struct.pack("<I", sid) + footer)
    p = Path(path)
    p.write_bytes(bytes(out))
    return p
