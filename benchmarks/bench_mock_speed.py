"""Speed of the mock's in-process stepped simulator (physics + control): simulated seconds per wall second.

Cases: 250 Hz and 500 Hz physics, hovering, and tracking a moving position+velocity+acceleration target on a
50 m circle at 4 m/s with a new `Target` every outer-loop tick (50 Hz, as a streaming GCS would), plus the
same with gusty wind. Five repeats each; median, min and max reported, against wall time and against this
process's CPU time (the machine is shared: CPU time shows the code's own speed when others load the cores).
"""

from __future__ import annotations

import math
import time
from functools import partial

from benchmarks.common import spread, write
from sitl_mock.sim import Simulator, Target

REPEATS = 5
SIM_SECONDS = 20.0


def _timed(fn) -> tuple[float, float]:
    """(wall s, CPU s) spent in fn()."""
    w0, c0 = time.perf_counter(), time.process_time()
    fn()
    return time.perf_counter() - w0, time.process_time() - c0


def _hover(physics_hz: int) -> tuple[float, float]:
    sim = Simulator(physics_hz=physics_hz)
    sim.reset((0.0, 0.0, -10.0))
    sim.motors_armed = True
    sim.set_target(Target(pos_ned_m=(0.0, 0.0, -10.0), yaw_rad=0.0))
    sim.step(physics_hz)  # warm-up, not timed
    n = round(SIM_SECONDS * physics_hz)
    wall, cpu = _timed(lambda: sim.step(n))
    return n * sim.dt_s / wall, n * sim.dt_s / cpu


def _track(physics_hz: int, gust_m_s: float = 0.0) -> tuple[float, float]:
    radius, speed = 50.0, 4.0
    w = speed / radius
    sim = Simulator(physics_hz=physics_hz)
    sim.reset((radius, 0.0, -10.0))
    sim.motors_armed = True
    sim.set_wind((2.0, 1.0, 0.0), gust_m_s)
    sim.set_target(Target(pos_ned_m=(radius, 0.0, -10.0)))
    sim.step(physics_hz)
    ticks = round(SIM_SECONDS / sim.outer_dt_s)

    def run() -> None:
        t = 0.0
        for _ in range(ticks):
            c, s = math.cos(w * t), math.sin(w * t)
            sim.set_target(
                Target(
                    pos_ned_m=(radius * c, radius * s, -10.0),
                    vel_ned_m_s=(-speed * s, speed * c, 0.0),
                    acc_ned_m_s2=(-speed * w * c, -speed * w * s, 0.0),
                    yaw_rad=w * t + math.pi / 2,
                )
            )
            sim.step(sim.outer_every)
            t += sim.outer_dt_s

    wall, cpu = _timed(run)
    return ticks * sim.outer_dt_s / wall, ticks * sim.outer_dt_s / cpu


def main() -> None:
    results: dict = {"sim_seconds_per_run": SIM_SECONDS, "repeats": REPEATS, "unit": "simulated s per wall s"}
    for hz in (250, 500):
        for name, fn in (
            ("hover", partial(_hover, hz)),
            ("track", partial(_track, hz)),
            ("track_gusts", partial(_track, hz, 1.5)),
        ):
            samples = [fn() for _ in range(REPEATS)]
            wall, cpu = spread(s[0] for s in samples), spread(s[1] for s in samples)
            key = f"{name}_{hz}hz"
            results[key] = wall
            results[f"{key}_cpu"] = cpu
            results[f"{key}_us_per_step_cpu"] = 1e6 / (cpu["median"] * hz)
            print(
                f"{key:>18}: median {wall['median']:5.0f}x real time (min {wall['min']:.0f}, max {wall['max']:.0f});"
                f" per CPU s {cpu['median']:5.0f}x (min {cpu['min']:.0f}, max {cpu['max']:.0f}),"
                f" {1e6 / (cpu['median'] * hz):5.1f} us CPU per physics step"
            )
    write("mock_speed", results)


if __name__ == "__main__":
    main()
