"""GCS cost: CPU per control tick, process CPU % and peak RSS during a real-time flight.

Method (benchmarks/rig.py): the GCS runs alone in its own process (`python -m benchmarks.rig gcs`, the same
`gcs.flight.flight.Flight` and loop as `brainpilot fly`) with the full shared-control pipeline: `--control shared`,
the simulated operator `--bci sim:accuracy=0.8,period=1.0,latency=0.3,seed=0`, fuzzy-PID assistant and arbiter,
against `brainpilot sim` (another process) over UDP at 1x (PX4 ONBOARD telemetry: ~340 messages/s to parse).
Over a MEASURE_S window on the track: process CPU % = `time.process_time()` delta / wall delta (every thread,
including Rerun's worker); CPU per control tick = that CPU / control steps (everything the process does per
tick) and, separately, `time.thread_time()` around the control law's `step` (the law alone). Peak RSS = VmHWM
of the GCS process at exit (/proc/self/status; `getrusage(RUSAGE_SELF).ru_maxrss` is recorded as well, but on
Linux it inherits the spawning benchmark process's peak across exec, so it overstates). Absolute figures on a shared
machine.
"""

from __future__ import annotations

import os
import tempfile

from benchmarks.common import spread, write
from benchmarks.rig import fly_measured

MEASURE_S = 15.0
TARGET_CPU_PCT_20HZ_RERUN = 5.0
BCI = "sim:accuracy=0.8,period=1.0,latency=0.3,seed=0"


def main() -> None:
    results: dict = {
        "method": __doc__.split("Method (benchmarks/rig.py): ")[1].strip(),
        "measure_s": MEASURE_S,
        "target_cpu_pct_20hz_rerun_on": TARGET_CPU_PCT_20HZ_RERUN,
        "cases": {},
    }
    for rate in (20.0, 50.0):
        for rerun in (False, True):
            rrd = os.path.join(tempfile.gettempdir(), f"cost-{os.getpid()}-{int(rate)}.rrd") if rerun else None
            res = fly_measured({"rate_hz": rate, "control": "shared", "bci": BCI, "measure_s": MEASURE_S, "rerun": rrd})
            key = f"{int(rate)}hz_rerun_{'on' if rerun else 'off'}"
            steps = max(1, res["control_steps"])
            cpu_pct = 100.0 * res["window_cpu_s"] / res["window_wall_s"]
            law = spread(x * 1e6 for x in res["step_cpu_s"])
            case = {
                "cpu_pct_one_core": cpu_pct,
                "cpu_ms_per_tick_total": res["window_cpu_s"] / steps * 1e3,
                "law_step_us": law,
                "control_steps": res["control_steps"],
                "setpoints_sent": res["setpoints_sent"],
                "window_s": res["window_wall_s"],
                "peak_rss_mb": res["maxrss_kb"] / 1024.0,
                "ru_maxrss_mb": res["ru_maxrss_kb"] / 1024.0,
                "rrd_bytes": res.get("rrd_bytes"),
                "rerun_stats": res.get("rerun_stats"),
                "flight_exit": res["result"]["exit_reason"],
            }
            results["cases"][key] = case
            print(
                f"   {key:>16}: {cpu_pct:5.2f} % of one core; {case['cpu_ms_per_tick_total']:.3f} ms CPU per tick "
                f"(all threads, {steps} ticks); law step p50 {law['median']:.0f} us p99 {law['p99']:.0f} us; "
                f"peak RSS {case['peak_rss_mb']:.0f} MB"
            )
    on, off = results["cases"]["20hz_rerun_on"], results["cases"]["20hz_rerun_off"]
    results["rerun_cpu_ratio_20hz"] = on["cpu_pct_one_core"] / off["cpu_pct_one_core"]
    print(f"   Rerun on/off CPU ratio at 20 Hz: {results['rerun_cpu_ratio_20hz']:.2f}x (side by side)")
    write("gcs_cost", results)


if __name__ == "__main__":
    main()
