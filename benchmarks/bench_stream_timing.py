"""Setpoint stream timing: inter-send intervals of SET_POSITION_TARGET_LOCAL_NED at 20 and 50 Hz, idle and with
the other core busy.

Method (benchmarks/rig.py): the GCS child flies `--control auto` (fuzzy-PID every tick, no BCI, so no
immediate sends move the schedule) against `brainpilot sim` over UDP at 1x on the loop `brainpilot fly` uses.
A probe around `MavlinkLink.send` records `time.monotonic()` right after each setpoint is handed to the socket.
Each flight's window is split: first IDLE_S seconds idle, then BUSY_S seconds with a CPU burner process
spinning (started and killed inside the window; it also ends by itself). The 0.5 s around the switch are not
counted. Jitter = |interval - period|. The issue asks for 60 s per case; this run uses IDLE_S/BUSY_S (see the
JSON) to keep `make bench` under 10 minutes. Other users' load on this shared machine is part of "idle".
"""

from __future__ import annotations

import numpy as np

from benchmarks.common import spread, write
from benchmarks.rig import fly_measured

IDLE_S = 15.0
BUSY_S = 15.0
TARGET_JITTER_P99_MS = 2.0


def main() -> None:
    results: dict = {
        "method": __doc__.split("Method (benchmarks/rig.py): ")[1].strip(),
        "idle_s": IDLE_S,
        "busy_s": BUSY_S,
        "requested_s_per_case": 60.0,
        "target_jitter_p99_ms_at_50hz": TARGET_JITTER_P99_MS,
        "cases": {},
    }
    print(
        f"   ({IDLE_S:g} s idle + {BUSY_S:g} s busy per rate, shortened from the issue's 60 s per case "
        f"to fit the 10-minute budget)"
    )
    for rate in (20.0, 50.0):
        res = fly_measured({"rate_hz": rate, "control": "auto", "measure_s": IDLE_S + BUSY_S, "busy_after_s": IDLE_S})
        sends = np.asarray(res["sends"])
        t_busy = res["busy_from_t"]
        period = 1.0 / rate
        for case, sel in (("idle", sends < t_busy - 0.5), ("busy", sends > t_busy + 0.5)):
            t = sends[sel]
            iv = np.diff(t)
            jitter_ms = np.abs(iv - period) * 1e3
            key = f"{int(rate)}hz_{case}"
            iv_s, j_s = spread(iv * 1e3), spread(jitter_ms)
            results["cases"][key] = {
                "interval_ms": iv_s,
                "jitter_ms": j_s,
                "achieved_rate_hz": (len(t) - 1) / (t[-1] - t[0]) if len(t) > 1 else 0.0,
                "late_over_5ms": int((iv - period > 0.005).sum()),
            }
            print(
                f"   {key:>10}: interval median {iv_s['median']:.2f} ms (min {iv_s['min']:.2f}, max "
                f"{iv_s['max']:.2f}); jitter p50 {j_s['median']:.3f} p99 {j_s['p99']:.3f} max {j_s['max']:.2f} ms "
                f"(n={j_s['n']}); {results['cases'][key]['achieved_rate_hz']:.2f} Hz"
            )
    write("stream_timing", results)


if __name__ == "__main__":
    main()
