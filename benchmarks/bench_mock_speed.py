"""Speed of the mock's in-process stepped simulator (physics + control): simulated seconds per wall second.

Cases: 250 Hz and 500 Hz physics, hovering, and tracking a moving position+velocity+acceleration target on a
50 m circle at 4 m/s with a new `Target` every outer-loop tick (50 Hz, as a streaming GCS would), plus the
same with gusty wind. Five repeats each; median, min and max reported.
"""
from __future__ import annotations

import math
import time

from benchmarks.common import spread, write
from sitl_mock.sim import Simulator, Target

REPEATS = 5
SIM_SECONDS = 20.0


def _hover(physics_hz: int) -> float:
    sim = Simulator(physics_hz=physics_hz)
    sim.reset((0.0, 0.0, -10.0))
    sim.motors_armed = True
    sim.set_target(Target(pos_ned_m=(0.0, 0.0, -10.0), yaw_rad=0.0))
    sim.step(physics_hz)                                   # warm-up, not timed
    n = round(SIM_SECONDS * physics_hz)
    t0 = time.perf_counter()
    sim.step(n)
    wall = time.perf_counter() - t0
    return n * sim.dt_s / wall


def _track(physics_hz: int, gust_m_s: float = 0.0) -> float:
    radius, speed = 50.0, 4.0
    w = speed / radius
    sim = Simulator(physics_hz=physics_hz)
    sim.reset((radius, 0.0, -10.0))
    sim.motors_armed = True
    sim.set_wind((2.0, 1.0, 0.0), gust_m_s)
    sim.set_target(Target(pos_ned_m=(radius, 0.0, -10.0)))
    sim.step(physics_hz)
    ticks = round(SIM_SECONDS / sim.outer_dt_s)
    t = 0.0
    t0 = time.perf_counter()
    for _ in range(ticks):
        c, s = math.cos(w * t), math.sin(w * t)
        sim.set_target(Target(pos_ned_m=(radius * c, radius * s, -10.0), vel_ned_m_s=(-speed * s, speed * c, 0.0),
                              acc_ned_m_s2=(-speed * w * c, -speed * w * s, 0.0), yaw_rad=w * t + math.pi / 2))
        sim.step(sim.outer_every)
        t += sim.outer_dt_s
    wall = time.perf_counter() - t0
    return ticks * sim.outer_dt_s / wall


def main() -> None:
    results: dict = {"sim_seconds_per_run": SIM_SECONDS, "repeats": REPEATS, "unit": "simulated s per wall s"}
    for hz in (250, 500):
        for name, fn in (("hover", lambda: _hover(hz)), ("track", lambda: _track(hz)),
                         ("track_gusts", lambda: _track(hz, 1.5))):
            samples = [fn() for _ in range(REPEATS)]
            sp = spread(samples)
            key = f"{name}_{hz}hz"
            results[key] = sp
            results[f"{key}_us_per_step"] = 1e6 / (sp["median"] * hz)
            print(f"{key:>18}: median {sp['median']:7.0f}x real time (min {sp['min']:.0f}, max {sp['max']:.0f}), "
                  f"{1e6 / (sp['median'] * hz):5.1f} us per physics step")
    write("mock_speed", results)


if __name__ == "__main__":
    main()
