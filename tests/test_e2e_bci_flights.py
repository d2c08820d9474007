"""End-to-end BCI flights through `brainpilot fly`'s composition root (`gcs.fly.prepare` + `fly_prepared`).

The flags are parsed by the real `brainpilot` parser and validated by `gcs.fly.prepare`; the flight runs
in-process against the bundled mock (`sitl_mock.runner.MockVehicle`) joined by an in-memory MAVLink pipe on
the same loop: virtual time for replay files (stepped, deterministic), `gcs.clock.ScaledTimeLoop` for the
live sources that run in other processes or threads (pylsl outlets, a zenoh publisher, a keyboard on a pty).
Each test asserts that the vehicle did what the commands asked (moved along / turned the right way, or the
arbiter gave the brain authority while its commands were fresh).
"""
from __future__ import annotations

import asyncio
import logging
import math
import os
import subprocess
import sys
import textwrap
import time
import uuid
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Callable

import pytest

from bci_adapters.replay import CSV_HEADER
from gcs import clock
from gcs.cli import build_parser
from gcs.fly import fly_prepared, prepare
from sitl_mock.loopback import loopback_pair
from sitl_mock.runner import MockVehicle
from tests.conftest import free_port

ROOT = Path(__file__).resolve().parent.parent
VIRTUAL = float("inf")
LIVE_SPEEDUP = 3.0            # live sources: session time runs 3x wall time (a 30 s flight in ~10 s wall)


@dataclass
class Sample:
    t_s: float
    phase: str
    pos_ned_m: tuple
    yaw_rad: float
    holder: str | None
    alpha: float | None
    bci: str | None          # the hygiene filter's current (fresh) command intent, None if stale/none


@dataclass
class Run:
    result: Any
    summary: dict
    samples: list[Sample] = field(default_factory=list)
    setpoints: list = field(default_factory=list)
    prep: Any = None

    def track_samples(self) -> list[Sample]:
        return [s for s in self.samples if s.phase == "track"]

    def at(self, t_s: float) -> Sample:
        return min(self.samples, key=lambda s: abs(s.t_s - t_s))


def fly_args(*argv: str):  # type: ignore[no-untyped-def]
    return build_parser().parse_args(["fly", "--connect", "udpin:127.0.0.1:1", *argv])


def run_flight(argv: list[str], speedup: float, on_sample: Callable[[Sample, Any], None] | None = None,
               seed: int = 0) -> Run:
    """Validate `argv` like `brainpilot fly`, then fly the mock in-process; sample the vehicle every 0.1 s."""
    prep = prepare(fly_args(*argv))
    run = Run(None, {}, prep=prep)

    async def probe() -> None:
        loop = asyncio.get_running_loop()
        while prep.holder.get("flight") is None:
            await asyncio.sleep(0.05)
        flight = prep.holder["flight"]
        law = prep.law

        async def setpoints() -> None:
            async for sp in flight.streamer.sent.subscribe(maxsize=100000):
                run.setpoints.append(sp)

        sp_task = asyncio.create_task(setpoints())
        try:
            while True:
                now = loop.time()
                st = flight.session.state
                out = law.output if law is not None else None
                cur = law.filter.current(now) if law is not None else None
                s = Sample(now, flight.phase, tuple(st.pos_ned_m), st.yaw_rad,
                           out.authority.holder if out is not None else None,
                           out.authority.alpha if out is not None else None,
                           cur.intent.value if cur is not None else None)
                run.samples.append(s)
                if on_sample is not None:
                    on_sample(s, flight)
                await asyncio.sleep(0.1)
        finally:
            sp_task.cancel()

    async def main():  # type: ignore[no-untyped-def]
        gcs_end, vehicle_end = loopback_pair()
        async with MockVehicle("px4", [vehicle_end], seed=seed, boot_to_armable_s=0.5):
            task = asyncio.create_task(probe())
            try:
                return await fly_prepared(prep, connect=gcs_end)
            finally:
                task.cancel()

    prep.holder["flight"] = None            # set by fly_prepared once the Flight exists
    run.result, run.summary = clock.run(main(), speedup=speedup)
    return run


def heading_deg(v_n: float, v_e: float) -> float:
    return math.degrees(math.atan2(v_e, v_n))


def displacement(a: Sample, b: Sample) -> tuple[float, float]:
    return b.pos_ned_m[0] - a.pos_ned_m[0], b.pos_ned_m[1] - a.pos_ned_m[1]


def write_replay(path: Path, rows: list[tuple[float, str, float]]) -> Path:
    lines = [CSV_HEADER, "t_s,label,confidence"] + [f"{t:g},{lab},{c:g}" for t, lab, c in rows]
    path.write_text("\n".join(lines) + "\n")
    return path


def forward_then_right(t_forward: tuple[float, float], t_right: tuple[float, float], period: float = 0.5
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
    figures = {"forward_leg_m": (round(dn1, 1), round(de1, 1)), "right_leg_m": (round(dn2, 1), round(de2, 1)),
               "yaw_turn_deg": round(turn_deg, 1), "yaw0_deg": round(math.degrees(start.yaw_rad), 1)}
    assert abs(start.yaw_rad) < math.radians(15), figures          # the mock takes off facing north
    assert dn1 > 8.0 and abs(de1) < 0.35 * dn1, figures              # 'forward': north
    assert 30.0 < turn_deg < 135.0, figures                           # 'right': clockwise
    assert de2 > 4.0, figures                                         # ... and it moved east
    return figures


# ------------------------------------------------------------------------------------------ (b) replay

def test_brain_replay_forward_then_right_moves_north_then_turns_east(tmp_path):
    path = write_replay(tmp_path / "fr.csv", forward_then_right((0.0, 8.0), (8.0, 16.0)))
    wall = time.perf_counter()
    run = run_flight(["--control", "brain", "--bci", f"replay:{path}", "--track", "hover", "--duration", "20"],
                     VIRTUAL)
    wall = time.perf_counter() - wall
    assert run.result.completed, run.result.exit_reason
    figures = assert_forward_then_right(run, 9.0, 20.0)
    assert run.summary["bci_commands_received"] == 32
    assert run.summary["bci_authority_fraction"] > 0.9           # brain mode: the brain has it all
    print(f"replay brain: {figures} wall {wall:.1f} s")


def test_shared_replay_gives_the_brain_authority_while_commands_are_fresh(tmp_path):
    # 'forward' agrees with the runway's first straight (north): the arbiter may hand over to the brain;
    # once the commands stop they go stale (1 s) and the assistant takes over again
    rows = [(round(0.5 * i, 3), "forward", 0.9) for i in range(2, 30)]          # t = 1.0 .. 14.5 s
    path = write_replay(tmp_path / "fwd.csv", rows)
    run = run_flight(["--control", "shared", "--bci", f"replay:{path}", "--duration", "25"], VIRTUAL)
    assert run.result.completed, run.result.exit_reason
    track = run.track_samples()
    t0 = track[0].t_s
    fresh = [s for s in track if 1.5 <= s.t_s - t0 <= 14.5]
    after = [s for s in track if s.t_s - t0 >= 17.0]
    brain_fresh = sum(s.holder == "brain" for s in fresh) / len(fresh)
    brain_after = sum(s.holder == "brain" for s in after) / len(after)
    assert all(s.bci == "forward" for s in fresh[5:])                 # the commands were current
    assert brain_fresh > 0.5, brain_fresh
    assert brain_after == 0.0 and all(s.bci is None for s in after)
    assert run.summary["switches"] >= 2                               # to the brain and back
    assert 0.1 < run.summary["bci_authority_fraction"] < 0.9
    # the brain's 'forward' flew north along the straight: progress, not a drift off the track
    dn, de = displacement(fresh[0], fresh[-1])
    assert dn > 25.0 and abs(de) < 5.0, (dn, de)
    print(f"shared replay: brain held {brain_fresh:.0%} while fresh, 0% after; {run.summary['switches']} "
          f"switches; moved {dn:.1f} m N, {de:.1f} m E while fresh")


def _setpoint_key(sp: Any) -> tuple:
    def r(v: Any) -> Any:
        if v is None:
            return None
        if isinstance(v, (tuple, list)):
            return tuple(r(x) for x in v)
        return round(float(v), 9)
    return (r(sp.t_s), r(sp.pos_ned_m), r(sp.vel_ned_m_s), r(sp.acc_ned_m_s2), r(sp.yaw_rad), r(sp.yaw_rate_rad_s))


def _command_log(run: Run) -> list[tuple]:
    return [(round(e.t_s, 9), e.action, e.reason, e.label, round(float(e.confidence or 0.0), 12))
            for e in run.prep.law.filter.log.entries]


def test_record_then_replay_reproduces_the_setpoint_sequence(tmp_path):
    """--record a live source, then fly the recording: the same commands at the same times, the same setpoints."""
    rec = tmp_path / "session.jsonl"
    live = run_flight(["--control", "shared", "--bci", "sim:accuracy=0.7,period=1.0,latency=0.3,seed=3",
                       "--record", str(rec), "--duration", "20"], VIRTUAL, seed=1)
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
    third = run_flight(["--control", "shared", "--bci", f"replay:{rec}", "--record", str(rec2), "--duration", "20"],
                       VIRTUAL, seed=1)
    fourth = run_flight(["--control", "shared", "--bci", f"replay:{rec2}", "--duration", "20"], VIRTUAL, seed=1)
    keys3 = [_setpoint_key(sp) for sp in third.setpoints]
    keys4 = [_setpoint_key(sp) for sp in fourth.setpoints]
    assert keys3 == keys4 and len(keys3) > 300
    print(f"record/replay: {len(common)}/{len(a)} setpoints at the same stamps, |dv| median {median:.1g} "
          f"p95 {p95:.2g} max {worst:.2g} m/s, "
          f"end gap {end_gap:.3f} m; csv re-record: {len(keys3)} identical setpoints; "
          f"{live.summary['bci_commands_received']} commands, {live.summary['switches']} switches")
