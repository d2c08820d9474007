"""End-to-end BCI flights through `brainpilot fly`'s path (`gcs.app.fly.prepare`, `build_prepared`, `fly_prepared`).

The flags are parsed by the real `brainpilot` parser and validated by `gcs.app.fly.prepare`; the flight runs
in-process against the bundled mock (`sitl_mock.runner.MockVehicle`) joined by an in-memory MAVLink pipe on
the same loop: virtual time for replay files (stepped, deterministic), `gcs.core.clock.ScaledTimeLoop` for the
live sources that run in other processes or threads (pylsl outlets, a zenoh publisher, a keyboard on a pty).
Each test asserts that the vehicle did what the commands asked (moved along / turned the right way, or the
arbiter gave the brain authority while its commands were fresh).
"""

from __future__ import annotations

import argparse
import asyncio
import logging
import math
import os
import socket
import subprocess
import sys
import textwrap
import threading
import time
import uuid
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import pytest

from bci_adapters.replay import CSV_HEADER
from gcs.app.cli import build_parser
from gcs.app.fly import build_prepared, fly_prepared, prepare
from gcs.core import clock
from gcs.flight.topics import FlightFeed
from tests.support.mock import mock_link
from tests.support.ports import free_port
from tests.support.procs import Processes, end, finish

ROOT = Path(__file__).resolve().parents[2]
VIRTUAL = float("inf")
LIVE_SPEEDUP = 5.0  # live sources: session time runs 5x wall time (a 40 s flight in ~8 s wall)


@dataclass
class Sample:
    t_s: float
    phase: str
    pos_ned_m: tuple
    yaw_rad: float
    holder: str | None
    alpha: float | None
    bci: str | None  # the hygiene filter's current (fresh) command intent, None if stale/none


@dataclass
class Run:
    result: Any
    summary: dict
    samples: list[Sample] = field(default_factory=list)
    setpoints: list = field(default_factory=list)
    prep: Any = None
    flight: Any = None

    @property
    def law(self) -> Any:
        return self.flight.control.controller

    def track_samples(self) -> list[Sample]:
        return [s for s in self.samples if s.phase == "track"]

    def at(self, t_s: float) -> Sample:
        return min(self.samples, key=lambda s: abs(s.t_s - t_s))


def fly_args(*argv: str) -> argparse.Namespace:
    return build_parser().parse_args(["fly", "--connect", "udpin:127.0.0.1:1", *argv])


def run_flight(
    argv: list[str], speedup: float, on_sample: Callable[[Sample], None] | None = None, seed: int = 0
) -> Run:
    """Validate `argv` like `brainpilot fly`, then fly the mock in-process; sample the flight's topics every
    0.1 s (an observer task of the flight)."""
    prep = prepare(fly_args(*argv))
    run = Run(None, {}, prep=prep)

    async def probe(feed: FlightFeed) -> None:
        loop = asyncio.get_running_loop()

        async def setpoints() -> None:
            async for sp in feed.setpoint.subscribe(maxsize=100000):
                run.setpoints.append(sp)

        sp_task = asyncio.create_task(setpoints())
        try:
            while True:
                now = loop.time()
                st = feed.vehicle.latest()
                step = feed.control.latest()
                auth = step.authority if step is not None else None
                cur = step.bci if step is not None else None  # the filter's current command at that step
                if st is not None:
                    s = Sample(
                        now,
                        str(feed.phase.latest()),
                        tuple(st.pos_ned_m),
                        st.yaw_rad,
                        auth.holder if auth is not None else None,
                        auth.alpha if auth is not None else None,
                        cur.intent.value if cur is not None else None,
                    )
                    run.samples.append(s)
                    if on_sample is not None:
                        on_sample(s)
                await asyncio.sleep(0.1)
        finally:
            sp_task.cancel()

    async def main() -> tuple[Any, dict]:
        async with mock_link("px4", seed, boot_to_armable_s=0.5) as (gcs_end, _):
            run.flight = build_prepared(prep, connect=gcs_end, tasks=[probe])
            return await fly_prepared(prep, run.flight)

    run.result, run.summary = clock.run(main(), speedup=speedup)
    return run


def heading_deg(v_n: float, v_e: float) -> float:
    return math.degrees(math.atan2(v_e, v_n))


def displacement(a: Sample, b: Sample) -> tuple[float, float]:
    return b.pos_ned_m[0] - a.pos_ned_m[0], b.pos_ned_m[1] - a.pos_ned_m[1]


def write_replay(path: Path, rows: list[tuple[float, str, float]]) -> Path:
    lines = [CSV_HEADER, "t_s,label,confidence", *(f"{t:g},{lab},{c:g}" for t, lab, c in rows)]
    path.write_text("\n".join(lines) + "\n")
    return path


def forward_then_right(
    t_forward: tuple[float, float], t_right: tuple[float, float], period: float = 0.5
) -> list[tuple[float, str, float]]:
    rows = []
    t = t_forward[0]
    while t < t_forward[1]:
        rows.append((round(t, 3), "forward", 0.9))
        t += period
    t = t_right[0]
    while t < t_right[1]:
        rows.append((round(t, 3), "right", 0.9))
        t += period
    return rows


def assert_forward_then_right(run: Run, t_fwd_end: float, t_right_end: float) -> dict:
    """North along the first heading while 'forward' acts, then a clockwise turn towards east."""
    track = run.track_samples()
    assert track, "never reached the tracking phase"
    t0 = track[0].t_s
    start, mid, end = track[0], run.at(t0 + t_fwd_end), run.at(t0 + t_right_end)
    dn1, de1 = displacement(start, mid)
    dn2, de2 = displacement(mid, end)
    turn_deg = math.degrees(math.atan2(math.sin(end.yaw_rad - mid.yaw_rad), math.cos(end.yaw_rad - mid.yaw_rad)))
    figures = {
        "forward_leg_m": (round(dn1, 1), round(de1, 1)),
        "right_leg_m": (round(dn2, 1), round(de2, 1)),
        "yaw_turn_deg": round(turn_deg, 1),
        "yaw0_deg": round(math.degrees(start.yaw_rad), 1),
    }
    assert abs(start.yaw_rad) < math.radians(15), figures  # the mock takes off facing north
    assert dn1 > 8.0 and abs(de1) < 0.35 * dn1, figures  # 'forward': north
    assert 30.0 < turn_deg < 135.0, figures  # 'right': clockwise
    assert de2 > 4.0, figures  # ... and it moved east
    return figures


# ------------------------------------------------------------------------------------------ (b) replay


def test_brain_replay_forward_then_right_moves_north_then_turns_east(tmp_path):
    path = write_replay(tmp_path / "fr.csv", forward_then_right((0.0, 8.0), (8.0, 16.0)))
    wall = time.perf_counter()
    run = run_flight(["--control", "brain", "--bci", f"replay:{path}", "--track", "hover", "--duration", "20"], VIRTUAL)
    wall = time.perf_counter() - wall
    assert run.result.completed, run.result.exit_reason
    figures = assert_forward_then_right(run, 9.0, 20.0)
    assert run.summary["bci_commands_received"] == 32
    assert run.summary["bci_authority_fraction"] > 0.9  # brain mode: the brain has it all
    print(f"replay brain: {figures} wall {wall:.1f} s")


def test_shared_replay_gives_the_brain_authority_while_commands_are_fresh(tmp_path):
    # 'forward' agrees with the runway's first straight (north): the arbiter may hand over to the brain;
    # once the commands stop they go stale (1 s) and the assistant takes over again
    rows = [(round(0.5 * i, 3), "forward", 0.9) for i in range(2, 30)]  # t = 1.0 .. 14.5 s
    path = write_replay(tmp_path / "fwd.csv", rows)
    run = run_flight(["--control", "shared", "--bci", f"replay:{path}", "--duration", "25"], VIRTUAL)
    assert run.result.completed, run.result.exit_reason
    track = run.track_samples()
    t0 = track[0].t_s
    fresh = [s for s in track if 1.5 <= s.t_s - t0 <= 14.5]
    after = [s for s in track if s.t_s - t0 >= 17.0]
    brain_fresh = sum(s.holder == "brain" for s in fresh) / len(fresh)
    brain_after = sum(s.holder == "brain" for s in after) / len(after)
    assert all(s.bci == "forward" for s in fresh[5:])  # the commands were current
    assert brain_fresh > 0.5, brain_fresh
    assert brain_after == 0.0 and all(s.bci is None for s in after)
    assert run.summary["switches"] >= 2  # to the brain and back
    assert 0.1 < run.summary["bci_authority_fraction"] < 0.9
    # the brain's 'forward' flew north along the straight: progress, not a drift off the track
    dn, de = displacement(fresh[0], fresh[-1])
    assert dn > 25.0 and abs(de) < 5.0, (dn, de)
    print(
        f"shared replay: brain held {brain_fresh:.0%} while fresh, 0% after; {run.summary['switches']} "
        f"switches; moved {dn:.1f} m N, {de:.1f} m E while fresh"
    )


def _setpoint_key(sp: Any) -> tuple:
    def r(v: Any) -> Any:
        if v is None:
            return None
        if isinstance(v, (tuple, list)):
            return tuple(r(x) for x in v)
        return round(float(v), 9)

    return (r(sp.t_s), r(sp.pos_ned_m), r(sp.vel_ned_m_s), r(sp.acc_ned_m_s2), r(sp.yaw_rad), r(sp.yaw_rate_rad_s))


def _command_log(run: Run) -> list[tuple]:
    return [
        (round(e.t_s, 9), e.action, e.reason, e.label, round(float(e.confidence or 0.0), 12))
        for e in run.law.filter.log.entries
    ]


def test_record_then_replay_reproduces_the_setpoint_sequence(tmp_path):
    """--record a live source, then fly the recording: the same commands at the same times, the same setpoints."""
    rec = tmp_path / "session.jsonl"
    live = run_flight(
        [
            "--control",
            "shared",
            "--bci",
            "sim:accuracy=0.7,period=1.0,latency=0.3,seed=3",
            "--record",
            str(rec),
            "--duration",
            "20",
        ],
        VIRTUAL,
        seed=1,
    )
    assert live.result.completed, live.result.exit_reason
    assert live.summary["bci_commands_received"] >= 15
    lines = rec.read_text().splitlines()
    assert '"version"' in lines[0] and len(lines) - 1 == live.summary["bci_commands_received"]
    again = run_flight(["--control", "shared", "--bci", f"replay:{rec}", "--duration", "20"], VIRTUAL, seed=1)
    assert again.result.completed, again.result.exit_reason
    # the hygiene saw the same commands at the same session times, with the same outcome
    assert _command_log(live) == _command_log(again)
    assert live.summary["switches"] == again.summary["switches"]
    # setpoints: the same stamps and values; a live source's queue may order a command after the
    # streamer tick of the same instant where the replay orders it before, so compare by stamp
    a = {round(sp.t_s, 6): sp for sp in live.setpoints}
    b = {round(sp.t_s, 6): sp for sp in again.setpoints}
    common = sorted(set(a) & set(b))
    assert len(a) > 300 and len(common) >= 0.97 * max(len(a), len(b)), (len(a), len(b), len(common))
    # (that one tick of difference leaves the vehicle a few mm apart, which a PID step right after a
    # command's extra step can show as a brief velocity difference)
    diffs = sorted(max(abs(x - y) for x, y in zip(a[t].vel_ned_m_s, b[t].vel_ned_m_s)) for t in common)
    median, p95, worst = diffs[len(diffs) // 2], diffs[int(0.95 * len(diffs))], diffs[-1]
    assert median < 1e-3 and p95 < 0.1 and worst < 0.5, (median, p95, worst)
    end_gap = math.dist(live.samples[-1].pos_ned_m, again.samples[-1].pos_ned_m)
    assert end_gap < 0.1, end_gap
    # a recording of a recording is bit-identical: same source kind, same ordering
    rec2 = tmp_path / "again.csv"
    third = run_flight(
        ["--control", "shared", "--bci", f"replay:{rec}", "--record", str(rec2), "--duration", "20"], VIRTUAL, seed=1
    )
    fourth = run_flight(["--control", "shared", "--bci", f"replay:{rec2}", "--duration", "20"], VIRTUAL, seed=1)
    keys3 = [_setpoint_key(sp) for sp in third.setpoints]
    keys4 = [_setpoint_key(sp) for sp in fourth.setpoints]
    assert keys3 == keys4 and len(keys3) > 300
    print(
        f"record/replay: {len(common)}/{len(a)} setpoints at the same stamps, |dv| median {median:.1g} "
        f"p95 {p95:.2g} max {worst:.2g} m/s, "
        f"end gap {end_gap:.3f} m; csv re-record: {len(keys3)} identical setpoints; "
        f"{live.summary['bci_commands_received']} commands, {live.summary['switches']} switches"
    )


# ------------------------------------------------------------------------------ (a) pylsl outlets

OUTLET_SCRIPT = textwrap.dedent("""
    import sys, time
    import pylsl
    kind, name, sid, schedule, period, start = sys.argv[1:7]
    period = float(period)
    classes = ["forward", "left", "right", "hover"]
    if kind == "markers":
        info = pylsl.StreamInfo(name, "Markers", 1, pylsl.IRREGULAR_RATE, "string", sid)
    else:
        info = pylsl.StreamInfo(name, "Probabilities", len(classes), 1.0 / period, "float32", sid)
        chans = info.desc().append_child("channels")
        for c in classes:
            chans.append_child("channel").append_child_value("label", c)
    outlet = pylsl.StreamOutlet(info)
    print("ready", flush=True)
    if start == "wait":
        sys.stdin.readline()          # "go": the flight reached its tracking phase
    for part in schedule.split(","):
        label, wall_s = part.split(":")
        end = time.monotonic() + float(wall_s)
        while time.monotonic() < end:
            if kind == "markers":
                outlet.push_sample([label])
            else:
                outlet.push_sample([0.7 if c == label else 0.1 for c in classes])
            time.sleep(period)
    print("done", flush=True)
    while True:
        time.sleep(1.0)
""")


class Outlet:
    """A pylsl outlet in its own process playing `schedule` [(label, session seconds)] once told "go".
    `stop()` kills it (the stream vanishes, it is not closed), reaps it and closes its pipes; `processes` (the
    fixture) ends it at the latest at teardown, also one a thread started late."""

    def __init__(
        self,
        processes: Processes,
        kind: str,
        name: str,
        sid: str,
        schedule: list[tuple[str, float]],
        speedup: float,
        period_s: float = 0.5,
        wait: bool = True,
    ) -> None:
        sched = ",".join(f"{lab}:{dur / speedup:.3f}" for lab, dur in schedule)
        self.proc = processes.popen(
            [
                sys.executable,
                "-c",
                OUTLET_SCRIPT,
                kind,
                name,
                sid,
                sched,
                f"{period_s / speedup:.4f}",
                "wait" if wait else "now",
            ],
            stdin=subprocess.PIPE,
            stdout=subprocess.PIPE,
            stderr=subprocess.DEVNULL,
            text=True,
        )
        try:
            line = self.proc.stdout.readline()
        except BaseException:
            self.stop()
            raise
        if line.strip() != "ready":
            self.stop()
            raise RuntimeError(f"outlet did not start: {line!r}")
        self.started = False

    def go(self) -> None:
        if not self.started:
            self.started = True
            self.proc.stdin.write("go\n")
            self.proc.stdin.flush()

    def stop(self) -> None:
        end(self.proc, kill=True)


def lsl_names() -> tuple[str, str]:
    tag = uuid.uuid4().hex[:10]
    return f"bp-e2e-{tag}", f"bp-e2e-sid-{tag}"


@pytest.mark.needs("lsl")
@pytest.mark.parametrize("kind", ["markers", "probs"])
def test_brain_flight_from_a_pylsl_outlet_in_another_process(kind, processes):
    name, sid = lsl_names()
    outlet = Outlet(processes, kind, name, sid, [("forward", 8.0), ("right", 8.0)], LIVE_SPEEDUP)
    wall = time.perf_counter()
    try:
        run = run_flight(
            [
                "--control",
                "brain",
                "--bci",
                f"lsl:name={name},source_id={sid},timeout=10",
                "--track",
                "hover",
                "--duration",
                "20",
                "--speedup",
                str(LIVE_SPEEDUP),
            ],
            LIVE_SPEEDUP,
            on_sample=lambda s: outlet.go() if s.phase == "track" else None,
        )
    finally:
        outlet.stop()
    wall = time.perf_counter() - wall
    assert run.result.completed, run.result.exit_reason
    figures = assert_forward_then_right(run, 9.0, 20.0)
    received = run.summary["bci_commands_received"]
    assert received >= 20, received  # ~32 sent at 2 Hz session time
    assert run.summary["bci_hygiene"].get("dropped", 0) <= 3, run.summary["bci_hygiene"]
    print(f"lsl {kind} brain: {figures}, {received} commands, wall {wall:.1f} s")


@pytest.mark.needs("lsl")
def test_killing_the_lsl_outlet_hands_control_to_the_assistant_and_restarting_restores_it(caplog, processes):
    """Shared control on the runway from a marker outlet sending 'forward' (along the first straight)."""
    name, sid = lsl_names()
    speedup = LIVE_SPEEDUP
    outlet = Outlet(processes, "markers", name, sid, [("forward", 600.0)], speedup)
    events: dict[str, float] = {}
    outlets = [outlet]

    def restart() -> None:
        outlets.append(Outlet(processes, "markers", name, sid, [("forward", 600.0)], speedup, wait=False))

    def on_sample(s: Sample) -> None:
        if s.phase != "track":
            return
        events.setdefault("track", s.t_s)
        outlet.go()
        t = s.t_s - events["track"]
        if "killed" not in events and t >= 8.0:
            assert s.holder == "brain" and s.bci == "forward", s  # brain in control before the kill
            outlet.stop()
            events["killed"] = s.t_s
        if "killed" in events and "restart_requested" not in events and t >= 14.0:
            events["restart_requested"] = s.t_s
            threading.Thread(target=restart, daemon=True).start()  # don't stall the loop on process start

    caplog.set_level(logging.INFO)
    wall = time.perf_counter()
    try:
        run = run_flight(
            [
                "--control",
                "shared",
                "--bci",
                f"lsl:name={name},source_id={sid},timeout=10",
                "--duration",
                "40",
                "--speedup",
                str(speedup),
            ],
            speedup,
            on_sample=on_sample,
        )
    finally:
        for o in outlets:
            o.stop()
    wall = time.perf_counter() - wall
    assert run.result.completed, run.result.exit_reason
    killed = events["killed"]
    after_kill = [s for s in run.samples if s.t_s > killed]
    # the last sample arrived up to one period (0.5 s) before the kill. The hygiene filter calls it stale
    # after [bci] max_age_s; the arbiter hands over once the brain's last command is older than its own
    # stale age ([control] switching.score.stale_s)
    max_age = run.prep.config.bci.max_age_s
    arbiter_stale = run.prep.config.control.switching.score.stale_s
    stale = next(s for s in after_kill if s.bci is None)
    handed = next(s for s in after_kill if s.holder == "assistant")
    last_cmd = max(e.t_s for e in run.law.filter.log.entries if e.action == "accepted" and e.t_s <= stale.t_s)
    assert last_cmd <= killed + 0.5  # nothing new arrived once the outlet was gone
    assert stale.t_s - last_cmd <= max_age + 0.3, stale.t_s - last_cmd
    assert arbiter_stale - 0.2 <= handed.t_s - last_cmd <= arbiter_stale + 0.3, handed.t_s - last_cmd
    assert handed.bci is None
    log_text = caplog.text
    assert "authority -> assistant" in log_text
    # restarted: the adapter finds the new outlet and the brain gets its input (and authority) back
    restarted = events["restart_requested"]
    back = next((s for s in run.samples if s.t_s > restarted and s.bci == "forward"), None)
    assert back is not None, "brain input never came back"
    brain_again = next((s for s in run.samples if s.t_s > back.t_s and s.holder == "brain"), None)
    assert brain_again is not None
    assert run.flight.bci.adapter.losses >= 1 and run.flight.bci.adapter.connections >= 2
    assert "lsl stream lost" in log_text
    print(
        f"lsl kill/restart: stale {stale.t_s - last_cmd:.2f} s after the last command (max age {max_age:g} s), "
        f"assistant {handed.t_s - last_cmd:.2f} s after it (arbiter stale age {arbiter_stale:g} s), "
        f"brain input back {back.t_s - restarted:.1f} s after the restart, brain authority again at "
        f"+{brain_again.t_s - restarted:.1f} s; wall {wall:.1f} s"
    )


# ------------------------------------------------------------------ (c) keyboard on a pty, (d) zenoh


class Feeder:
    """Once `go()` is called, a thread calls `send(item)` every `period_s` (session time) per schedule."""

    def __init__(
        self,
        send: Callable[[str], None],
        schedule: list[tuple[str, float]],
        speedup: float,
        period_s: float = 0.5,
        then: Sequence[str] = (),
    ) -> None:
        self.send, self.schedule, self.speedup, self.period_s, self.then = send, schedule, speedup, period_s, then
        self.sent = 0
        self._go = threading.Event()
        self._stop = threading.Event()
        self.thread = threading.Thread(target=self._run, daemon=True)
        self.thread.start()

    def go(self) -> None:
        self._go.set()

    def _run(self) -> None:
        while not self._go.wait(0.05):
            if self._stop.is_set():
                return
        for item, duration in self.schedule:
            end = time.monotonic() + duration / self.speedup
            while time.monotonic() < end and not self._stop.is_set():
                self.send(item)
                self.sent += 1
                self._stop.wait(self.period_s / self.speedup)
        for item in self.then:
            if not self._stop.is_set():
                self.send(item)
                self.sent += 1

    def stop(self) -> None:
        self._stop.set()
        self.thread.join(5)


def test_shared_flight_from_the_keyboard_through_a_pty_and_q_lands():
    """Keys typed on a pty (the operator's terminal): 'w' along the runway gives the brain authority;
    after the presses stop the assistant has it back; 'q' ends the flight with a landing."""
    master, slave = os.openpty()
    path = os.ttyname(slave)
    speedup = LIVE_SPEEDUP
    feeder = Feeder(lambda key: os.write(master, key.encode()), [("w", 10.0)], speedup)
    marks: dict[str, float] = {}

    def on_sample(s: Sample) -> None:
        if s.phase != "track":
            return
        feeder.go()
        t = s.t_s - marks.setdefault("track", s.t_s)
        if t >= 16.0 and "q" not in marks:
            marks["q"] = t
            os.write(master, b"q")

    wall = time.perf_counter()
    try:
        run = run_flight(
            ["--control", "shared", "--bci", f"keyboard:tty={path}", "--duration", "60", "--speedup", str(speedup)],
            speedup,
            on_sample=on_sample,
        )
    finally:
        feeder.stop()
        os.close(master)
        os.close(slave)
    wall = time.perf_counter() - wall
    r = run.result
    assert not r.completed and "land requested by the BCI operator (keyboard)" in r.exit_reason, r.exit_reason
    track = run.track_samples()
    t0 = track[0].t_s
    pressing = [s for s in track if 1.0 <= s.t_s - t0 <= 10.0]
    brain = sum(s.holder == "brain" for s in pressing) / len(pressing)
    assert brain > 0.4 and all(s.bci == "forward" for s in pressing[3:]), brain
    quiet = [s for s in track if s.t_s - t0 >= 13.5]
    assert quiet and all(s.holder == "assistant" for s in quiet)
    assert 16.0 <= r.duration_s <= 17.5, (r.duration_s, marks)  # q typed 16 s into the track
    assert run.samples[-1].phase in ("landing", "landed")
    assert run.law.filter.log.count("accepted", "land") == 1
    print(
        f"keyboard shared: brain held {brain:.0%} while 'w' was pressed, assistant after; 'q' at "
        f"{r.duration_s:.1f} s on the track -> {r.exit_reason}; wall {wall:.1f} s"
    )


def _vehicle_config(tmp_path: Path, name: str) -> Path:
    path = tmp_path / "zenoh.toml"
    path.write_text(f'[zenoh]\nvehicle = "{name}"\n')
    return path


@pytest.mark.needs("zenoh")
def test_brain_flight_from_zenoh_published_by_another_process(tmp_path, processes, tcp_port):
    endpoint = f"tcp/127.0.0.1:{tcp_port}"
    key = f"brainpilot/e2e/{uuid.uuid4().hex[:8]}"
    pub = processes.popen(
        [str(Path(sys.executable).parent / "brainpilot"), "bci-publish", key, "--listen", endpoint, "--wait", "30"],
        stdin=subprocess.PIPE,
        stdout=subprocess.DEVNULL,
        stderr=subprocess.PIPE,
        text=True,
    )

    def send(label: str) -> None:
        pub.stdin.write(f"{label} 0.9\n")
        pub.stdin.flush()

    # and --zenoh: the flight's telemetry goes out to a viewer process listening on another port
    tele = f"tcp/127.0.0.1:{free_port(socket.SOCK_STREAM)}"
    viewer = processes.popen(
        [sys.executable, "-m", "gcs.sinks.zenoh", "--listen", tele, "--vehicle", "e2e"],
        stdout=subprocess.PIPE,
        stderr=subprocess.DEVNULL,
        text=True,
    )
    speedup = LIVE_SPEEDUP
    feeder = Feeder(send, [("forward", 8.0), ("right", 8.0)], speedup)
    wall = time.perf_counter()
    try:
        time.sleep(0.5)  # let the viewer bind its port
        run = run_flight(
            [
                "--control",
                "brain",
                "--bci",
                f"zenoh:{key},connect={endpoint}",
                "--track",
                "hover",
                "--duration",
                "20",
                "--speedup",
                str(speedup),
                "--zenoh",
                tele,
                "--config",
                str(_vehicle_config(tmp_path, "e2e")),
            ],
            speedup,
            on_sample=lambda s: feeder.go() if s.phase == "track" else None,
        )
    finally:
        feeder.stop()
        viewer.terminate()
        seen, _ = finish(viewer, timeout=10)  # what the viewer printed, to its end
        _, err = finish(pub, timeout=10)  # its stdin closed: the publisher ends
    wall = time.perf_counter() - wall
    assert run.result.completed, run.result.exit_reason
    figures = assert_forward_then_right(run, 9.0, 20.0)
    received = run.summary["bci_commands_received"]
    assert received >= 20, (received, err)
    kinds = {
        line.split(" ", 1)[0].rsplit("/", 1)[-1] for line in seen.splitlines() if line.startswith("brainpilot/e2e/")
    }
    assert {"state", "setpoint", "bci"} <= kinds, (kinds, seen[-500:])
    print(
        f"zenoh brain: {figures}, {received} of {feeder.sent} commands; --zenoh viewer got "
        f"{len(seen.splitlines())} samples of {sorted(kinds)}; wall {wall:.1f} s"
    )


@pytest.mark.parametrize("control,bci", [("auto", None), ("blend", "sim:accuracy=0.8,period=1.0,latency=0.3,seed=1")])
def test_auto_and_blend_fly_through_the_fly_wiring(control, bci):
    argv = ["--control", control, "--track", "line", "--speed", "4", *(["--bci", bci] if bci else [])]
    run = run_flight(argv, VIRTUAL)
    s = run.summary
    assert s["completed"], s["exit_reason"]
    assert s["control"] == control and s["rms_cross_track_m"] < 1.0
    if control == "auto":  # the assistant alone; a --bci would be ignored
        assert s["bci_commands_received"] == 0 and s["bci_authority_fraction"] == 0.0
        assert all(x.holder == "assistant" for x in run.track_samples() if x.holder)
    else:  # the blend shares authority: 0 < alpha < alpha_max
        assert s["bci_commands_received"] >= 10
        alpha_max = run.prep.config.control.blending.alpha_max
        assert 0.05 < s["bci_authority_fraction"] < alpha_max
        assert max(x.alpha for x in run.track_samples() if x.alpha is not None) <= alpha_max + 1e-9


def test_a_single_decoder_land_is_not_enough_two_within_two_seconds_land(tmp_path):
    """A decoder's LAND may be one stray trigger (integer codes carry confidence 1.0): it must be confirmed
    by a second LAND within 2 s; the keyboard's 'q' (a deliberate key) lands at once (test above)."""
    fwd = [(round(0.5 * i, 3), "forward", 0.9) for i in range(2, 20)]
    once = write_replay(tmp_path / "once.csv", sorted([*fwd, (4.25, "land", 0.95)]))
    run = run_flight(["--control", "shared", "--bci", f"replay:{once}", "--duration", "12"], VIRTUAL)
    assert run.result.completed, run.result.exit_reason
    log = run.law.filter.log
    assert log.count("gated", "land") == 1 and log.count("accepted", "land") == 0
    twice = write_replay(tmp_path / "twice.csv", sorted([*fwd, (4.25, "land", 0.95), (5.25, "land", 0.95)]))
    run = run_flight(["--control", "shared", "--bci", f"replay:{twice}", "--duration", "12"], VIRTUAL)
    assert not run.result.completed and "land requested by the BCI operator" in run.result.exit_reason
    assert 5.0 <= run.result.duration_s <= 6.5
    assert run.samples[-1].phase in ("landing", "landed")


@pytest.mark.needs("xdf")
def test_brain_flies_a_labrecorder_xdf_forward_then_right(tmp_path):
    """`--bci xdf:FILE,stream=NAME`: the decoder's marker stream of a recording that also holds EEG, replayed
    with its original timing: the same flight as the replay file of the same commands."""
    from tests.support.xdf_writer import XdfStream, write_xdf

    rows = forward_then_right((0.0, 8.0), (8.0, 16.0))
    t0 = 1234.5  # the recording's LSL clock
    marks = XdfStream("decoder", "Markers", "string", ["cmd"], source_id="dec", samples=[])
    marks.samples = [(t0 + 0.5 + t, [f"{lab}:{c:g}"]) for t, lab, c in rows]
    eeg = XdfStream("EEG", "EEG", "float32", ["C3", "C4"], nominal_srate=100.0, samples=[])
    eeg.samples = [(t0 + i / 100, [0.0, 0.0]) for i in range(1700)]
    path = write_xdf(tmp_path / "session.xdf", [eeg, marks])
    run = run_flight(
        ["--control", "brain", "--bci", f"xdf:{path},stream=decoder", "--track", "hover", "--duration", "20"],
        VIRTUAL,
    )
    assert run.result.completed, run.result.exit_reason
    assert_forward_then_right(run, 9.0, 20.0)
    assert run.summary["bci_commands_received"] == len(rows) == 32
    replayed = run_flight(
        [
            "--control",
            "brain",
            "--bci",
            f"replay:{write_replay(tmp_path / 'same.csv', rows)}",
            "--track",
            "hover",
            "--duration",
            "20",
        ],
        VIRTUAL,
    )
    assert replayed.summary["rms_cross_track_m"] == pytest.approx(run.summary["rms_cross_track_m"], abs=1e-9)
