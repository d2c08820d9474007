"""gcs.sinks.status (live panel / plain lines) and gcs.app.logsetup (-v/-q, --log-file)."""

from __future__ import annotations

import argparse
import io
import logging
import math
import re
import threading
import time
from typing import Any

import pytest

from gcs.app import logsetup
from gcs.core.errors import UserError
from gcs.core.types import Authority, BciCommand, Intent, VehicleState
from gcs.sinks.status import StatusView


def Console(**kwargs: Any) -> Any:
    from rich.console import Console as RichConsole

    return RichConsole(**kwargs)


ANSI = re.compile(r"\x1b\[[0-9;?]*[A-Za-z]")


def flying_state(**kw) -> VehicleState:
    base = dict(
        t_s=12.0,
        pos_ned_m=(12.34, -4.5, -5.0),
        vel_ned_m_s=(3.0, 0.0, 0.0),
        armed=True,
        mode="OFFBOARD",
        battery_v=12.4,
        battery_pct=87.0,
        link_age_s=0.12,
        link_loss=0.03,
    )
    base.update(kw)
    return VehicleState(**base)


def feed(view: StatusView) -> None:
    view.update_state(flying_state())
    view.update_authority(Authority(t_s=12.0, alpha=0.25, holder="brain"))
    view.update_bci(BciCommand(t_s=11.5, intent=Intent.LEFT, confidence=0.82, source="sim"), now_s=12.0)
    view.update(t_s=12.0, cross_track_m=0.314, fence_margin_m=287.7, lap=1, laps=2, phase="track")


def terminal(width: int = 120) -> tuple[Any, io.StringIO]:
    buf = io.StringIO()
    return Console(file=buf, force_terminal=True, width=width, color_system="standard"), buf


@pytest.mark.needs("rich")
def test_panel_on_a_terminal_shows_every_field():
    console, buf = terminal()
    with StatusView(console=console, title="brainpilot fly") as view:
        assert view.is_tty
        feed(view)
        view.refresh()
    screen = ANSI.sub("", buf.getvalue())
    for needle in (
        "brainpilot fly",
        "ok 0.1 s, loss 3%",
        "OFFBOARD",
        "ARMED",
        "12.4 V 87%",
        "N 12.3 E -4.5 alt 5.0 m",
        "brain α=0.25",
        "left (0.82) 0.5 s ago",
        "0.31 m",
        "287.7 m",
        "1/2",
        "3.0 m/s",
    ):
        assert needle in screen, needle
    assert view.errors == 0


@pytest.mark.needs("rich")
def test_link_loss_is_flagged():
    console, buf = terminal()
    with StatusView(console=console) as view:
        view.update_state(flying_state(link_age_s=4.2))
        view.refresh()
    assert "LOST 4.2 s" in ANSI.sub("", buf.getvalue())


@pytest.mark.needs("rich")
def test_missing_fields_show_dashes_not_errors():
    console, buf = terminal()
    with StatusView(console=console) as view:
        view.update(mode="GUIDED", battery_v=float("nan"), battery_pct=None, cross_track_m="n/a")
        view.refresh()
    screen = ANSI.sub("", buf.getvalue())
    assert "GUIDED" in screen
    assert "— V —%" in screen
    assert re.search(r"position\s+—", screen) and re.search(r"cross-track\s+— m", screen)
    assert view.errors == 0


@pytest.mark.needs("rich")
def test_bci_age_follows_the_session_clock():
    view = StatusView(console=terminal()[0])
    view.update_bci(BciCommand(t_s=10.0, intent=Intent.UP, confidence=0.9, source="sim"))
    view.update(t_s=13.5)
    assert "up (0.90) 3.5 s ago" in view.line()


@pytest.mark.needs("rich")
def test_plain_lines_when_not_a_terminal():
    buf = io.StringIO()
    console = Console(file=buf, force_terminal=False, width=200)
    view = StatusView(console=console, plain_period_s=0.05)
    assert not view.is_tty
    with view:
        feed(view)
        deadline = time.monotonic() + 5.0
        while view.lines_printed < 2 and time.monotonic() < deadline:
            time.sleep(0.01)
    text = buf.getvalue()
    assert "\x1b[" not in text  # no escape codes in a pipe
    lines = [ln for ln in text.splitlines() if ln]
    assert len(lines) >= 3  # >= 2 periodic lines + the final one at stop
    last = lines[-1]
    for needle in (
        "link ok 0.1 s, loss 3%",
        "mode OFFBOARD",
        "armed ARMED",
        "authority brain α=0.25",
        "bci left (0.82)",
        "cross-track 0.31 m",
        "fence margin 287.7 m",
    ):
        assert needle in last, (needle, last)


@pytest.mark.needs("rich")
def test_plain_lines_are_periodic_not_per_update():
    buf = io.StringIO()
    view = StatusView(console=Console(file=buf, force_terminal=False, width=200), plain_period_s=60.0)
    with view:
        for i in range(1000):  # a 50 Hz control loop's worth of updates
            view.update(t_s=i * 0.02, cross_track_m=0.1)
    # only the final line at stop: updates never print
    assert view.lines_printed == 1


@pytest.mark.needs("rich")
def test_update_is_cheap_and_thread_safe():
    console, _ = terminal()
    view = StatusView(console=console, refresh_hz=4)
    errors: list[BaseException] = []

    def writer():
        try:
            for i in range(2000):
                view.update(t_s=float(i), cross_track_m=i * 0.001)
        except BaseException as exc:  # noqa: BLE001 - any error in a writer fails the assert below  # pragma: no cover
            errors.append(exc)

    with view:
        threads = [threading.Thread(target=writer) for _ in range(3)]
        for t in threads:
            t.start()
        for _ in range(20):
            view.render()
        for t in threads:
            t.join()
    assert not errors and view.errors == 0
    assert view.snapshot()["t_s"] == 1999.0


@pytest.mark.needs("rich")
def test_progress_bars_tty_and_plain():
    console, buf = terminal()
    with StatusView(console=console, show_panel=False) as view:
        task = view.progress(6, "experiment runway")
        for _ in range(4):
            task.advance()
        view.refresh()
    screen = ANSI.sub("", buf.getvalue())
    assert "experiment runway" in screen and "4/6" in screen
    assert not task.finished

    pbuf = io.StringIO()
    with StatusView(console=Console(file=pbuf, force_terminal=False), show_panel=False, plain_period_s=60.0) as view:
        task = view.progress(3, "demo")
        task.advance(3)
    assert "demo: 3/3 (100%)" in pbuf.getvalue() and task.finished


@pytest.mark.needs("rich")
def test_refresh_rate_is_capped_at_4_hz():
    view = StatusView(console=terminal()[0], refresh_hz=50)
    assert view.refresh_hz == 4.0


# ------------------------------------------------------------------------------------ logsetup


def parse(argv: list[str]) -> argparse.Namespace:
    parser = argparse.ArgumentParser()
    logsetup.add_logging_flags(parser)
    return parser.parse_args(argv)


@pytest.fixture
def clean_root():
    root = logging.getLogger()
    saved = (list(root.handlers), root.level)
    yield root
    for h in list(root.handlers):
        if h not in saved[0]:
            root.removeHandler(h)
            h.close()
    root.setLevel(saved[1])


@pytest.mark.parametrize(
    "argv,level",
    [
        ([], logging.INFO),
        (["-v"], logging.DEBUG),
        (["-vv"], logging.DEBUG),
        (["-q"], logging.WARNING),
        (["-qq"], logging.ERROR),
        (["-q", "-v"], logging.INFO),
    ],
)
def test_levels_from_flags(argv, level):
    assert logsetup.level_from_args(parse(argv)) == level


def test_config_level_is_the_base():
    assert logsetup.level_from_args(parse(["-v"]), default="warning") == logging.INFO
    with pytest.raises(UserError, match="logging level"):
        logsetup.level_from_args(parse([]), default="chatty")


def test_setup_logging_console_and_file(tmp_path, clean_root, capsys):
    log_path = tmp_path / "logs" / "fly.log"
    level = logsetup.setup_logging(parse(["-q", "--log-file", str(log_path)]))
    assert level == logging.WARNING
    logging.getLogger("gcs.test").info("quiet on the console")
    logging.getLogger("gcs.test").warning("fence clamp")
    err = capsys.readouterr().err
    assert "WARNING gcs.test: fence clamp" in err and "quiet on the console" not in err
    text = log_path.read_text()
    assert "quiet on the console" in text and "fence clamp" in text  # the file keeps DEBUG/INFO
    # a second call replaces, not duplicates, our handlers
    logsetup.setup_logging(parse([]))
    logging.getLogger("gcs.test").warning("once")
    assert capsys.readouterr().err.count("once") == 1


@pytest.mark.needs("rich")
def test_setup_logging_through_a_live_console(clean_root):
    console, buf = terminal()
    logsetup.setup_logging(parse([]), console=console)
    with StatusView(console=console) as view:
        view.update(mode="OFFBOARD")
        logging.getLogger("gcs.flight.flight").info("offboard engaged")
        view.refresh()
    screen = ANSI.sub("", buf.getvalue())
    assert "offboard engaged" in screen and "OFFBOARD" in screen


def test_bad_log_file_is_a_user_error(tmp_path, clean_root):
    blocker = tmp_path / "file"
    blocker.write_text("")
    with pytest.raises(UserError, match="--log-file"):
        logsetup.setup_logging(parse(["--log-file", str(blocker / "x.log")]))


@pytest.mark.needs("rich")
def test_flight_task_fills_the_panel_from_the_flight_topics():
    import asyncio

    from controllers import trajectory
    from gcs.core import clock
    from gcs.core.types import Setpoint
    from gcs.flight.safety import SafetyConfig, SafetyEnvelope
    from gcs.flight.topics import ControlStep, FlightInfo, FlightPhase, TrackingError
    from gcs.sinks.status import flight_task
    from tests.support.mock import bare_feed

    track = trajectory.make_track("hover", altitude_m=5.0)
    pos = (0.6, -0.8, -5.5)  # 1 m from the hover point, 0.5 m high
    cmd = BciCommand(t_s=0.5, intent=Intent.FORWARD, confidence=0.66, source="sim")
    envelope = SafetyEnvelope(SafetyConfig(fence="cylinder", fence_radius_m=100.0))
    feed = bare_feed(FlightInfo("shared", track, 3, envelope.config, envelope.fence_margin_m))
    feed.vehicle.publish(flying_state(pos_ned_m=pos))
    feed.phase.publish(FlightPhase.TRACK)
    # the flight computes the tracking error once: on the hover track, the horizontal distance
    feed.tracking.publish(TrackingError(1.0, 1.0, 1, 0.0, 1.0, 0.0, 0.5))
    feed.control.publish(
        ControlStep(1.0, Setpoint(t_s=1.0), Authority(t_s=1.0, alpha=0.0, holder="assistant"), bci=cmd)
    )
    view = StatusView(console=Console(file=io.StringIO(), force_terminal=False), plain_period_s=60)

    async def main():
        task = asyncio.create_task(flight_task(view, period_s=0.25)(feed))
        await asyncio.sleep(1.0)
        task.cancel()

    clock.run(main(), speedup=float("inf"))
    line = view.line()
    for needle in (
        "phase track",
        "lap 1/3",
        "authority assistant α=0.00",
        "bci forward (0.66)",
        "cross-track 1.00 m",
        "alt error 0.50 m",
        "mode OFFBOARD",
    ):
        assert needle in line, (needle, line)
    margin = 100.0 - math.hypot(pos[0], pos[1])
    assert f"fence margin {margin:.1f} m" in line
    assert view.errors == 0


_CHILD = r"""
import sys, time
if "--no-rich" in sys.argv:
    sys.modules["rich"] = None          # as if the `tui` extra were not installed
from gcs.sinks.status import StatusView
from gcs.core.types import VehicleState
with StatusView(title="pty test", plain_period_s=0.2) as view:
    view.update_state(VehicleState(t_s=1.0, mode="OFFBOARD", armed=True, link_age_s=0.1, pos_ned_m=(1.0, 2.0, -5.0)))
    view.update(cross_track_m=0.42)
    time.sleep(0.7)
"""


def _child_env():
    import os

    env = dict(os.environ, TERM="xterm-256color", COLUMNS="120", LINES="30")
    env.pop("NO_COLOR", None)
    return env


def test_real_pty_gets_the_live_panel():
    import fcntl
    import os
    import pty
    import struct
    import sys
    import termios

    from tests.support.io import read_pty
    from tests.support.procs import spawned

    master, slave = pty.openpty()
    fcntl.ioctl(slave, termios.TIOCSWINSZ, struct.pack("HHHH", 30, 120, 0, 0))
    out = b""
    try:
        with spawned(  # terminated (if it still runs) and reaped on leaving the block
            [sys.executable, "-c", _CHILD], stdin=slave, stdout=slave, stderr=slave, env=_child_env(), close_fds=True
        ) as proc:
            os.close(slave)
            out = read_pty(master, proc, 30.0)
    finally:
        os.close(master)
    text = out.decode("utf-8", "replace")
    assert proc.returncode == 0, text
    assert "\x1b[" in text  # a live, styled panel
    screen = ANSI.sub("", text)
    for needle in ("pty test", "OFFBOARD", "ARMED", "0.42 m", "N 1.0 E 2.0 alt 5.0 m", "ok 0.1 s"):
        assert needle in screen, (needle, screen)


@pytest.mark.parametrize("flag", ["", "--no-rich"])
def test_piped_stdout_gets_plain_lines(flag):
    import subprocess
    import sys

    proc = subprocess.run(
        [sys.executable, "-c", _CHILD, flag], capture_output=True, text=True, timeout=60, env=_child_env()
    )
    assert proc.returncode == 0, proc.stderr
    assert "\x1b[" not in proc.stdout
    lines = [ln for ln in proc.stdout.splitlines() if ln]
    assert len(lines) >= 2  # periodic lines plus the final one
    assert all("mode OFFBOARD" in ln and "armed ARMED" in ln and "cross-track 0.42 m" in ln for ln in lines)


def test_radio_cell_shows_both_rssis_buffer_and_errors():
    from gcs.sinks.status import radio_cell
    from gcs.vehicle.radio import RadioStatus

    st = RadioStatus(1.0, 51, 68, 150, 140, 20, 21, 37, 3, 12, slowdown_s=0.08)
    assert radio_cell(st) == "RSSI 150/140, txbuf 37%, rxerr 3, fixed 12, slowed 80 ms"
    view = StatusView(console=Console(file=io.StringIO(), force_terminal=False, width=200), plain_period_s=60.0)
    view.update(radio=radio_cell(st))
    assert "radio RSSI 150/140, txbuf 37%" in view.line()
