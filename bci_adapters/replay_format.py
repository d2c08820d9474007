"""The versioned `brainpilot-bci-replay` file format (CSV and JSON Lines) and its strict loader.

Format v1 (full spec in docs/adapters.md). CSV:

    # brainpilot-bci-replay v1
    t_s,label,confidence[,p_CLASS...][,source][,raw_timestamp][,clock_offset_s]
    0.50,forward,0.91

JSON Lines: first line `{"format": "brainpilot-bci-replay", "version": 1}`, then one object per command
with keys `t_s`, `label`, `confidence` and optionally `probabilities` ({class: p}, summing to 1), `source`,
`raw_timestamp`, `clock_offset_s`. `t_s` is seconds from the start of the recording, >= 0, non-decreasing.

Owns: the format's constants, `ReplayEntry`/`ReplayFile`, the record schema and its field validation
(`parse_record`, shared with the JSON payloads of `bci_adapters.zenoh_adapter` and `bci_adapters.lsl`), and
loading (`load`, `loads`): everything is validated up front (before a flight connects) and the first problem
stops it with one line `FILE:LINE: field 'NAME': expected ..., got ...` (a `UserError`, exit 2).
Must not: play back or write files (`bci_adapters.replay` does), or read any clock.
"""

from __future__ import annotations

import csv
import json
import math
import re
from collections.abc import Iterable
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from gcs.core.errors import UserError
from gcs.core.types import Intent

from . import labels

FORMAT = "brainpilot-bci-replay"
VERSION = 1
CSV_HEADER = f"# {FORMAT} v{VERSION}"
JSONL_HEADER = json.dumps({"format": FORMAT, "version": VERSION})
PROB_PREFIX = "p_"
PROB_SUM_TOLERANCE = 0.01
MAX_FILE_BYTES = 64 * 1024 * 1024
OPTIONAL_FIELDS = ("source", "raw_timestamp", "clock_offset_s")
REQUIRED_FIELDS = ("t_s", "label", "confidence")
_CSV_HEADER_RE = re.compile(r"^#\s*" + re.escape(FORMAT) + r"\s+v(\S+)\s*$")


@dataclass(frozen=True, slots=True)
class ReplayEntry:
    """One recorded command; `t_s` is seconds from the start of the recording."""

    t_s: float
    label: str
    intent: Intent
    confidence: float
    probabilities: tuple[tuple[str, float], ...] | None = None
    source: str | None = None
    raw_timestamp: float | None = None
    clock_offset_s: float | None = None


@dataclass(frozen=True, slots=True)
class ReplayFile:
    path: str
    kind: str  # "csv" | "jsonl" | "xdf" (a stream of an XDF recording, bci_adapters.xdf)
    version: int
    entries: tuple[ReplayEntry, ...]


class RecordError(ValueError):
    """A bad field in one record: `field` names it, the message says what was expected and what came."""

    def __init__(self, field: str, message: str) -> None:
        super().__init__(message)
        self.field = field


def _shown(value: Any) -> str:
    text = value if isinstance(value, str) else json.dumps(value) if not isinstance(value, float) else repr(value)
    text = repr(text)
    return text if len(text) <= 42 else text[:38] + "...'"


# -- field validation (shared by CSV, JSON Lines and zenoh payloads) ----------------------------------
def _number(
    field: str, value: Any, *, lo: float | None = None, hi: float | None = None, what: str = "a number"
) -> float:
    if isinstance(value, bool) or value is None:
        raise RecordError(field, f"expected {what}, got {_shown(value)}")
    if isinstance(value, str):
        try:
            x = float(value.strip())
        except ValueError:
            raise RecordError(field, f"expected {what}, got {_shown(value)}") from None
    elif isinstance(value, (int, float)):
        x = float(value)
    else:
        raise RecordError(field, f"expected {what}, got {_shown(value)}")
    if not math.isfinite(x) or (lo is not None and x < lo) or (hi is not None and x > hi):
        raise RecordError(field, f"expected {what}, got {_shown(value)}")
    return x


def _optional_number(field: str, value: Any) -> float | None:
    if value is None or (isinstance(value, str) and not value.strip()):
        return None
    return _number(field, value)


def _label(value: Any) -> tuple[str, Intent]:
    if not isinstance(value, str) or not value.strip():
        raise RecordError("label", f"expected a label ({', '.join(labels.known_labels())}), got {_shown(value)}")
    intent = labels.map_label(value)
    if intent is None:
        raise RecordError("label", f"expected a known label ({', '.join(labels.known_labels())}), got {_shown(value)}")
    return value.strip(), intent


def _probabilities(pairs: list[tuple[str, Any]], field_of: Any) -> tuple[tuple[str, float], ...]:
    out = []
    for name, value in pairs:
        if not isinstance(name, str) or not name.strip():
            raise RecordError("probabilities", f"expected class names, got {_shown(name)}")
        if labels.map_label(name) is None:  # the label's vocabulary (synonyms included), as for `label`
            raise RecordError(
                field_of(name),
                f"expected a class among the known labels ({', '.join(labels.known_labels())}), got {_shown(name)}",
            )
        out.append((name, _number(field_of(name), value, lo=0.0, hi=1.0, what="a number in [0, 1]")))
    if not out:
        raise RecordError("probabilities", "expected at least one class probability, got none")
    total = sum(p for _, p in out)
    if abs(total - 1.0) > PROB_SUM_TOLERANCE:
        raise RecordError("probabilities", f"expected probabilities summing to 1, got a sum of {total:.6g}")
    return tuple(out)


def parse_record(obj: Any, *, allow_extra: Iterable[str] = ()) -> ReplayEntry:
    """One JSON record (a dict) → ReplayEntry, or RecordError naming the bad field."""
    if not isinstance(obj, dict):
        raise RecordError("record", f"expected a JSON object, got {_shown(obj)}")
    known = (*REQUIRED_FIELDS, "probabilities", *OPTIONAL_FIELDS)
    extra = set(allow_extra)
    for key in obj:
        if key not in known and key not in extra:
            raise RecordError(str(key), f"expected one of {', '.join(known)}, got unknown field {str(key)!r}")
    for key in REQUIRED_FIELDS:
        if key not in obj:
            raise RecordError(key, "expected a value, got nothing (missing)")
    t_s = _number("t_s", obj["t_s"], lo=0.0, what="a time in seconds >= 0")
    label, intent = _label(obj["label"])
    confidence = _number("confidence", obj["confidence"], lo=0.0, hi=1.0, what="a number in [0, 1]")
    probs = None
    if obj.get("probabilities") is not None:
        p = obj["probabilities"]
        if not isinstance(p, dict):
            raise RecordError("probabilities", f"expected an object {{class: p}}, got {_shown(p)}")
        probs = _probabilities(list(p.items()), lambda name: f"probabilities.{name}")
    source = obj.get("source")
    if source is not None and not isinstance(source, str):
        raise RecordError("source", f"expected a string, got {_shown(source)}")
    return ReplayEntry(
        t_s,
        label,
        intent,
        confidence,
        probs,
        source,
        _optional_number("raw_timestamp", obj.get("raw_timestamp")),
        _optional_number("clock_offset_s", obj.get("clock_offset_s")),
    )


# -- loading ------------------------------------------------------------------------------------------
def _fail(path: str, line: int, field: str, message: str) -> UserError:
    return UserError(f"{path}:{line}: field '{field}': {message}")


def _decode(path: str, data: bytes) -> str:
    nul = data.find(b"\x00")
    if nul >= 0:
        raise _fail(path, data.count(b"\n", 0, nul) + 1, "encoding", "expected UTF-8 text, got binary data (NUL byte)")
    try:
        text = data.decode("utf-8-sig")
    except UnicodeDecodeError as exc:
        raise _fail(
            path,
            data.count(b"\n", 0, exc.start) + 1,
            "encoding",
            f"expected UTF-8 text, got byte 0x{data[exc.start]:02x}",
        ) from None
    for lineno, line in enumerate(text.split("\n"), 1):
        bad = next((c for c in line if (ord(c) < 32 and c not in "\t\r") or ord(c) == 0x7F), None)
        if bad is not None:
            raise _fail(path, lineno, "encoding", f"expected text, got control character 0x{ord(bad):02x}")
    return text


def load(path: str | Path) -> ReplayFile:
    """Read and validate a replay file; UserError `FILE:LINE: field ...` at the first problem."""
    p = str(path)
    try:
        size = Path(p).stat().st_size
        if size > MAX_FILE_BYTES:
            raise UserError(f"{p}: replay file too large ({size} bytes > {MAX_FILE_BYTES})")
        data = Path(p).read_bytes()
    except UserError:
        raise
    except IsADirectoryError:
        raise UserError(f"{p}: replay file is a directory") from None
    except OSError as exc:
        raise UserError(f"{p}: cannot read replay file ({exc.strerror or exc})") from None
    return loads(data, p)


def loads(data: bytes | str, path: str = "<replay>") -> ReplayFile:
    """Validate replay content (bytes or text) named `path` in error messages."""
    text = _decode(path, data if isinstance(data, bytes) else data.encode("utf-8"))
    lines = text.split("\n")
    truncated_end = bool(lines) and lines[-1] != ""
    if not truncated_end and lines:
        lines.pop()  # final newline
    lines = [ln[:-1] if ln.endswith("\r") else ln for ln in lines]
    if not lines or not any(ln.strip() for ln in lines):
        raise _fail(
            path, 1, "header", f"expected {CSV_HEADER!r} (CSV) or {JSONL_HEADER} (JSON Lines), got an empty file"
        )
    first = lines[0].strip()
    if first.startswith("{"):
        return _load_jsonl(path, lines, truncated_end)
    if first.startswith("#"):
        return _load_csv(path, lines)
    raise _fail(path, 1, "header", f"expected {CSV_HEADER!r} (CSV) or {JSONL_HEADER} (JSON Lines), got {_shown(first)}")


def _check_time(path: str, lineno: int, entry: ReplayEntry, prev: float | None, raw: Any) -> None:
    if prev is not None and entry.t_s < prev:
        raise _fail(path, lineno, "t_s", f"expected a time >= {prev!r} (times must not decrease), got {_shown(raw)}")


def _no_commands(path: str, line: int) -> UserError:
    return _fail(path, line, "t_s", "expected at least one command after the header, got none")


def _load_csv(path: str, lines: list[str]) -> ReplayFile:
    m = _CSV_HEADER_RE.match(lines[0].strip())
    if not m:
        raise _fail(path, 1, "header", f"expected {CSV_HEADER!r}, got {_shown(lines[0].strip())}")
    if m.group(1) != str(VERSION):
        raise _fail(path, 1, "version", f"expected v{VERSION}, got v{m.group(1)} (unsupported version)")
    columns: list[str] | None = None
    entries: list[ReplayEntry] = []
    prev: float | None = None
    for lineno, line in enumerate(lines[1:], 2):
        stripped = line.strip()
        if not stripped:
            continue
        if stripped.startswith("#"):
            if _CSV_HEADER_RE.match(stripped) or FORMAT in stripped:
                raise _fail(path, lineno, "header", "expected one format header, got a duplicate header")
            continue  # comment
        try:
            cells = next(csv.reader([line], strict=True))
        except csv.Error as exc:
            raise _fail(path, lineno, "columns", f"expected CSV, got a malformed line ({exc})") from None
        cells = [c.strip() for c in cells]
        if columns is None:
            columns = _csv_columns(path, lineno, cells)
            continue
        if cells[:3] == list(REQUIRED_FIELDS):
            raise _fail(path, lineno, "header", "expected a command, got a duplicate column header")
        if len(cells) < len(columns):
            missing = columns[len(cells)]
            raise _fail(path, lineno, missing, f"expected {len(columns)} columns, got {len(cells)} (truncated line)")
        if len(cells) > len(columns):
            raise _fail(path, lineno, "columns", f"expected {len(columns)} columns, got {len(cells)}")
        row = dict(zip(columns, cells))
        try:
            pairs = [(c[len(PROB_PREFIX) :], row[c]) for c in columns if c.startswith(PROB_PREFIX)]
            filled = [(n, v) for n, v in pairs if v != ""]
            if filled and len(filled) != len(pairs):
                empty = next(PROB_PREFIX + n for n, v in pairs if v == "")
                raise RecordError(empty, "expected a number in [0, 1] (all probability cells or none), got ''")
            record: dict[str, Any] = {k: row[k] for k in REQUIRED_FIELDS}
            for k in OPTIONAL_FIELDS:
                if k in row and row[k] != "":
                    record[k] = row[k]
            entry = parse_record(record)
            if filled:
                probs = _probabilities(filled, lambda name: PROB_PREFIX + name)
                entry = ReplayEntry(
                    entry.t_s,
                    entry.label,
                    entry.intent,
                    entry.confidence,
                    probs,
                    entry.source,
                    entry.raw_timestamp,
                    entry.clock_offset_s,
                )
        except RecordError as exc:
            raise _fail(path, lineno, exc.field, str(exc)) from None
        _check_time(path, lineno, entry, prev, row["t_s"])
        prev = entry.t_s
        entries.append(entry)
    if columns is None:
        raise _fail(path, len(lines) + 1, "columns", f"expected a column header {','.join(REQUIRED_FIELDS)}, got none")
    if not entries:
        raise _no_commands(path, len(lines) + 1)
    return ReplayFile(path, "csv", VERSION, tuple(entries))


def _csv_columns(path: str, lineno: int, cells: list[str]) -> list[str]:
    if cells[:3] != list(REQUIRED_FIELDS):
        raise _fail(
            path,
            lineno,
            "columns",
            f"expected a column header starting '{','.join(REQUIRED_FIELDS)}', got {_shown(','.join(cells))}",
        )
    seen: set[str] = set()
    for c in cells:
        if c in seen:
            raise _fail(path, lineno, "columns", f"expected unique column names, got {c!r} twice")
        seen.add(c)
        if c in REQUIRED_FIELDS or c in OPTIONAL_FIELDS:
            continue
        if c.startswith(PROB_PREFIX) and len(c) > len(PROB_PREFIX):
            continue
        raise _fail(
            path,
            lineno,
            "columns",
            f"expected t_s, label, confidence, p_CLASS, {', '.join(OPTIONAL_FIELDS)}; got unknown column {c!r}",
        )
    return cells


def _load_jsonl(path: str, lines: list[str], truncated_end: bool = False) -> ReplayFile:
    try:
        header = json.loads(lines[0])
    except json.JSONDecodeError:
        raise _fail(path, 1, "header", f"expected {JSONL_HEADER}, got {_shown(lines[0].strip())}") from None
    if not isinstance(header, dict) or header.get("format") != FORMAT:
        got = header.get("format") if isinstance(header, dict) else header
        raise _fail(path, 1, "format", f"expected {FORMAT!r}, got {_shown(got)}")
    version = header.get("version")
    if isinstance(version, bool) or version != VERSION:
        raise _fail(path, 1, "version", f"expected {VERSION}, got {_shown(version)} (unsupported version)")
    entries: list[ReplayEntry] = []
    prev: float | None = None
    for lineno, line in enumerate(lines[1:], 2):
        if not line.strip():
            continue
        try:
            obj = json.loads(line)
        except json.JSONDecodeError as exc:
            cut = exc.pos >= len(line.rstrip()) or (truncated_end and lineno == len(lines))
            what = "a truncated line" if cut else f"invalid JSON ({exc.msg} at column {exc.colno})"
            raise _fail(path, lineno, "json", f"expected one JSON object per line, got {what}") from None
        if isinstance(obj, dict) and "format" in obj:
            raise _fail(path, lineno, "header", "expected one format header, got a duplicate header")
        try:
            entry = parse_record(obj)
        except RecordError as exc:
            raise _fail(path, lineno, exc.field, str(exc)) from None
        _check_time(path, lineno, entry, prev, obj["t_s"])
        prev = entry.t_s
        entries.append(entry)
    if not entries:
        raise _no_commands(path, len(lines) + 1)
    return ReplayFile(path, "jsonl", VERSION, tuple(entries))
