"""`brainpilot fly` as a user meets it: --help of every subcommand, bad flag values, --config with flag
overrides, and the live status — a rich panel in a terminal (fly run in a pty against `brainpilot sim`),
plain lines when piped."""

from __future__ import annotations

import argparse
import json
import os
import re
import subprocess
import sys
from collections.abc import Iterator
from pathlib import Path

import pytest

from gcs.app.cli import build_parser, main
from gcs.app.fly import prepare
from gcs.core.errors import UserError
from tests.support.io import read_pty
from tests.support.ports import free_port
from tests.support.procs import SimProcess, load_factor, load_scaled, spawned

ROOT = Path(__file__).resolve().parents[2]
BRAINPILOT = str(Path(sys.executable).parent / "brainpilot")
ANSI = re.compile(r"\x1b(\[[0-?]*[ -/]*[@-~]|\][^\x07]*\x07|[()][A-Z0-9]|[=>])")
# 5x on an idle machine, less on a loaded one: brainpilot's ACK and mission-item timeouts are loop time (50 ms
# of wall for a mission item at 5x), which a sim and a GCS sharing two busy cores with others miss
SPEEDUP = max(1.0, 5.0 / load_factor())
# a flight of ~10 s wall on an idle machine; beside CPU burners (a loaded CI box, six test runs on two cores) it
# has taken over 90 s: the wall-clock limits below only catch a hang, never judge speed
FLY_TIMEOUT_S = load_scaled(120.0)
WAIT_S = load_scaled(30.0)  # for a flight that has ended to exit
pytestmark = pytest.mark.timeout(FLY_TIMEOUT_S + 2 * WAIT_S + 60)


# ------------------------------------------------------------------------------------------------ --help


def _subparsers(
    parser: argparse.ArgumentParser, prefix: str = "brainpilot"
) -> Iterator[tuple[str, argparse.ArgumentParser]]:
    yield prefix, parser
    for action in parser._actions:
        if isinstance(action, argparse._SubParsersAction):
            for name, sub in action.choices.items():
                yield from _subparsers(sub, f"{prefix} {name}")


def test_every_flag_of_every_subcommand_has_help():
    parser = build_parser()
    commands = dict(_subparsers(parser))
    for name in ("sim", "fly", "experiment", "demo", "config", "bci-publish"):
        assert f"brainpilot {name}" in commands, sorted(commands)
    missing = []
    for prog, p in commands.items():
        for action in p._actions:
            if isinstance(action, (argparse._HelpAction, argparse._SubParsersAction)):
                continue
            if not action.help or action.help == argparse.SUPPRESS:
                missing.append(f"{prog} {'/'.join(action.option_strings) or action.dest}")
    assert not missing, f"flags without help text: {missing}"


def test_fly_help_lists_every_contract_flag():
    out = subprocess.run([BRAINPILOT, "fly", "--help"], capture_output=True, text=True, timeout=30)
    assert out.returncode == 0, out.stderr
    text = out.stdout
    for flag in (
        "--connect",
        "--track",
        "--altitude",
        "--speed",
        "--laps",
        "--duration",
        "--control",
        "--bci",
        "--speedup",
        "--tlog",
        "--record",
        "--summary-json",
        "--rerun",
        "--config",
        "--zenoh",
        "-v",
        "-q",
        "--log-file",
        "--status",
    ):
        assert re.search(rf"(^|\s|,){re.escape(flag)}\b", text), flag
    for word in ("autopilot", "shared", "blend", "lsl:name=NAME", "replay:PATH", "save=FILE"):
        assert word in text, word


# ------------------------------------------------------------------------------------------- bad values

BAD_FLAGS = [
    (["fly", "--altitude", "abc"], "--altitude"),
    (["fly", "--altitude", "-3"], "--altitude"),
    (["fly", "--altitude", "500"], "--altitude"),
    (["fly", "--altitude", "50", "--laps", "0"], "--laps"),
    (["fly", "--speed", "nan"], "--speed"),
    (["fly", "--speedup", "0"], "--speedup"),
    (["fly", "--laps", "0"], "--laps"),
    (["fly", "--laps", "1.5"], "--laps"),
    (["fly", "--duration", "-1"], "--duration"),
    (["fly", "--track", "moon"], "--track"),
    (["fly", "--control", "telepathy"], "--control"),
    (["fly", "--control", "brain"], "--bci"),
    (["fly", "--control", "shared", "--bci", "nosuch:x=1"], "--bci"),
    (["fly", "--control", "shared", "--bci", "lsl:colour=red"], "--bci"),
    (["fly", "--control", "shared", "--bci", "replay:/nonexistent/r.csv"], "/nonexistent/r.csv"),
    (["fly", "--control", "brain", "--bci", "sim:accuracy=0.8", "--record", "out.txt"], "--record"),
    (["fly", "--record", "out.csv"], "--record"),
    (["fly", "--link-policy", "pray"], "--link-policy"),
    (["fly", "--on-signal", "explode"], "--on-signal"),
    (["fly", "--sysid", "0"], "--sysid"),
    (["fly", "--stream-rate", "1"], "--stream-rate"),
    (["fly", "--heartbeat-timeout", "0"], "--heartbeat-timeout"),
    (["fly", "--link-budget", "50"], "--link-budget"),
    (["fly", "--rerun", "bogus"], "--rerun"),
    (["fly", "--rerun", "save="], "--rerun"),
    (["fly", "--connect", "bogus"], "--connect"),
    (["fly", "--connect", "tcpin:0.0.0.0:5760"], "--connect"),
    (["fly", "--tlog", "/nonexistent-dir/x.tlog"], "--tlog"),
    (["fly", "--summary-json", "/nonexistent-dir/s.json"], "--summary-json"),
    (["fly", "--log-file", "/nonexistent-dir/f.log"], "--log-file"),
    (["fly", "--config", "/nonexistent-dir/c.toml"], "/nonexistent-dir/c.toml"),
    (["fly", "--status", "loud"], "--status"),
    (["fly", "--zenoh", "localhost"], "--zenoh"),
    (["sim", "--speedup", "0"], "--speedup"),
    (["sim", "--loss", "2"], "--loss"),
    (["sim", "--autopilot", "betaflight"], "--autopilot"),
    (["experiment", "runway", "--trials", "0"], "--trials"),
    (["bci-publish", "k", "--speed", "0", "--label", "left"], "--speed"),
    (["config", "show", "--set", "track.speed_m_s=-1"], "track.speed_m_s"),
]


@pytest.mark.parametrize("argv,flag", BAD_FLAGS, ids=[" ".join(a) for a, _ in BAD_FLAGS])
def test_bad_flag_values_exit_2_naming_the_flag(argv, flag, capsys, tmp_path, monkeypatch):
    monkeypatch.chdir(tmp_path)
    if argv[0] == "fly" and "--connect" not in argv:
        argv = [*argv, "--connect", "udpin:127.0.0.1:1"]
    try:
        code = main(argv)
    except SystemExit as exc:  # argparse's own errors (type/choices)
        code = exc.code
    err = capsys.readouterr().err.strip()
    assert code == 2, err
    last = err.splitlines()[-1] if err else ""
    assert flag in last and "Traceback" not in err, err
    assert len([ln for ln in err.splitlines() if ln.startswith("brainpilot")]) <= 1, err


# ----------------------------------------------------------------------------------- --config + flags


def test_config_file_sets_values_and_flags_override_it(tmp_path):
    cfg = tmp_path / "fly.toml"
    cfg.write_text(
        '[connection]\nurl = "udpin:127.0.0.1:14999"\n[track]\nname = "line"\nspeed_m_s = 4.0\n'
        'altitude_m = 7.0\n[flight]\ncontrol = "shared"\n[bci]\n'
        'spec = "sim:accuracy=0.8,period=1.0,latency=0.3,seed=2"\nmax_age_s = 0.8\n'
        "[streamer]\nrate_hz = 25.0\n"
    )
    parse = lambda *a: build_parser().parse_args(["fly", "--config", str(cfg), *a])  # noqa: E731
    prep = prepare(parse())
    fc = prep.flight_config
    assert (fc.connect, fc.track, fc.speed_m_s, fc.altitude_m, fc.stream_hz) == (
        "udpin:127.0.0.1:14999",
        "line",
        4.0,
        7.0,
        25.0,
    )
    assert prep.control == "shared" and prep.bci_spec == "sim:accuracy=0.8,period=1.0,latency=0.3,seed=2"
    assert prep.shared_control.command_filter["max_age_s"] == 0.8
    prep = prepare(parse("--speed", "5", "--track", "square", "--control", "auto", "--connect", "tcp:127.0.0.1:5760"))
    fc = prep.flight_config
    assert (fc.connect, fc.track, fc.speed_m_s, fc.altitude_m) == ("tcp:127.0.0.1:5760", "square", 5.0, 7.0)
    assert prep.control == "auto" and prep.bci_spec is None  # auto ignores the file's BCI source
    bad = tmp_path / "bad.toml"
    bad.write_text('[track]\nspeed_m_s = "fast"\n')
    with pytest.raises(UserError, match=r"bad.toml: \[track\] speed_m_s"):
        prepare(build_parser().parse_args(["fly", "--config", str(bad)]))


# ------------------------------------------------------------------------------------------ live status

FLY_ARGS = [
    "--track",
    "runway",
    "--duration",
    "15",
    "--control",
    "shared",
    "--bci",
    "sim:accuracy=0.9,period=0.5,latency=0.3,seed=1",
    "--speedup",
    str(SPEEDUP),
]


def test_fly_in_a_terminal_shows_the_live_status_panel(tmp_path):
    port = free_port()
    summary = tmp_path / "summary.json"
    master, slave = os.openpty()
    import fcntl
    import struct
    import termios

    fcntl.ioctl(slave, termios.TIOCSWINSZ, struct.pack("HHHH", 40, 140, 0, 0))
    env = {**os.environ, "TERM": "xterm-256color", "COLUMNS": "140", "LINES": "40"}
    env.pop("NO_COLOR", None)
    with (
        SimProcess("--autopilot", "px4", "--mavlink", f"udpout:127.0.0.1:{port}", "--speedup", str(SPEEDUP)),
        spawned(
            [BRAINPILOT, "fly", "--connect", f"udpin:127.0.0.1:{port}", *FLY_ARGS, "--summary-json", str(summary)],
            stdin=slave,
            stdout=slave,
            stderr=slave,
            env=env,
            close_fds=True,
        ) as proc,
    ):
        os.close(slave)
        try:
            raw = read_pty(master, proc, FLY_TIMEOUT_S)
            proc.wait(WAIT_S)
        finally:
            os.close(master)
    screen = ANSI.sub("", raw.decode("utf-8", "replace"))
    assert proc.returncode == 0, screen[-3000:]
    assert "\x1b[" in raw.decode("utf-8", "replace")  # drawn with terminal control codes
    assert "brainpilot fly · shared" in screen  # the panel's title
    for label in (
        "link",
        "mode",
        "armed",
        "battery",
        "position",
        "authority",
        "bci",
        "cross-track",
        "fence margin",
        "phase",
    ):
        assert re.search(rf"\b{label}\b", screen), label
    assert re.search(r"mode\s+OFFBOARD", screen), screen[-3000:]
    assert re.search(r"armed\s+ARMED", screen)
    assert re.search(r"authority\s+(brain|assistant)", screen)
    assert re.search(r"bci\s+(forward|left|right|up|down|hover) \(\d\.\d\d\)", screen)
    assert re.search(r"phase\s+track", screen)
    assert "brainpilot fly: completed runway" in screen
    data = json.loads(summary.read_text())
    assert data["completed"] and data["control"] == "shared" and data["bci_commands_received"] >= 15
    for key in ("bci_authority_fraction", "switches", "setpoints_sent", "rms_cross_track_m"):
        assert key in data


def test_fly_piped_prints_plain_status_lines(tmp_path):
    port = free_port()
    with SimProcess("--autopilot", "px4", "--mavlink", f"udpout:127.0.0.1:{port}", "--speedup", str(SPEEDUP)):
        done = subprocess.run(
            [BRAINPILOT, "fly", "--connect", f"udpin:127.0.0.1:{port}", *FLY_ARGS],
            capture_output=True,
            text=True,
            timeout=FLY_TIMEOUT_S,
        )
    assert done.returncode == 0, done.stderr[-2000:]
    lines = [ln for ln in done.stdout.splitlines() if ln.strip()]
    status = [ln for ln in lines if " | mode " in ln]
    assert len(status) >= 2, done.stdout  # one line every 2 s wall
    assert "\x1b[" not in done.stdout  # no terminal codes when piped
    assert any(
        "mode OFFBOARD" in ln and "armed ARMED" in ln and re.search(r"authority (brain|assistant)", ln) for ln in status
    ), status
    assert lines[-1].startswith("brainpilot fly: completed runway"), lines[-3:]
    assert "BCI commands" in lines[-1]
    # the console shows warnings and up by default (the status lines carry the rest)
    assert all(ln.startswith("WARNING ") for ln in done.stderr.splitlines() if ln.strip()), done.stderr


@pytest.mark.needs("rerun")
def test_fly_writes_rerun_recording_replay_log_and_summary(tmp_path):
    """The outputs `brainpilot fly` wires: --rerun save=, --record, --log-file, --summary-json, -q."""
    from rerun import chunk as rerun_chunk

    from bci_adapters.replay import load

    port = free_port()
    rrd, rec, logf, summary = (tmp_path / n for n in ("f.rrd", "rec.csv", "fly.log", "s.json"))
    with SimProcess("--autopilot", "px4", "--mavlink", f"udpout:127.0.0.1:{port}", "--speedup", str(SPEEDUP)):
        done = subprocess.run(
            [
                BRAINPILOT,
                "fly",
                "--connect",
                f"udpin:127.0.0.1:{port}",
                "--track",
                "line",
                "--duration",
                "11",
                "--control",
                "brain",
                "--bci",
                "sim:accuracy=1.0,period=0.3,latency=0.2,seed=4",
                "--speedup",
                str(SPEEDUP),
                "--rerun",
                f"save={rrd}",
                "--record",
                str(rec),
                "--log-file",
                str(logf),
                "--summary-json",
                str(summary),
                "-q",
            ],
            capture_output=True,
            text=True,
            timeout=FLY_TIMEOUT_S,
        )
    assert done.returncode == 0, done.stderr[-2000:]
    data = json.loads(summary.read_text())
    n = data["bci_commands_received"]
    assert n >= 15 and data["bci_authority_fraction"] > 0.9 and data["control"] == "brain"
    replay = load(rec)  # the recording is a valid replay file ...
    assert len(replay.entries) == n  # ... with every command received
    rows: dict[str, int] = {}
    for chunk in rerun_chunk.RrdReader(rrd).stream():
        rows[chunk.entity_path] = rows.get(chunk.entity_path, 0) + chunk.num_rows
    assert rows.get("/world/track") == 1 and rows.get("/world/vehicle", 0) > 100
    assert rows.get("/plots/authority/alpha", 0) > 50
    text = logf.read_text()
    assert " DEBUG " in text and " INFO " in text and "bci accepted" in text  # the file logs everything
    assert done.stderr.strip() == ""  # -q: errors only


def test_missing_lsl_stream_ends_fly_before_the_vehicle_link_opens():
    # the heartbeat timeout is shorter than the LSL resolve timeout: had the link opened first, the error
    # would be "no heartbeat"
    port = free_port()
    done = subprocess.run(
        [
            BRAINPILOT,
            "fly",
            "--connect",
            f"udpin:127.0.0.1:{port}",
            "--control",
            "shared",
            "--bci",
            "lsl:name=bp-nobody-here,timeout=0.5",
            "--heartbeat-timeout",
            "0.2",
        ],
        capture_output=True,
        text=True,
        timeout=60,
    )
    assert done.returncode == 1, done.stderr
    err = done.stderr.strip()
    assert "no LSL stream" in err and "heartbeat" not in err and "Traceback" not in err, err


@pytest.mark.parametrize("keys,killed", [(b"K", False), (b"KK", True)])
def test_the_live_panels_stop_keys_kill_with_a_double_k(tmp_path, keys, killed):
    """With the panel on a terminal and a BCI that is not the keyboard, the terminal's e / K K are the stop
    buttons: K K force-disarms (exit 1, `killed`), a single K only warns and the flight completes."""
    import fcntl
    import select
    import struct
    import termios
    import time

    port = free_port()
    summary = tmp_path / "summary.json"
    master, slave = os.openpty()
    fcntl.ioctl(slave, termios.TIOCSWINSZ, struct.pack("HHHH", 40, 140, 0, 0))
    env = {**os.environ, "TERM": "xterm-256color", "COLUMNS": "140", "LINES": "40"}
    args = [*FLY_ARGS[:2], "--duration", "12", *FLY_ARGS[4:], "--status", "panel", "--summary-json", str(summary)]
    with (
        SimProcess("--autopilot", "px4", "--mavlink", f"udpout:127.0.0.1:{port}", "--speedup", str(SPEEDUP)) as sim,
        spawned(
            [BRAINPILOT, "fly", "--connect", f"udpin:127.0.0.1:{port}", *args],
            stdin=slave,
            stdout=slave,
            stderr=slave,
            env=env,
            close_fds=True,
        ) as proc,
    ):
        os.close(slave)
        raw = bytearray()
        sent = False
        deadline = time.monotonic() + FLY_TIMEOUT_S
        try:
            while time.monotonic() < deadline and proc.poll() is None:
                if select.select([master], [], [], 0.1)[0]:
                    try:
                        raw += os.read(master, 65536)
                    except OSError:
                        break
                if not sent and sim.wait_for_line(r"-> OFFBOARD", 0.0) is not None:
                    time.sleep(2.0 / SPEEDUP)  # a little into the track
                    os.write(master, keys)
                    sent = True
            raw += read_pty(master, proc, WAIT_S)
            proc.wait(WAIT_S)
        finally:
            os.close(master)
        log = sim.output()
    screen = ANSI.sub("", raw.decode("utf-8", "replace"))
    assert sent, screen[-2000:]
    assert "e e-stop" in screen and "K K kill" in screen  # the panel says which keys are live
    data = json.loads(summary.read_text())
    if killed:
        assert proc.returncode == 1, screen[-3000:]
        assert data["killed"] is True and data["exit_reason"] == "killed by the operator", data
        assert "forced in the air" in log, log[-2000:]
    else:
        assert proc.returncode == 0, screen[-3000:]
        assert data["killed"] is False and data["completed"] is True
        assert "press K again" in screen
