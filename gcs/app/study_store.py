"""A study's results file: one row per flight, appended as flights finish, keyed by the flight's id.

Owns: `flights.csv` in the study's directory — the columns (`COLUMNS`: what was flown, then what came of
it), appending a row (flushed and fsynced, so a killed study loses at most the flight in the air), reading
it back for a resume (a last line cut short by SIGKILL is dropped, so that flight is flown again), the final
rewrite in study order (atomic: written aside and renamed), and its Parquet copy (`flights.parquet`, pyarrow).
Floats are written with `repr` (they read back bit for bit), so two runs of the same study write the same file
whatever the executor, the number of jobs and the interruptions.
Must not: fly, or decide what a result means (gcs.app.study_report does).
"""

from __future__ import annotations

import csv
import io
import math
import os
from collections.abc import Iterable, Mapping
from pathlib import Path
from typing import Any

from gcs.app.study_spec import CONDITION_COLUMNS
from gcs.core.errors import UserError

RESULTS_FILE = "flights.csv"
PARQUET_FILE = "flights.parquet"

# name -> type (float, int, bool, str): what came of a flight (gcs.app.experiment.fly_one's record)
RESULT_TYPES: dict[str, type] = {
    "completed": bool,
    "flight_completed": bool,
    "exit_reason": str,
    "duration_s": float,
    "rms_cross_track_m": float,
    "max_cross_track_m": float,
    "rms_altitude_error_m": float,
    "vehicle_progress_m": float,
    "lap_time_s": float,
    "bci_commands_received": int,
    "bci_authority_fraction": float,
    "switches": int,
    "switches_per_min": float,
    "observed_accuracy": float,
    "itr_bits_per_min": float,
    "setpoints_sent": int,
    "stale_holds": int,
    "fence_clamps": int,
    "landing": str,
    "error": str,  # a flight that raised: the exception, one line (the study goes on); else empty
}
CONDITION_TYPES: dict[str, type] = {
    "arm": str,
    "control": str,
    "params": str,
    "trial": int,
    "seed": int,
    "accuracy": float,
    "period_s": float,
    "latency_s": float,
    "confusion": str,
    "track": str,
    "speed_m_s": float,
    "altitude_m": float,
    "laps": int,
    "wind_m_s": float,
    "wind_to_deg": float,
    "gust_m_s": float,
    "autopilot": str,
}
assert tuple(CONDITION_TYPES) == CONDITION_COLUMNS
TYPES: dict[str, type] = {"flight_id": str, **CONDITION_TYPES, **RESULT_TYPES}
COLUMNS: tuple[str, ...] = tuple(TYPES)


def result_fields(record: Mapping[str, Any]) -> dict[str, Any]:
    """The result columns of a flight's record (`fly_one`'s dict), typed."""
    return {name: _typed(record.get(name), kind) for name, kind in RESULT_TYPES.items()}


def typed_row(row: Mapping[str, Any]) -> dict[str, Any]:
    """A row as it reads back from the file (an empty text is None), so a row of this run and a resumed
    one compare equal."""
    return {c: _typed(row.get(c), TYPES[c]) for c in COLUMNS}


def _typed(value: Any, kind: type) -> Any:
    if value is None or value == "":
        return None
    if kind is float:
        return float(value)
    if kind is int:
        return int(value)
    if kind is bool:
        return bool(value)
    return str(value)


def _cell(value: Any) -> str:
    if value is None:
        return ""
    if isinstance(value, bool):
        return "true" if value else "false"
    if isinstance(value, float):
        return repr(value)
    return str(value)


def _parse(text: str, kind: type) -> Any:
    if text == "":
        return None  # as written: a missing value (an empty text is one too)
    if kind is float:
        return float(text)
    if kind is int:
        return int(text)
    if kind is bool:
        return text == "true"
    return text


def _line(row: Mapping[str, Any]) -> str:
    buf = io.StringIO()
    csv.writer(buf, lineterminator="\n").writerow([_cell(row.get(c)) for c in COLUMNS])
    return buf.getvalue()


class ResultStore:
    """The study directory's `flights.csv`: `done` (id → row) read at open, `append(row)` as flights finish."""

    def __init__(self, out: Path) -> None:
        self.out = out
        self.path = out / RESULTS_FILE
        self.done: dict[str, dict[str, Any]] = {}
        self._file: io.TextIOWrapper | None = None

    def open(self) -> ResultStore:
        try:
            self.out.mkdir(parents=True, exist_ok=True)
        except OSError as exc:
            raise UserError(f"--out {self.out}: cannot create the directory ({exc.strerror})") from None
        if self.path.exists():
            self.read()
        self._file = open(self.path, "a", encoding="utf-8", newline="")  # noqa: SIM115 - closed by close()
        if self._file.tell() == 0:
            self._file.write(_line(dict(zip(COLUMNS, COLUMNS))))
            self._sync()
        return self

    def read(self) -> None:
        """`done` from the file (a last row cut short by a kill is dropped from it)."""
        raw = self.path.read_bytes()
        if raw and not raw.endswith(b"\n"):  # the row being written when the study was killed: drop it
            raw = raw[: raw.rfind(b"\n") + 1]
            with open(self.path, "r+b") as f:
                f.truncate(len(raw))
        if not raw:
            return
        reader = csv.reader(io.StringIO(raw.decode("utf-8")))
        header = next(reader)
        if tuple(header) != COLUMNS:
            raise UserError(
                f"{self.path}: its columns are not this version's (written by another brainpilot?); "
                "use a new --out directory"
            )
        for n, cells in enumerate(reader, start=2):
            if len(cells) != len(COLUMNS):
                raise UserError(f"{self.path}:{n}: expected {len(COLUMNS)} columns, found {len(cells)}")
            row = {c: _parse(v, TYPES[c]) for c, v in zip(COLUMNS, cells)}
            self.done[row["flight_id"]] = row

    def _sync(self) -> None:
        assert self._file is not None
        self._file.flush()
        os.fsync(self._file.fileno())

    def append(self, row: Mapping[str, Any]) -> None:
        assert self._file is not None
        if row["flight_id"] in self.done:
            return  # never twice (a task the cluster ran again after losing a worker)
        self._file.write(_line(row))
        self._sync()
        self.done[row["flight_id"]] = typed_row(row)

    def close(self) -> None:
        if self._file is not None:
            self._file.close()
            self._file = None

    def rewrite(self, order: Iterable[str]) -> list[dict[str, Any]]:
        """Rewrite the file in study order (`order`: flight ids; rows of flights no longer in the study
        follow in the order they were flown), atomically; returns the rows of `order`."""
        self.close()
        order = list(order)
        wanted = set(order)
        rows = [self.done[i] for i in order if i in self.done]
        rest = [r for i, r in self.done.items() if i not in wanted]
        tmp = self.path.with_name(self.path.name + ".tmp")
        with open(tmp, "w", encoding="utf-8", newline="") as f:
            f.write(_line(dict(zip(COLUMNS, COLUMNS))))
            for r in (*rows, *rest):
                f.write(_line(r))
            f.flush()
            os.fsync(f.fileno())
        os.replace(tmp, self.path)
        return rows


def write_parquet(rows: list[dict[str, Any]], path: Path) -> None:
    """The rows as one Parquet file (typed columns; a missing number is null)."""
    import pyarrow as pa
    import pyarrow.parquet as pq

    arrow = {float: pa.float64(), int: pa.int64(), bool: pa.bool_(), str: pa.string()}
    schema = pa.schema([(c, arrow[TYPES[c]]) for c in COLUMNS])
    columns = {
        c: [None if isinstance(r.get(c), float) and math.isnan(r[c]) else r.get(c) for r in rows] for c in COLUMNS
    }
    pq.write_table(pa.table(columns, schema=schema), path)
