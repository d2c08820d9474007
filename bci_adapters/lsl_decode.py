"""LSL samples → (label, confidence, probabilities): the decoding half of `bci_adapters.lsl`, one decoder per stream.

Owns: telling a stream's kind from its description (string markers; integer codes, also a single irregular float
channel; float class probabilities, one channel per class) and decoding each of its samples: `label`,
`label:confidence`, an integer code through the code table (`labels.DEFAULT_MARKER_CODES` or `map=`), a JSON
object (`bci_adapters.replay_format`'s record schema), or probabilities (label = argmax, confidence = max p).
A malformed sample raises ValueError; a stream that cannot be decoded at all is named in `problem`.
Must not: call blocking pylsl functions, judge labels (the adapter maps them to intents and counts unknown ones),
or read a clock.
"""

from __future__ import annotations

import json
import math
from typing import Any

from gcs.core.types import Intent

from . import labels

PROB_SUM_TOLERANCE = 0.05
# LSL's channel formats (lsl_channel_format_t; pylsl.cf_*), also what XDF's StreamHeader names
CF_FLOAT32, CF_DOUBLE64, CF_STRING, CF_INT32, CF_INT16, CF_INT8, CF_INT64 = 1, 2, 3, 4, 5, 6, 7
CHANNEL_FORMATS = {
    "float32": CF_FLOAT32,
    "double64": CF_DOUBLE64,
    "string": CF_STRING,
    "int32": CF_INT32,
    "int16": CF_INT16,
    "int8": CF_INT8,
    "int64": CF_INT64,
}


class SampleDecoder:
    """Turns one LSL sample into (label, confidence, probabilities); raises ValueError if malformed."""

    def __init__(
        self,
        channel_format: int,
        channel_count: int,
        channel_labels: list[str],
        classes: tuple[str, ...] | None,
        code_map: dict[int, Intent] | None,
        nominal_srate: float = 0.0,
    ) -> None:
        self.code_map = code_map
        self.kind = "markers"
        self.classes: tuple[str, ...] = ()
        self.problem = ""
        if channel_format == CF_STRING:
            self.kind = "strings"
        elif channel_format in (CF_INT8, CF_INT16, CF_INT32, CF_INT64):
            self.kind = "codes"
        elif channel_count > 1 or classes:
            self.kind = "probabilities"
            names = tuple(classes) if classes else tuple(channel_labels)
            if len(names) != channel_count or not all(names):
                self.problem = (
                    f"stream has {channel_count} channels but {len(names)} class names "
                    f"(give classes=a+b+... or channel labels in the stream's desc)"
                )
            self.classes = names
        else:
            self.kind = "codes"  # a single float channel carrying integer codes
            if nominal_srate > 0:
                # a regular-rate float channel is a signal (e.g. OpenViBE's LSL Export of a classifier's
                # distance), not a marker stream: every sample would fail as "not an integer code"
                self.problem = (
                    f"single float channel at {nominal_srate:g} Hz looks like a signal, not "
                    f"markers: send int/string markers, or give classes=a+b for probabilities"
                )

    def __call__(self, sample: list[Any]) -> tuple[str, float, tuple[tuple[str, float], ...] | None]:
        if self.problem:
            raise ValueError(self.problem)
        if not sample:
            raise ValueError("empty sample")
        if self.kind == "strings":
            return self._string(sample[0])
        if self.kind == "codes":
            return self._code(sample[0])
        return self._probs(sample)

    def _code(self, value: Any) -> tuple[str, float, None]:
        x = float(value)
        if not math.isfinite(x) or x != int(x):
            raise ValueError(f"marker code must be an integer, got {value!r}")
        code = int(x)
        intent = labels.map_code(code, self.code_map)
        return (intent.value if intent else str(code)), 1.0, None

    def _string(self, text: Any) -> tuple[str, float, tuple[tuple[str, float], ...] | None]:
        if not isinstance(text, str) or not text.strip():
            raise ValueError(f"expected a label, got {text!r}")
        text = text.strip()
        if text.startswith("{"):
            from .replay_format import RecordError, parse_record

            try:
                obj = json.loads(text)
                if isinstance(obj, dict):
                    obj.setdefault("t_s", 0.0)
                    obj.setdefault("confidence", 1.0)
                entry = parse_record(obj, allow_extra=("version", "schema"))
            except (json.JSONDecodeError, RecordError) as exc:
                field = getattr(exc, "field", "json")
                raise ValueError(f"field {field!r}: {exc}") from None
            return entry.label, entry.confidence, entry.probabilities
        if text.lstrip("+-").isdigit():
            return self._code(int(text))
        label, sep, conf_text = text.rpartition(":")
        if sep and label:
            conf = float(conf_text)
            if not (math.isfinite(conf) and 0.0 <= conf <= 1.0):
                raise ValueError(f"confidence must be in [0, 1], got {conf_text!r}")
            return label, conf, None
        return text, 1.0, None

    def _probs(self, sample: list[Any]) -> tuple[str, float, tuple[tuple[str, float], ...]]:
        if len(sample) != len(self.classes):
            raise ValueError(f"expected {len(self.classes)} probabilities, got {len(sample)}")
        ps = [float(v) for v in sample]
        if not all(math.isfinite(p) and p >= -1e-6 for p in ps):
            raise ValueError(f"probabilities must be finite and >= 0, got {ps}")
        total = sum(ps)
        if abs(total - 1.0) > PROB_SUM_TOLERANCE:
            raise ValueError(f"probabilities must sum to 1, got {total:.4g}")
        ps = [max(p, 0.0) / total for p in ps]
        best = max(range(len(ps)), key=ps.__getitem__)
        return self.classes[best], ps[best], tuple(zip(self.classes, ps))
