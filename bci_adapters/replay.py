"""Replay files in and out: the paced `ReplayAdapter`, the `ReplayWriter` behind `brainpilot fly --record FILE`
and `python -m bci_adapters.replay FILE...` (validate files).

Owns: playback (spec `replay:PATH[,speed=X][,loop]`; it only sleeps on the running loop's clock, so it runs at
1x live and at any speed on `gcs.core.clock`'s scaled or virtual loops), recording a live session in the
format, and the validating command line. The format and its strict loader are `bci_adapters.replay_format`;
its public names are importable from here too.
Must not: read any clock but the running loop's, or parse the format itself.
"""

from __future__ import annotations

import asyncio
import contextlib
import io
import json
import logging
import math
import sys
from collections.abc import AsyncIterator
from pathlib import Path
from typing import Any, Self

from gcs.core.errors import UserError
from gcs.core.types import BciCommand

from .base import AdapterContext, parse_kv
from .replay_format import (
    CSV_HEADER,
    FORMAT,
    JSONL_HEADER,
    MAX_FILE_BYTES,
    OPTIONAL_FIELDS,
    PROB_PREFIX,
    PROB_SUM_TOLERANCE,
    REQUIRED_FIELDS,
    VERSION,
    RecordError,
    ReplayEntry,
    ReplayFile,
    load,
    loads,
    parse_record,
)

log = logging.getLogger(__name__)

__all__ = [
    "CSV_HEADER",
    "FORMAT",
    "JSONL_HEADER",
    "MAX_FILE_BYTES",
    "OPTIONAL_FIELDS",
    "PROB_PREFIX",
    "PROB_SUM_TOLERANCE",
    "REQUIRED_FIELDS",
    "VERSION",
    "RecordError",
    "ReplayAdapter",
    "ReplayEntry",
    "ReplayFile",
    "ReplayWriter",
    "kind_for",
    "load",
    "loads",
    "main",
    "parse_record",
]


# -- playback -------------------------------------------------------------------------------------------
def _positive(text: str) -> float:
    x = float(text)
    if not (math.isfinite(x) and x > 0):
        raise ValueError("expected a number > 0")
    return x


class ReplayAdapter:
    """Plays a validated replay file paced by the session clock. Spec: `replay:PATH[,speed=X][,loop]`."""

    name = "replay"

    def __init__(self, replay: ReplayFile, *, speed: float = 1.0, loop: bool = False) -> None:
        self.replay = replay
        self.speed = float(speed)
        self.loop = bool(loop)
        self.commands_sent = 0

    @classmethod
    def from_spec(cls, args: str, context: AdapterContext | None = None) -> Self:
        parts = [p.strip() for p in args.split(",")] if args else []
        path = None
        rest = []
        for part in parts:
            if path is None and part and "=" not in part and part != "loop":
                path = part
            else:
                rest.append(part)
        opts = parse_kv(",".join(rest), "replay", {"speed": _positive, "path": str}, flags=frozenset({"loop"}))
        path = opts.get("path", path)
        if not path:
            raise UserError("--bci replay: expected replay:PATH[,speed=X][,loop]")
        return cls(load(path), speed=opts.get("speed", 1.0), loop=opts.get("loop", False))

    async def __aenter__(self) -> Self:
        return self

    async def __aexit__(self, *exc: object) -> None:
        return None

    def period_s(self) -> float:
        """Length of one pass when looping: last time plus one mean interval (1 s for one command)."""
        ts = [e.t_s for e in self.replay.entries]
        gap = (ts[-1] - ts[0]) / (len(ts) - 1) if len(ts) > 1 else 0.0
        return ts[-1] + (gap if gap > 0 else 1.0)

    async def commands(self) -> AsyncIterator[BciCommand]:
        loop = asyncio.get_running_loop()
        t0 = loop.time()
        offset = 0.0
        while True:
            for e in self.replay.entries:
                target = t0 + (offset + e.t_s) / self.speed
                delay = target - loop.time()
                if delay > 0:
                    await asyncio.sleep(delay)
                self.commands_sent += 1
                yield BciCommand(
                    t_s=loop.time(),
                    intent=e.intent,
                    confidence=e.confidence,
                    source=self.name,
                    label=e.label,
                    probabilities=e.probabilities,
                    raw_timestamp=e.t_s,
                    clock_offset_s=t0 + offset / self.speed,
                )
            if not self.loop:
                return
            offset += self.period_s()


# -- recording ------------------------------------------------------------------------------------------
def kind_for(path: str | Path) -> str:
    suffix = Path(path).suffix.lower()
    if suffix == ".csv":
        return "csv"
    if suffix in (".jsonl", ".ndjson", ".json"):
        return "jsonl"
    raise UserError(f"--record {path}: expected a .csv or .jsonl file name")


class ReplayWriter:
    """Writes live commands in the replay format so the session replays exactly.

    `t_s` is written relative to `t0_s` (default: the running loop's time at `open()`, else the first
    command), clamped to be >= 0 and non-decreasing (arrival order is what the pipeline saw). Labels are
    written as the canonical intent name, so any adapter's custom labels replay as the same intents. CSV
    takes its probability columns from the first command; use JSON Lines if the class set changes.
    """

    def __init__(self, path: str | Path, *, kind: str | None = None, t0_s: float | None = None) -> None:
        self.path = str(path)
        self.kind = kind or kind_for(path)
        if self.kind not in ("csv", "jsonl"):
            raise UserError(f"--record {path}: unknown format {self.kind!r} (csv or jsonl)")
        self.t0_s = t0_s
        self._file: io.TextIOBase | None = None
        self._classes: tuple[str, ...] | None = None
        self._has_extra = False
        self._last_t = 0.0
        self.written = 0
        self.failed: str | None = None  # why the recording stopped (a full disk), None while it is written

    def open(self) -> Self:
        try:
            self._file = open(self.path, "w", encoding="utf-8", newline="")  # noqa: SIM115 - closed in close()
        except OSError as exc:
            raise UserError(f"--record {self.path}: cannot write ({exc.strerror or exc})") from None
        if self.t0_s is None:
            try:
                self.t0_s = asyncio.get_running_loop().time()
            except RuntimeError:
                pass
        self._file.write((CSV_HEADER if self.kind == "csv" else JSONL_HEADER) + "\n")
        return self

    def __enter__(self) -> Self:
        return self.open() if self._file is None else self

    def __exit__(self, *exc: object) -> None:
        self.close()

    def close(self) -> None:
        if self._file is not None:
            try:
                if self.kind == "csv" and self._classes is None:
                    self._file.write(",".join(REQUIRED_FIELDS) + "\n")  # keep an empty recording well-formed
                self._file.close()
            except OSError as exc:
                log.warning("--record %s: close failed (%s)", self.path, exc.strerror or exc)
            self._file = None

    def write(self, cmd: BciCommand) -> None:
        """One record, flushed at once (a killed process loses none that were written). A failed write (a full
        disk) is one warning; the recording ends there, what is on disk stays readable, the flight goes on."""
        if self.failed is not None:
            return
        if self._file is None:
            self.open()
        assert self._file is not None
        try:
            self._write(cmd)
        except OSError as exc:
            self.failed = exc.strerror or str(exc)
            log.warning("--record %s: write failed (%s): the recording ends here", self.path, self.failed)
            with contextlib.suppress(OSError):
                self._file.close()
            self._file = None

    def _write(self, cmd: BciCommand) -> None:
        assert self._file is not None
        if self.t0_s is None:
            self.t0_s = cmd.t_s
        t = max(cmd.t_s - self.t0_s, self._last_t, 0.0)
        self._last_t = t
        if self.kind == "jsonl":
            rec: dict[str, Any] = {"t_s": t, "label": cmd.intent.value, "confidence": float(cmd.confidence)}
            if cmd.probabilities:
                rec["probabilities"] = {name: float(p) for name, p in cmd.probabilities}
            rec["source"] = cmd.source
            if cmd.raw_timestamp is not None:
                rec["raw_timestamp"] = float(cmd.raw_timestamp)
            if cmd.clock_offset_s is not None:
                rec["clock_offset_s"] = float(cmd.clock_offset_s)
            self._file.write(json.dumps(rec) + "\n")
        else:
            if self._classes is None:
                self._classes = tuple(name for name, _ in cmd.probabilities or ())
                cols = [*REQUIRED_FIELDS, *(PROB_PREFIX + c for c in self._classes), *OPTIONAL_FIELDS]
                self._file.write(",".join(cols) + "\n")
            probs = dict(cmd.probabilities or ())
            if probs and set(probs) != set(self._classes):
                probs = {}  # class set changed: CSV cannot hold it (see docstring)
            cells = [repr(t), cmd.intent.value, repr(float(cmd.confidence))]
            cells += [repr(float(probs[c])) if probs else "" for c in self._classes]
            cells += [
                cmd.source.replace(",", "_"),
                "" if cmd.raw_timestamp is None else repr(float(cmd.raw_timestamp)),
                "" if cmd.clock_offset_s is None else repr(float(cmd.clock_offset_s)),
            ]
            self._file.write(",".join(cells) + "\n")
        self._file.flush()
        self.written += 1

    async def tap(self, commands: AsyncIterator[BciCommand]) -> AsyncIterator[BciCommand]:
        """Pass `commands` through unchanged, writing each one."""
        if self._file is None:
            self.open()
        async for cmd in commands:
            self.write(cmd)
            yield cmd


def convert(argv: list[str]) -> int:
    """`python -m bci_adapters.replay convert FILE.xdf [--stream NAME] [--out FILE]`: one stream of an XDF
    recording → our replay format (JSON Lines, or CSV by the suffix of --out; default FILE.jsonl)."""
    import argparse

    from .xdf import load_xdf

    parser = argparse.ArgumentParser(prog="python -m bci_adapters.replay convert")
    parser.add_argument("xdf", metavar="FILE.xdf")
    parser.add_argument("--stream", metavar="NAME", help="the stream to convert (default: the only decoder stream)")
    parser.add_argument("--out", metavar="FILE", help="where to write (.jsonl or .csv; default FILE.jsonl)")
    args = parser.parse_args(argv)
    out = args.out or str(Path(args.xdf).with_suffix(".jsonl"))
    try:
        rf = load_xdf(args.xdf, args.stream)
        with ReplayWriter(out, t0_s=0.0) as writer:
            for e in rf.entries:
                writer.write(
                    BciCommand(e.t_s, e.intent, e.confidence, "xdf", label=e.label, probabilities=e.probabilities)
                )
        load(out)  # what we wrote reads back under the replay format's own rules
    except UserError as exc:
        print(f"error: {exc}", file=sys.stderr)
        return 2
    print(f"{out}: {len(rf.entries)} commands over {rf.entries[-1].t_s:g} s from {args.xdf}")
    return 0


def main(argv: list[str] | None = None) -> int:
    """`python -m bci_adapters.replay FILE...`: validate replay files (exit 2 with one line on the first error);
    `... convert FILE.xdf`: see `convert`."""
    argv = sys.argv[1:] if argv is None else argv
    if not argv:
        print("usage: python -m bci_adapters.replay FILE... | convert FILE.xdf [--stream NAME] [--out FILE]")
        return 2
    if argv[0] == "convert":
        return convert(argv[1:])
    for path in argv:
        try:
            rf = load(path)
        except UserError as exc:
            print(f"error: {exc}", file=sys.stderr)
            return 2
        print(f"{path}: ok, {rf.kind} v{rf.version}, {len(rf.entries)} commands over {rf.entries[-1].t_s:g} s")
    return 0


if __name__ == "__main__":
    sys.exit(main())
