"""Parameter files: MAVProxy / Mission Planner `.parm` and QGroundControl `.params`, read and written.

`.parm`: one `NAME VALUE` per line (a comma also separates, as Mission Planner writes it; `#` starts a comment,
also at the end of a line) — the format `pymavlink.mavparm.MAVParmDict.load` reads. `.params`: QGroundControl's
tab-separated `SYSID COMPID NAME VALUE TYPE` lines (TYPE a MAV_PARAM_TYPE), `#` comment lines. The format is
chosen by the suffix: `.params` is QGroundControl's, anything else `.parm`. A malformed line is a `UserError`
naming FILE:LINE. Owns only the text: no MAVLink.
"""

from __future__ import annotations

import math
import struct
from collections.abc import Iterable
from dataclasses import dataclass
from pathlib import Path

from gcs.core.errors import UserError
from gcs.link.params import INT_TYPES, REAL32, Param

_NAME_MAX = 16  # MAVLink param_id


@dataclass(frozen=True)
class FileParam:
    """One line of a parameter file: `ptype` is None in a `.parm` (it carries no type)."""

    name: str
    value: float
    ptype: int | None
    line: int


def is_qgc(path: str | Path) -> bool:
    return Path(path).suffix.lower() == ".params"


def format_value(value: float, ptype: int | None) -> str:
    """The shortest text that reads back to the same value: integers as integers, REAL32 with the fewest
    digits that give the same float32."""
    if ptype in INT_TYPES or (ptype is None and value.is_integer() and abs(value) < 2**53):
        return str(int(value))
    if not math.isfinite(value):
        return repr(value)
    f32 = struct.unpack("<f", struct.pack("<f", value))[0] if abs(value) < 3.4e38 else value
    for digits in range(1, 18):
        text = f"{value:.{digits}g}"
        if struct.unpack("<f", struct.pack("<f", float(text)))[0] == f32:
            text = repr(float(text))  # no exponent for 750 (not 7.5e+02)
            return text[:-2] if text.endswith(".0") else text
    return repr(value)


def dumps(params: Iterable[Param], *, qgc: bool = False, sysid: int = 1, compid: int = 1, header: str = "") -> str:
    """The file text for `params`, sorted by name (as MAVProxy and QGroundControl write them)."""
    rows = sorted(params, key=lambda p: p.name)
    out: list[str] = []
    if header:
        out.extend(f"# {line}".rstrip() for line in header.splitlines())
    if qgc:
        out.append("# Vehicle-Id Component-Id Name Value Type")
        out.extend(f"{sysid}\t{compid}\t{p.name}\t{format_value(p.value, p.ptype)}\t{p.ptype}" for p in rows)
    else:
        out.extend(f"{p.name:<16} {format_value(p.value, p.ptype)}" for p in rows)
    return "\n".join(out) + "\n"


def save(path: str | Path, params: Iterable[Param], **kwargs: object) -> None:
    try:
        Path(path).write_text(dumps(params, qgc=is_qgc(path), **kwargs))  # type: ignore[arg-type]
    except OSError as exc:
        raise UserError(f"{path}: {exc.strerror or exc}") from None


def loads(text: str, source: str = "<params>", *, qgc: bool = False) -> list[FileParam]:
    """The parameters in a file's text; `UserError("SOURCE:LINE: ...")` on the first malformed line or a name
    given twice."""
    out: list[FileParam] = []
    seen: dict[str, int] = {}
    for lineno, raw in enumerate(text.splitlines(), 1):
        where = f"{source}:{lineno}"
        if qgc:
            line = raw.strip()
            if not line or line.startswith("#"):
                continue
            fields = line.split("\t") if "\t" in line else line.split()
            if len(fields) != 5:
                raise UserError(f"{where}: expected 'SYSID COMPID NAME VALUE TYPE' (tab-separated), got {line!r}")
            name, value_text, type_text = fields[2], fields[3], fields[4]
            try:
                ptype: int | None = int(type_text)
            except ValueError:
                raise UserError(f"{where}: type {type_text!r} is not a MAV_PARAM_TYPE number") from None
            if ptype not in INT_TYPES and ptype not in (REAL32, 10):
                raise UserError(f"{where}: type {type_text!r} is not a MAV_PARAM_TYPE (1..10)")
        else:
            line = raw.split("#", 1)[0].strip().replace(",", " ")
            if not line:
                continue
            fields = line.split()
            if len(fields) != 2:
                raise UserError(f"{where}: expected 'NAME VALUE', got {raw.strip()!r}")
            name, value_text = fields
            ptype = None
        if len(name) > _NAME_MAX or not name.isascii() or not name.isprintable():
            raise UserError(f"{where}: {name!r} is not a parameter name (at most 16 ASCII characters)")
        value = parse_value(value_text, where)
        if name in seen:
            raise UserError(f"{where}: {name} given twice (first on line {seen[name]})")
        seen[name] = lineno
        out.append(FileParam(name, value, ptype, lineno))
    return out


def load(path: str | Path) -> list[FileParam]:
    try:
        text = Path(path).read_text()
    except OSError as exc:
        raise UserError(f"{path}: {exc.strerror or exc}") from None
    except UnicodeDecodeError:
        raise UserError(f"{path}: not a text file") from None
    return loads(text, str(path), qgc=is_qgc(path))


def parse_value(text: str, where: str) -> float:
    """A number as the files write it (also 0x hex, as mavparm reads it)."""
    try:
        value = float(int(text[2:], 16)) if text.lower().startswith("0x") else float(text)
    except ValueError:
        raise UserError(f"{where}: {text!r} is not a number") from None
    if not math.isfinite(value):
        raise UserError(f"{where}: {text!r} is not a finite number")
    return value
