"""Flight speed: one whole experiment flight, in flight-seconds per CPU-second (and per wall second).

Method: `gcs.app.experiment.fly_one` of the default `RunSpec` (shared control, BCI accuracy 0.8, seed 0, one lap
of the runway, calm air, PX4 personality; `keep_series=False`), i.e. one flight of `brainpilot experiment runway`:
the GCS and the in-process mock in one process on `VirtualTimeLoop`, real MAVLink (pymavlink's generated
dialect) both ways over the loopback pipe. Flight-seconds are the loop (virtual) time the flight took, from
`fly_one`'s start to its end (boot, takeoff, the lap, landing). CPU time is `time.process_time()` of this
process around the flight (the machine is shared: CPU time shows the code's own speed when others load the
cores; wall time is reported beside it). Modules are imported before the first timed flight. REPEATS flights;
median, min and max. The figure measured on the base commit (before the flight-speed work) is read from
`benchmarks/results/flight_speed_base.json` and printed beside today's ("before X×, now Y×"): both moved
with the machine's load, so compare runs made close together.
"""

from __future__ import annotations

import asyncio
import json
import time

from benchmarks.common import RESULTS, spread, write

REPEATS = 3
BASE_FILE = RESULTS / "flight_speed_base.json"


def _spec():
    from gcs.app.experiment import RunSpec

    return RunSpec(control="shared", accuracy=0.8, trial=0, seed=0, keep_series=False)


def fly_timed() -> tuple[float, float, float, dict]:
    """(flight s, CPU s, wall s, run record) of one experiment flight on a fresh virtual-time loop."""
    from gcs.app.experiment import fly_one
    from gcs.core import clock

    async def flight() -> tuple[float, dict]:
        loop = asyncio.get_running_loop()
        t0 = loop.time()
        rec = await fly_one(_spec())
        return loop.time() - t0, rec

    w0, c0 = time.perf_counter(), time.process_time()
    flight_s, rec = clock.run(flight(), float("inf"))
    return flight_s, time.process_time() - c0, time.perf_counter() - w0, rec


def _warm_imports() -> None:
    """Import what `fly_one` imports lazily, so the first timed flight does not pay for it."""
    import bci_adapters.sim
    import bci_adapters.sim_operator  # noqa: F401
    import controllers.shared  # noqa: F401
    import gcs.flight.build
    import gcs.flight.pipeline  # noqa: F401
    import sitl_mock.runner  # noqa: F401


def base_figure() -> dict | None:
    try:
        return json.loads(BASE_FILE.read_text())
    except (OSError, ValueError):
        return None


def main() -> None:
    _warm_imports()
    samples = [fly_timed() for _ in range(REPEATS)]
    flight_s = samples[0][0]
    per_cpu = spread(s[0] / s[1] for s in samples)
    per_wall = spread(s[0] / s[2] for s in samples)
    rms = samples[0][3]["rms_cross_track_m"]
    assert all(s[3]["rms_cross_track_m"] == rms for s in samples), "the flight is deterministic for its seed"
    base = base_figure()
    before = f"before {base['per_cpu_s']['median']:.1f}x ({base['commit']}), " if base else ""
    print(
        f"   one flight: {flight_s:.1f} flight s, RMS cross-track {rms:.4f} m; flight s per CPU s: {before}"
        f"now {per_cpu['median']:.1f}x (min {per_cpu['min']:.1f}, max {per_cpu['max']:.1f}); per wall s "
        f"{per_wall['median']:.1f}x; {flight_s / per_cpu['median']:.2f} CPU s per flight"
    )
    write(
        "flight_speed",
        {
            "method": "fly_one(RunSpec('shared', 0.8, trial=0, seed=0, keep_series=False)) on VirtualTimeLoop",
            "repeats": REPEATS,
            "unit": "flight s per CPU s (process_time) / per wall s",
            "flight_s": flight_s,
            "rms_cross_track_m": rms,
            "per_cpu_s": per_cpu,
            "per_wall_s": per_wall,
            "cpu_s_per_flight": flight_s / per_cpu["median"],
            "base": base,
        },
    )


if __name__ == "__main__":
    main()
