"""The Rerun sink's worker thread: the only code that calls rerun.

Owns: one explicit `rerun.RecordingStream` (never rerun's global one) and its sinks (spawning a viewer or
connecting can take seconds, so it happens here), and the batching: the thread is not woken per row; it wakes
every `flush_period_s` (at once on close or when the queue passes half full), collects the temporal rows of
each entity (scalars, poses, points, arrows, text) and sends them with one columnar `send_columns` call on
both timelines; static items and line strips are logged one by one, and a batch that fails to convert falls
back to row by row. Every error is handed to `note_error` (logged once per kind, counted).
Must not: be called from the event loop, or raise out of the thread.
"""

from __future__ import annotations

import collections
import contextlib
import logging
import threading
from collections.abc import Callable
from pathlib import Path
from typing import Any

import numpy as np

from gcs.core.extras import OPTIONAL
from gcs.sinks.rerun.layout import COLORS, SESSION_TIMELINE, VEHICLE_TIMELINE, build_blueprint
from gcs.sinks.rerun.mode import RerunMode, display_available

log = logging.getLogger(__name__)

COLUMNAR_KINDS = frozenset({"scalar", "pose", "points", "arrow", "text"})


def viewer_executable() -> str | None:
    """The `rerun` viewer next to this interpreter (a venv's bin/ is often not on PATH), else PATH's."""
    import shutil
    import sys

    found = shutil.which("rerun")
    if found:
        return found
    for name in ("rerun", "rerun.exe"):
        candidate = Path(sys.executable).parent / name
        if candidate.exists():
            return str(candidate)
    return None


class RecordingWriter:
    """Drains `queue` (items `(t_vehicle, t_session, entity, kind, payload)`, t_vehicle None = static) into
    one recording. Run `run()` as a thread; set `closing` and `wake` to finish (it drains first). `failed`:
    the recording could not be opened (the sink then stops queueing)."""

    def __init__(
        self,
        mode: RerunMode,
        application_id: str,
        recording_id: str | None,
        send_blueprint: bool,
        spawn_port: int,
        queue: collections.deque,
        wake: threading.Event,
        flush_period_s: float,
        note_error: Callable[[str], None],
    ) -> None:
        self.mode = mode
        self.application_id = application_id
        self.recording_id = recording_id
        self.send_blueprint = send_blueprint
        self.spawn_port = spawn_port
        self.queue = queue
        self.wake = wake
        self.flush_period_s = flush_period_s
        self.note_error = note_error
        self.closing = False
        self.failed = False
        self._worker_time: tuple[float, float] | None = None

    def _open(self) -> Any:
        import rerun as rr

        rec = rr.RecordingStream(self.application_id, recording_id=self.recording_id)
        rec.set_log_time_enabled(False)  # vehicle_time/session_time are our timelines, not wall time
        blueprint = build_blueprint() if self.send_blueprint else None
        sinks: list[Any] = []
        if self.mode.spawn and not display_available():
            # the viewer would exit at once ("neither WAYLAND_DISPLAY nor DISPLAY is set") after rerun waited
            # seconds for it, and the gRPC sink would then retry an absent viewer: don't try
            log.warning(
                "rerun: no display, so no viewer is spawned%s",
                f"; the recording goes to {self.mode.save_path}" if self.mode.save_path else "",
            )
        elif self.mode.spawn:
            try:
                # `recording=rec`: spawn() is a no-op for a disabled *global* recording, which we never use
                rr.spawn(
                    port=self.spawn_port,
                    connect=False,
                    hide_welcome_screen=True,
                    executable_path=viewer_executable(),
                    recording=rec,
                )
                sinks.append(rr.GrpcSink(f"rerun+http://127.0.0.1:{self.spawn_port}/proxy"))
            except Exception as exc:  # noqa: BLE001 - no viewer is not a flight failure
                log.warning("rerun: could not spawn a viewer (%s); continuing without it", exc)
        if self.mode.connect_url:
            sinks.append(rr.GrpcSink(self.mode.connect_url))
        if self.mode.save_path:
            Path(self.mode.save_path).parent.mkdir(parents=True, exist_ok=True)
            sinks.append(rr.FileSink(self.mode.save_path))
        if not sinks:
            raise RuntimeError("no rerun sink could be opened")
        rec.set_sinks(*sinks, default_blueprint=blueprint)
        rec.log("world", rr.ViewCoordinates.FRD, static=True)  # NED: x north, y east, z down
        return rec

    def run(self) -> None:
        """The thread: open the recording, then every flush period take what was queued and send it."""
        try:
            rec = self._open()
        except ImportError as exc:  # rerun-sdk missing or broken (RerunSink checks first): one line, no traceback
            log.warning("rerun sink: off, rerun does not import (%s); %s", exc, OPTIONAL["rerun"].install)
            self.failed = True
            return
        except Exception:  # noqa: BLE001 - no viewer/file: the sink is off, the flight goes on (counted)
            self.note_error("open")
            self.failed = True
            return
        import rerun as rr

        batches: dict[str, Batch] = {}
        try:
            while True:
                # a timed wait, not a wake per row: callers set the event only on close or at the high-water mark
                self.wake.wait(self.flush_period_s)
                self.wake.clear()
                closing = self.closing
                queue = self.queue
                for _ in range(len(queue)):
                    item = queue.popleft()
                    try:
                        self._take(rr, rec, item, batches)
                    except Exception:  # noqa: BLE001 - one bad row is counted, the rest are sent
                        self.note_error(f"write {item[3]}")
                self._flush_batches(rr, rec, batches)
                if closing and not queue:
                    break
        finally:
            with contextlib.suppress(Exception):
                self._flush_batches(rr, rec, batches)
            try:
                rec.flush(timeout_sec=5.0)
            except Exception:  # noqa: BLE001 - an unreachable viewer must not lose the file
                self.note_error("flush")
            with contextlib.suppress(Exception):
                rec.disconnect()

    def _take(self, rr: Any, rec: Any, item: tuple, batches: dict[str, Batch]) -> None:
        """Append a temporal row of a columnar kind to its entity's batch; log anything else at once."""
        t_vehicle, t_session, entity, kind, payload = item
        if t_vehicle is not None and kind in COLUMNAR_KINDS:
            batch = batches.get(entity)
            if batch is None or batch.kind != kind:
                if batch is not None:  # an entity that changed kind: keep its rows, in order
                    self._flush_entity(rr, rec, entity, batches.pop(entity), None)
                batch = batches[entity] = Batch(kind)
            batch.t_vehicle.append(t_vehicle)
            batch.t_session.append(t_session)
            batch.payloads.append(payload)
            return
        self._write(rr, rec, item)

    def _flush_batches(self, rr: Any, rec: Any, batches: dict[str, Batch]) -> None:
        # entities logged by one call (velocity n/e/d, kp/ki/kd, …) share their timestamps: build each
        # distinct pair of time columns once per flush (new arrow arrays are the costly part of a send)
        time_columns: dict[tuple, list] = {}
        for entity, batch in list(batches.items()):
            del batches[entity]
            self._flush_entity(rr, rec, entity, batch, time_columns)

    def _flush_entity(
        self, rr: Any, rec: Any, entity: str, batch: Batch, time_columns: dict[tuple, list] | None
    ) -> None:
        try:
            self._flush_one(rr, rec, entity, batch, time_columns)
        except Exception:  # noqa: BLE001 - one bad row must not cost the batch: fall back to row by row
            self.note_error(f"write {batch.kind}")
            for t_vehicle, t_session, payload in zip(batch.t_vehicle, batch.t_session, batch.payloads):
                try:
                    self._write(rr, rec, (t_vehicle, t_session, entity, batch.kind, payload))
                except Exception:  # noqa: BLE001 - one bad row is counted, the rest are sent
                    self.note_error(f"write {batch.kind}")

    @staticmethod
    def _flush_one(rr: Any, rec: Any, entity: str, batch: Batch, time_columns: dict[tuple, list] | None = None) -> None:
        """One `send_columns` call for all rows of one entity, stamped on both timelines."""
        n = len(batch.payloads)
        if n == 0:
            return
        key = (tuple(batch.t_vehicle), tuple(batch.t_session))
        indexes = time_columns.get(key) if time_columns is not None else None
        if indexes is None:
            indexes = [
                rr.TimeColumn(
                    name,
                    duration=np.rint(np.asarray(ts, dtype=np.float64) * 1e9).astype(np.int64).astype("timedelta64[ns]"),
                )
                for name, ts in ((VEHICLE_TIMELINE, key[0]), (SESSION_TIMELINE, key[1]))
            ]
            if time_columns is not None:
                time_columns[key] = indexes
        kind, payloads = batch.kind, batch.payloads
        if kind == "scalar":
            values = [p[0] for p in payloads]
            if all(isinstance(v, float) for v in values):
                columns = rr.Scalars.columns(scalars=np.asarray(values, dtype=np.float64))
            else:  # rows of several series (gains: one per axis)
                rows = [list(v) if isinstance(v, (list, tuple)) else [float(v)] for v in values]
                flat = np.asarray([x for row in rows for x in row], dtype=np.float64)
                columns = rr.Scalars.columns(scalars=flat).partition([len(row) for row in rows])
        elif kind == "pose":
            columns = rr.Transform3D.columns(
                translation=np.asarray([p[0] for p in payloads], dtype=np.float32),
                quaternion=np.asarray([p[1] for p in payloads], dtype=np.float32),
            )
        elif kind == "points":
            # each row holds one or more points; colour and radius repeat per point
            counts = [len(p[0]) for p in payloads]
            positions = np.asarray([pt for p in payloads for pt in p[0]], dtype=np.float32).reshape(-1, 3)
            colors = np.asarray([p[1] for p in payloads for _ in p[0]], dtype=np.uint8).reshape(-1, 3)
            radii = np.asarray([p[2] for p in payloads for _ in p[0]], dtype=np.float32)
            columns = rr.Points3D.columns(positions=positions, colors=colors, radii=radii).partition(counts)
        elif kind == "arrow":
            columns = rr.Arrows3D.columns(
                origins=np.asarray([p[0] for p in payloads], dtype=np.float32),
                vectors=np.asarray([p[1] for p in payloads], dtype=np.float32),
                colors=np.tile(np.asarray(COLORS["setpoint"], dtype=np.uint8), (n, 1)),
                radii=np.full(n, 0.05, dtype=np.float32),
            )
        elif kind == "text":
            columns = rr.TextLog.columns(text=[p[0] for p in payloads], level=[p[1] for p in payloads])
        else:
            raise ValueError(f"unknown columnar kind {kind!r}")
        rec.send_columns(entity, indexes=indexes, columns=columns)

    def _write(self, rr: Any, rec: Any, item: tuple) -> None:
        """Log one row with `rec.log` (static items and the rare kinds that are not batched)."""
        t_vehicle, t_session, entity, kind, payload = item
        static = t_vehicle is None
        if not static and (t_vehicle, t_session) != self._worker_time:
            # the timeline is per-thread state of the recording and only this thread logs: set it on change
            rec.set_time(VEHICLE_TIMELINE, duration=t_vehicle)
            rec.set_time(SESSION_TIMELINE, duration=t_session)
            self._worker_time = (t_vehicle, t_session)
        if kind == "scalar":
            rec.log(entity, rr.Scalars(payload[0]))
        elif kind == "series_style":
            name, color = payload
            rec.log(
                entity,
                rr.SeriesLines(names=name, colors=color) if color is not None else rr.SeriesLines(names=name),
                static=True,
            )
        elif kind == "pose":
            pos, quat = payload
            rec.log(entity, rr.Transform3D(translation=pos, quaternion=rr.Quaternion(xyzw=quat)), static=static)
        elif kind == "strips":
            strips, color, radius, labels = payload
            rec.log(entity, rr.LineStrips3D(strips, colors=color, radii=radius, labels=labels), static=static)
        elif kind == "points":
            pts, color, radius = payload
            rec.log(entity, rr.Points3D(pts, colors=color, radii=radius), static=static)
        elif kind == "arrow":
            origin, vec = payload
            rec.log(
                entity,
                rr.Arrows3D(origins=[origin], vectors=[vec], colors=COLORS["setpoint"], radii=0.05),
                static=static,
            )
        elif kind == "text":
            text, level = payload
            rec.log(entity, rr.TextLog(text, level=level), static=static)
        elif kind == "glyph":
            glyph = payload[0]
            rec.log(f"{entity}/arms", rr.LineStrips3D(glyph["arms"], colors=COLORS["arms"], radii=0.03), static=True)
            rec.log(
                f"{entity}/rotors", rr.LineStrips3D(glyph["rotors"], colors=COLORS["rotors"], radii=0.015), static=True
            )
            rec.log(
                f"{entity}/heading",
                rr.LineStrips3D([glyph["heading"]], colors=COLORS["heading"], radii=0.03),
                static=True,
            )
        else:
            raise ValueError(f"unknown item kind {kind!r}")


class Batch:
    """Temporal rows of one entity waiting for the worker's next `send_columns` (worker thread only)."""

    __slots__ = ("kind", "t_vehicle", "t_session", "payloads")

    def __init__(self, kind: str) -> None:
        self.kind = kind
        self.t_vehicle: list[float] = []
        self.t_session: list[float] = []
        self.payloads: list[tuple] = []
