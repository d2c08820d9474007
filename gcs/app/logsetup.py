"""Logging for every subcommand: `-v/-q` levels and `--log-file FILE`.

Owns: the flags (`add_logging_flags(parser)`) and the root logger's handlers (`setup_logging(args)`).
Console output goes to stderr — through the given rich `Console` when it is a terminal (so log lines
appear above a live `gcs.sinks.status.StatusView` panel drawn on the same console instead of tearing it), as plain
`LEVEL name: message` lines otherwise. `--log-file` always records DEBUG with timestamps, whatever -v/-q.
Must not: configure anything at import time.
"""

from __future__ import annotations

import argparse
import contextlib
import logging
import sys
from pathlib import Path
from typing import Any

from gcs.core.errors import UserError

LEVELS = (logging.ERROR, logging.WARNING, logging.INFO, logging.DEBUG)  # -qq, -q, default, -v
DEFAULT_INDEX = 2
_MARK = "_brainpilot_handler"


def add_logging_flags(parser: argparse.ArgumentParser) -> None:
    """Add `-v/--verbose` (repeatable), `-q/--quiet` (repeatable) and `--log-file FILE`."""
    group = parser.add_argument_group("logging")
    group.add_argument("-v", "--verbose", action="count", default=0, help="more log output (-v: debug)")
    group.add_argument(
        "-q",
        "--quiet",
        action="count",
        default=0,
        help="less log output (-q: warnings and errors only, -qq: errors only)",
    )
    group.add_argument(
        "--log-file", metavar="FILE", default=None, help="also write a DEBUG log with timestamps to FILE"
    )


def level_from_args(args: argparse.Namespace, default: str | int | None = None) -> int:
    """The console level: the config's/default level shifted one step per -v (down) / -q (up)."""
    base = DEFAULT_INDEX
    if default is not None:
        lvl = logging.getLevelName(default.upper()) if isinstance(default, str) else int(default)
        if lvl not in LEVELS:
            raise UserError(f"logging level {default!r}: expected debug, info, warning or error")
        base = LEVELS.index(lvl)
    verbose = int(getattr(args, "verbose", 0) or 0)  # tolerates an older store_true -v (True → 1)
    quiet = int(getattr(args, "quiet", 0) or 0)
    return LEVELS[max(0, min(len(LEVELS) - 1, base + verbose - quiet))]


class _StderrHandler(logging.StreamHandler):
    """A StreamHandler that looks up sys.stderr at every record (pytest/capture/redirects keep working)."""

    def __init__(self) -> None:
        super().__init__(sys.stderr)

    @property
    def stream(self) -> Any:
        return sys.stderr

    @stream.setter
    def stream(self, value: Any) -> None:
        pass


class _FileHandler(logging.FileHandler):
    """The `--log-file` handler: every record is flushed as it is written (a killed process loses none), and a
    failed write (a full disk) is one warning on the console, after which file logging stops; the lines
    already written stay readable and the flight goes on (logging's default would print a traceback per record)."""

    failed: str | None = None

    def emit(self, record: logging.LogRecord) -> None:
        if self.failed is None:
            super().emit(record)

    def handleError(self, record: logging.LogRecord) -> None:
        exc = sys.exc_info()[1]
        if self.failed is not None or not isinstance(exc, OSError):
            super().handleError(record)
            return
        self.failed = exc.strerror or str(exc)
        print(
            f"WARNING brainpilot: --log-file {self.baseFilename}: write failed ({self.failed}): file logging stops",
            file=sys.stderr,
        )
        stream: Any = self.stream
        self.stream = None
        if stream is not None:
            with contextlib.suppress(OSError):
                stream.close()  # what is buffered cannot be written: drop it, keep what is on disk

    def close(self) -> None:
        with contextlib.suppress(OSError):  # a full disk: the last buffered lines are lost, nothing else
            super().close()


def setup_logging(
    args: argparse.Namespace,
    console: Any = None,
    *,
    default_level: str | int | None = None,
    log_file: str | Path | None = None,
) -> int:
    """Install the console (and file) handlers on the root logger; returns the console level.

    `console`: a rich Console shared with the status view (used when it is a terminal). `default_level`:
    e.g. the config's `[logging] level`. `log_file` overrides `args.log_file`. Calling it again replaces
    the handlers it installed before. A log file that cannot be opened is a UserError naming --log-file.
    """
    level = level_from_args(args, default_level)
    root = logging.getLogger()
    for h in list(root.handlers):
        if getattr(h, _MARK, False):
            root.removeHandler(h)
            h.close()
    handler: logging.Handler
    if console is not None and getattr(console, "is_terminal", False):
        from rich.logging import RichHandler

        handler = RichHandler(console=console, show_path=False, rich_tracebacks=False, markup=False)
        handler.setFormatter(logging.Formatter("%(name)s: %(message)s"))
    else:
        handler = _StderrHandler()
        handler.setFormatter(logging.Formatter("%(levelname)s %(name)s: %(message)s"))
    handler.setLevel(level)
    setattr(handler, _MARK, True)
    root.addHandler(handler)
    path = log_file if log_file is not None else getattr(args, "log_file", None)
    root_level = level
    if path:
        try:
            Path(path).parent.mkdir(parents=True, exist_ok=True)
            fh = _FileHandler(path, encoding="utf-8")
        except OSError as exc:
            raise UserError(f"--log-file {path}: cannot open ({exc.strerror})") from None
        fh.setFormatter(logging.Formatter("%(asctime)s %(levelname)s %(name)s: %(message)s"))
        fh.setLevel(logging.DEBUG)
        setattr(fh, _MARK, True)
        root.addHandler(fh)
        root_level = logging.DEBUG
    root.setLevel(root_level)
    return level
