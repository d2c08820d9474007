"""Where a Rerun recording goes: `RerunMode` (spawn / connect / save, '+'-joined) and its parsing.

Owns: the `--rerun` syntax, the demo's default (always save; spawn a viewer when a display exists) and how long
the writer batches rows for each kind of destination. Must not: import rerun.
"""

from __future__ import annotations

import re
from collections.abc import Mapping
from dataclasses import dataclass

from gcs.core.errors import UserError

DEFAULT_CONNECT_URL = "rerun+http://127.0.0.1:9876/proxy"
# temporal rows are batched and sent with `send_columns` every flush period (each send costs ~0.3-0.5 ms of
# CPU whatever its row count, so fewer, longer batches are cheaper)
LIVE_FLUSH_PERIOD_S = 0.5  # a viewer is attached (spawn/connect): it lags by up to this
FILE_FLUSH_PERIOD_S = 2.0  # save=FILE only: nobody watches live


@dataclass(frozen=True, slots=True)
class RerunMode:
    """Where the recording goes: any combination of a spawned viewer, a viewer URL and a file."""

    spawn: bool = False
    connect_url: str | None = None
    save_path: str | None = None

    @property
    def enabled(self) -> bool:
        return self.spawn or self.connect_url is not None or self.save_path is not None

    def __str__(self) -> str:
        parts = (
            (["spawn"] if self.spawn else [])
            + ([f"connect={self.connect_url}"] if self.connect_url else [])
            + ([f"save={self.save_path}"] if self.save_path else [])
        )
        return "+".join(parts) or "off"


def parse_rerun_mode(text: str, flag: str = "--rerun") -> RerunMode:
    """Parse `spawn | connect[=URL] | save=FILE | off`, or several joined by '+' (e.g. `spawn+save=a.rrd`).

    Raises UserError naming `flag` and the bad part.
    """
    text = (text or "").strip()
    if text in ("", "off", "none"):
        return RerunMode()
    spawn, url, path = False, None, None
    # '+' joins modes, but URLs contain it too (rerun+http://…): split only before a mode keyword
    for part in re.split(r"\+(?=(?:spawn|connect|save|off)\b)", text):
        key, _, value = part.strip().partition("=")
        key = key.strip()
        if key == "spawn" and not value:
            spawn = True
        elif key == "connect":
            url = value.strip() or DEFAULT_CONNECT_URL
            if "://" not in url:
                raise UserError(f"{flag}: connect URL must look like {DEFAULT_CONNECT_URL}, got {url!r}")
        elif key == "save":
            if not value.strip():
                raise UserError(f"{flag}: save needs a file name, e.g. save=flight.rrd")
            path = value.strip()
        elif key == "off":
            raise UserError(f"{flag}: 'off' cannot be combined with other modes ({text!r})")
        else:
            raise UserError(f"{flag}: expected spawn, connect[=URL], save=FILE or off, got {part.strip()!r}")
    return RerunMode(spawn=spawn, connect_url=url, save_path=path)


def default_flush_period_s(mode: RerunMode) -> float:
    """How long the sink's worker batches rows: a viewer shows them late by up to this; a file has no live reader."""
    return LIVE_FLUSH_PERIOD_S if (mode.spawn or mode.connect_url is not None) else FILE_FLUSH_PERIOD_S


def display_available(environ: Mapping[str, str] | None = None) -> bool:
    """True when a GUI viewer could open (X11/Wayland display set, or macOS/Windows)."""
    import os
    import sys

    env = os.environ if environ is None else environ
    if sys.platform in ("darwin", "win32"):
        return True
    return bool(env.get("DISPLAY") or env.get("WAYLAND_DISPLAY"))


def demo_mode(save_path: str = "demo.rrd", environ: Mapping[str, str] | None = None) -> RerunMode:
    """What `brainpilot demo` uses by default: always save; also spawn a viewer when a display exists."""
    return RerunMode(spawn=display_available(environ), save_path=save_path)
