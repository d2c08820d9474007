"""Terminal status for `brainpilot fly`, `experiment` and `demo`: one live panel, or plain periodic lines.

Owns: the operator's at-a-glance view — link (age, loss), the telemetry radio (RSSIs, buffer, errors), mode,
armed, battery, position, authority, the last BCI command with its confidence, cross-track error and geofence
margin — and progress bars.
On a terminal it is a `rich.live.Live` panel refreshed by rich's own thread at <= `refresh_hz` (4 Hz);
when the console is not a terminal (piped, CI, TERM=dumb) it prints one plain line every `plain_period_s`
from a small daemon thread. Either way `update(**fields)` only stores values under a lock: the event
loop never formats, never writes to the terminal and never waits for it.

The screen is paced on the wall clock (`clock`, default `time.monotonic`): it paces a person's eyes, not
the vehicle; nothing here feeds control. `flight_task` reads a flight's topics (`gcs.flight.topics`).
Must not: import flight code beyond its topics, read vehicle state by itself, or raise into the caller (a
broken terminal must not take a flight down).
"""

from __future__ import annotations

import logging
import math
import sys
import threading
import time
from collections.abc import Callable, Coroutine
from typing import Any, cast

try:  # rich is the `tui` extra: without it the view prints plain lines
    from rich.console import Console, Group, RenderableType
    from rich.live import Live
    from rich.panel import Panel
    from rich.progress import BarColumn, MofNCompleteColumn, Progress, TaskID, TextColumn, TimeElapsedColumn
    from rich.table import Table
    from rich.text import Text

    HAVE_RICH = True
except ImportError:  # pragma: no cover - exercised only without the extra
    HAVE_RICH = False
    # stand-ins for rich's names; mypy checks against rich (installed in dev), so these rebind its classes
    Console = Live = Progress = None  # type: ignore[assignment,misc]  # never constructed without rich (HAVE_RICH)
    RenderableType = Any  # type: ignore[misc]  # rich's alias, rebound to Any
    TaskID = int  # type: ignore[assignment,misc]  # rich's NewType over int, rebound to int

from gcs.core.types import Authority, BciCommand, VehicleState
from gcs.flight.topics import FlightFeed

log = logging.getLogger(__name__)

DASH = "—"
LINK_STALE_S = 1.5  # link age shown as LOST beyond this (matches the session's default link timeout)

# fields the panel shows (others passed to update() are kept and shown in the plain line's tail as k=v)
FIELDS = (
    "t_s",
    "link_age_s",
    "link_loss",
    "mode",
    "armed",
    "battery_v",
    "battery_pct",
    "pos_ned_m",
    "vel_ned_m_s",
    "holder",
    "alpha",
    "bci_intent",
    "bci_confidence",
    "bci_age_s",
    "bci_t_s",
    "cross_track_m",
    "altitude_error_m",
    "fence_margin_m",
    "lap",
    "laps",
    "phase",
    "radio",
    "message",
)


def _num(value: Any, fmt: str) -> str:
    try:
        v = float(value)
    except (TypeError, ValueError):
        return DASH
    return format(v, fmt) if math.isfinite(v) else DASH


class _PlainConsole:
    """The part of rich's Console the plain mode uses, for installs without rich."""

    is_terminal = False
    is_dumb_terminal = True

    def __init__(self, file: Any = None) -> None:
        self._file = file

    def print(self, text: str, **_: Any) -> None:
        out = self._file or sys.stdout
        out.write(f"{text}\n")
        out.flush()


class ProgressTask:
    """A handle on one progress bar: `advance(n)`, `update(completed=…, description=…)`."""

    def __init__(self, view: StatusView, task_id: TaskID, total: float, description: str) -> None:
        self._view = view
        self.task_id = task_id
        self.total = float(total)
        self.completed = 0.0
        self.description = description

    def advance(self, n: float = 1.0) -> None:
        self.update(completed=self.completed + n)

    def update(self, *, completed: float | None = None, description: str | None = None) -> None:
        with self._view._lock:
            if completed is not None:
                self.completed = min(float(completed), self.total)
            if description is not None:
                self.description = description
        if self._view._progress is None:
            return
        try:
            self._view._progress.update(self.task_id, completed=self.completed, description=self.description)
        except Exception:  # noqa: BLE001 - the screen never takes a flight down
            self._view._note_error("progress")

    @property
    def finished(self) -> bool:
        return self.completed >= self.total

    def line(self) -> str:
        pct = 100.0 * self.completed / self.total if self.total > 0 else 100.0
        return f"{self.description}: {self.completed:g}/{self.total:g} ({pct:.0f}%)"


class StatusView:
    """Live status panel (tty) or plain periodic lines (not a tty). Use as a context manager.

    `console`: where to draw (default: a stdout Console). `is_tty`: force panel (True) or lines (False);
    None asks the console. `show_panel=False` shows only progress bars (experiment, demo). The link shows
    LOST once its age exceeds `link_timeout_s` (use the session's `[connection] link_timeout_s`).
    """

    def __init__(
        self,
        console: Console | None = None,
        is_tty: bool | None = None,
        *,
        title: str = "brainpilot",
        refresh_hz: float = 4.0,
        plain_period_s: float = 2.0,
        show_panel: bool = True,
        link_timeout_s: float = LINK_STALE_S,
        clock: Callable[[], float] = time.monotonic,
    ) -> None:
        # _PlainConsole stands in for rich's Console: it has the part of it this view uses
        self.console = console or (Console() if HAVE_RICH else cast(Console, _PlainConsole()))
        self.is_tty = (self.console.is_terminal and not self.console.is_dumb_terminal) if is_tty is None else is_tty
        self.is_tty = bool(self.is_tty and HAVE_RICH)
        self.title = title
        self.refresh_hz = min(float(refresh_hz), 4.0) if refresh_hz > 0 else 4.0
        self.plain_period_s = max(0.01, float(plain_period_s))
        self.show_panel = show_panel
        self.link_timeout_s = float(link_timeout_s)
        self.clock = clock
        self.fields: dict[str, Any] = {}
        self.lines_printed = 0
        self.errors = 0
        self._lock = threading.Lock()
        self._progress = (
            Progress(
                TextColumn("{task.description}"),
                BarColumn(),
                MofNCompleteColumn(),
                TimeElapsedColumn(),
                console=self.console,
                auto_refresh=False,
            )
            if HAVE_RICH
            else None
        )
        self._tasks: list[ProgressTask] = []
        self._progress_reported: dict[TaskID, float] = {}
        self._live: Live | None = None
        self._thread: threading.Thread | None = None
        self._stop = threading.Event()
        self._started = False

    # ------------------------------------------------------------------ lifecycle
    def __enter__(self) -> StatusView:
        self.start()
        return self

    def __exit__(self, *exc: object) -> None:
        self.stop()

    def start(self) -> None:
        if self._started:
            return
        self._started = True
        self._stop.clear()
        try:
            if self.is_tty:
                self._live = Live(
                    console=self.console,
                    get_renderable=self.render,
                    auto_refresh=True,
                    refresh_per_second=self.refresh_hz,
                    transient=False,
                    redirect_stdout=True,
                    redirect_stderr=True,
                )
                self._live.start()
            else:
                self._thread = threading.Thread(target=self._plain_loop, name="status-lines", daemon=True)
                self._thread.start()
        except Exception:  # noqa: BLE001 - the screen never takes a flight down (counted in errors)
            self._note_error("start")

    def stop(self) -> None:
        """Stop refreshing; the final state is drawn once more (a last panel, or a last line)."""
        if not self._started:
            return
        self._started = False
        self._stop.set()
        try:
            if self._live is not None:
                self._live.refresh()
                self._live.stop()
                self._live = None
            if self._thread is not None:
                self._thread.join(2.0)
                self._thread = None
                self.emit_line()
        except Exception:  # noqa: BLE001 - the screen never takes a flight down (counted in errors)
            self._note_error("stop")

    def _note_error(self, where: str) -> None:
        if self.errors == 0:
            log.warning("status display: %s failed (further failures ignored)", where, exc_info=True)
        self.errors += 1

    # ------------------------------------------------------------------ input (cheap, any thread)
    def update(self, **fields: Any) -> None:
        """Store fields (see FIELDS; unknown ones are shown as k=v in plain lines). Never blocks."""
        with self._lock:
            self.fields.update(fields)

    def update_state(self, state: VehicleState) -> None:
        """Link, mode, armed, battery, position and velocity from a `VehicleState`."""
        self.update(
            link_age_s=state.link_age_s,
            link_loss=state.link_loss,
            mode=state.mode,
            armed=state.armed,
            battery_v=state.battery_v,
            battery_pct=state.battery_pct,
            pos_ned_m=state.pos_ned_m,
            vel_ned_m_s=state.vel_ned_m_s,
        )

    def update_authority(self, authority: Authority) -> None:
        self.update(holder=authority.holder, alpha=authority.alpha)

    def update_bci(self, cmd: BciCommand, now_s: float | None = None) -> None:
        """The last BCI command. Its age is shown against the `t_s` field (session clock) as that advances;
        `now_s` sets it right away."""
        self.update(
            bci_intent=cmd.intent.value,
            bci_confidence=cmd.confidence,
            bci_t_s=cmd.t_s,
            bci_age_s=None if now_s is None else max(0.0, now_s - cmd.t_s),
        )

    def progress(self, total: float, description: str) -> ProgressTask:
        """A new progress bar (drawn under the panel on a tty; as plain lines otherwise)."""
        with self._lock:
            fallback_id = len(self._tasks)
        task_id = (
            self._progress.add_task(description, total=float(total))
            if self._progress is not None
            else TaskID(fallback_id)
        )
        task = ProgressTask(self, task_id, total, description)
        with self._lock:
            self._tasks.append(task)
        return task

    # ------------------------------------------------------------------ output
    def snapshot(self) -> dict[str, Any]:
        with self._lock:
            return dict(self.fields)

    def _cells(self, f: dict[str, Any]) -> dict[str, str]:
        """Display strings per cell, shared by the panel and the plain line."""
        age = f.get("link_age_s")
        loss = f.get("link_loss")
        if age is None:
            link = DASH
        else:
            state = "LOST" if not (isinstance(age, (int, float)) and age <= self.link_timeout_s) else "ok"
            link = f"{state} {_num(age, '.1f')} s, loss {_num(None if loss is None else 100 * loss, '.0f')}%"
        pos = f.get("pos_ned_m")
        position = (
            DASH
            if pos is None
            else f"N {_num(pos[0], '.1f')} E {_num(pos[1], '.1f')} "
            f"alt {_num(-pos[2] if pos[2] is not None else None, '.1f')} m"
        )
        vel = f.get("vel_ned_m_s")
        speed = DASH if vel is None else f"{_num(math.hypot(vel[0], vel[1]), '.1f')} m/s"
        armed = f.get("armed")
        holder = f.get("holder")
        authority = (
            DASH
            if holder is None
            else f"{holder}" + (f" α={_num(f.get('alpha'), '.2f')}" if f.get("alpha") is not None else "")
        )
        intent = f.get("bci_intent")
        if f.get("bci_t_s") is not None and isinstance(f.get("t_s"), (int, float)):
            f["bci_age_s"] = max(0.0, f["t_s"] - f["bci_t_s"])
        bci = (
            DASH
            if intent is None
            else f"{intent} ({_num(f.get('bci_confidence'), '.2f')})"
            + (f" {_num(f.get('bci_age_s'), '.1f')} s ago" if f.get("bci_age_s") is not None else "")
        )
        bat_v, bat_pct = f.get("battery_v"), f.get("battery_pct")
        battery = DASH if bat_v is None and bat_pct is None else f"{_num(bat_v, '.1f')} V {_num(bat_pct, '.0f')}%"
        lap = DASH if f.get("lap") is None else f"{f['lap']}" + (f"/{f['laps']}" if f.get("laps") else "")
        return {
            "time": DASH if f.get("t_s") is None else f"{_num(f['t_s'], '.1f')} s",
            "link": link,
            "mode": str(f.get("mode", DASH)),
            "armed": DASH if armed is None else ("ARMED" if armed else "disarmed"),
            "battery": battery,
            "position": position,
            "speed": speed,
            "authority": authority,
            "bci": bci,
            "cross-track": DASH if f.get("cross_track_m") is None else f"{_num(f['cross_track_m'], '.2f')} m",
            "alt error": DASH if f.get("altitude_error_m") is None else f"{_num(f['altitude_error_m'], '.2f')} m",
            "fence margin": DASH if f.get("fence_margin_m") is None else f"{_num(f['fence_margin_m'], '.1f')} m",
            "lap": lap,
            "phase": str(f.get("phase", DASH)),
            "radio": str(f.get("radio") or DASH),
        }

    def render(self) -> RenderableType:
        """The panel (and progress bars) for the current fields."""
        try:
            f = self.snapshot()
            parts: list[RenderableType] = []
            if self.show_panel:
                cells = self._cells(f)
                grid = Table.grid(padding=(0, 2))
                for _ in range(4):
                    grid.add_column()
                pairs = list(cells.items())
                styles = {
                    "link": "red" if cells["link"].startswith("LOST") else "green",
                    "armed": "bold red" if cells["armed"] == "ARMED" else "",
                    "authority": "bold magenta" if str(f.get("holder")) == "brain" else "bold cyan",
                }
                for i in range(0, len(pairs), 2):
                    row: list[Any] = []
                    for key, value in pairs[i : i + 2]:
                        row += [Text(key, style="dim"), Text(value, style=styles.get(key, ""))]
                    grid.add_row(*row)
                body: list[RenderableType] = [grid]
                if f.get("message"):
                    body.append(Text(str(f["message"]), style="yellow"))
                parts.append(Panel(Group(*body), title=self.title, expand=False))
            with self._lock:
                has_tasks = bool(self._tasks)
            if has_tasks and self._progress is not None:  # not None with rich, which rendering needs anyway
                parts.append(self._progress.get_renderable())
            return Group(*parts)
        except Exception:  # noqa: BLE001 - the screen never takes a flight down (counted in errors)
            self._note_error("render")
            return Text("status unavailable")

    def line(self) -> str:
        """One plain status line (what is printed when not on a terminal)."""
        f = self.snapshot()
        parts: list[str] = []
        if self.show_panel and f:
            c = self._cells(f)
            parts.append(" | ".join(f"{k} {v}" for k, v in c.items() if v != DASH))
            extra = {k: v for k, v in f.items() if k not in FIELDS}
            if extra:
                parts.append(" ".join(f"{k}={v}" for k, v in extra.items()))
            if f.get("message"):
                parts.append(str(f["message"]))
        with self._lock:
            tasks = list(self._tasks)
        for task in tasks:
            if self._progress_reported.get(task.task_id) != task.completed:
                self._progress_reported[task.task_id] = task.completed
                parts.append(task.line())
        return " | ".join(p for p in parts if p)

    def emit_line(self) -> None:
        """Print one plain line now (if there is anything new to say)."""
        try:
            text = self.line()
            if text:
                self.console.print(text, markup=False, highlight=False, soft_wrap=True)
                self.lines_printed += 1
        except Exception:  # noqa: BLE001 - the screen never takes a flight down (counted in errors)
            self._note_error("print")

    def refresh(self) -> None:
        """Draw now (tests, or a final frame); normally rich's thread or the line thread does this."""
        if self._live is not None:
            self._live.refresh()
        elif not self.is_tty:
            self.emit_line()

    def _plain_loop(self) -> None:
        next_t = self.clock() + self.plain_period_s
        while not self._stop.wait(max(0.0, next_t - self.clock())):
            self.emit_line()
            next_t += self.plain_period_s
            now = self.clock()
            if next_t < now:  # fell behind (suspended terminal, slow pipe): skip, don't burst
                next_t = now + self.plain_period_s


def radio_cell(st: Any) -> str:
    """The telemetry radio in one cell: both RSSIs (SiK units), its buffer, lost/corrected packets, the slowdown."""
    slow = f", slowed {st.slowdown_s * 1000:.0f} ms" if st.slowdown_s else ""
    return f"RSSI {st.rssi}/{st.remrssi}, txbuf {st.txbuf_pct}%, rxerr {st.rxerrors}, fixed {st.fixed}{slow}"


def flight_task(view: StatusView, period_s: float = 0.25) -> Callable[[FlightFeed], Coroutine[Any, Any, None]]:
    """An observer task for `gcs.flight.build.build_flight(..., tasks=[flight_task(view)])`.

    Every `period_s` of loop time it copies into the view the newest values of the flight's topics: the vehicle
    state and its geofence margin, the phase, the lap (of laps), session time, the tracking error (the
    summary's: horizontal distance on the hover track), and from the newest control step the authority and
    the operator's current BCI command. Only reads; `update` is a dict update under a lock.
    """
    import asyncio

    async def status(feed: FlightFeed) -> None:
        loop = asyncio.get_running_loop()
        info = feed.info
        while True:
            try:
                fields: dict[str, Any] = {"t_s": loop.time(), "phase": feed.phase.latest(), "laps": info.laps, "lap": 0}
                state = feed.vehicle.latest()
                if state is not None:
                    view.update_state(state)
                    fields["fence_margin_m"] = info.fence_margin_m(state.pos_ned_m)
                err = feed.tracking.latest()
                if err is not None:
                    fields.update(lap=err.lap, cross_track_m=err.cross_track_m, altitude_error_m=err.altitude_error_m)
                view.update(**fields)
                step = feed.control.latest()
                if step is not None and step.authority is not None:
                    view.update_authority(step.authority)
                if step is not None and step.bci is not None:
                    view.update_bci(step.bci)
                radio = feed.radio.latest() if feed.radio is not None else None
                if radio is not None:
                    view.update(radio=radio_cell(radio))
            except Exception:  # noqa: BLE001 - the screen never takes a flight down (counted in view.errors)
                view._note_error("flight_task")
            await asyncio.sleep(period_s)

    return status
