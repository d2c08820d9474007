"""BCI -> setpoint latency: from a pylsl outlet's push to the first SET_POSITION_TARGET_LOCAL_NED reflecting it
arriving on the mock's side of a real UDP socket.

Method (benchmarks/rig.py): a pylsl outlet process pushes "up"/"down" markers alternately every 0.25-0.45 s
(random gaps, so pushes land anywhere between stream ticks) and logs `time.monotonic()` just before each
`push_sample`. The GCS child flies `--control brain` with `--bci lsl:name=...` against `brainpilot sim`; in
brain mode up/down set the commanded vertical velocity to -/+0.5 m/s at once, so the first setpoint whose
`vz` has the new sign is the one reflecting the command. A relay process between GCS and mock timestamps
every SET_POSITION_TARGET_LOCAL_NED on arrival (monotonic clock, shared by all processes) and forwards it to
the mock. Latency = arrival - push. In each flight the GCS cycles 3 s blocks of
- `immediate`: the shipped path (the BCI pump's `SharedControl.push` accepts the command and wakes the control
  task, which recomputes and calls `SetpointStreamer.send_now()`, which sends at once unless immediate sends
  already used their 25 % share of the rate in the last second);
- `next_tick`: the plain fixed-rate alternative (`send_now` disabled: the command waits for the next stream tick),
so they are compared side by side on the same flight. Cases: 20 and 50 Hz, Rerun recording off and on
(`gcs.sinks.rerun.RerunSink("save=...")` + `viz.flight_task`). Also split: push -> `SharedControl.push` (LSL
transport and the adapter thread's hand-over to the loop) and `push` -> arrival (the GCS + socket).
"""

from __future__ import annotations

import bisect
import os
import tempfile

from benchmarks.common import spread, write
from benchmarks.rig import fly_measured

MEASURE_S = 24.0
TOGGLE_S = 3.0
TARGET_P99_MS = 5.0


def analyse(res: dict) -> dict:
    pushes = res["outlet"]["pushes"]
    arrivals = res["relay"]["arrivals"]
    commands = res["commands"]
    phases = res["phases"]
    arr_t = [a[0] for a in arrivals]
    cmd_t = [c[0] for c in commands]
    out: dict[str, dict[str, list[float]]] = {}
    unmatched = 0
    for t_push, label in pushes:
        phase = next((p for p in phases if p[0] <= t_push < p[1] - 0.1), None)
        if phase is None:
            continue
        want = -1.0 if label == "up" else 1.0
        i = bisect.bisect_right(arr_t, t_push)
        while i < len(arrivals) and not (arrivals[i][3] * want > 0.05):
            i += 1
        j = bisect.bisect_right(cmd_t, t_push)
        while j < len(commands) and commands[j][1] != label:
            j += 1
        if i >= len(arrivals) or arr_t[i] - t_push > 1.0:
            unmatched += 1
            continue
        d = out.setdefault(phase[2], {"total_ms": [], "lsl_ms": [], "gcs_ms": []})
        d["total_ms"].append((arr_t[i] - t_push) * 1e3)
        if j < len(commands) and cmd_t[j] <= arr_t[i]:
            d["lsl_ms"].append((cmd_t[j] - t_push) * 1e3)
            d["gcs_ms"].append((arr_t[i] - cmd_t[j]) * 1e3)
    return {"unmatched": unmatched, **{k: {m: spread(v) for m, v in d.items()} for k, d in out.items()}}


def main() -> None:
    results: dict = {
        "method": __doc__.split("Method (benchmarks/rig.py): ")[1].strip(),
        "target_p99_ms": TARGET_P99_MS,
        "measure_s_per_flight": MEASURE_S,
        "cases": {},
    }
    for rate in (20.0, 50.0):
        for rerun in (False, True):
            name = f"lat-{os.getpid()}-{int(rate)}-{int(rerun)}"
            rrd = os.path.join(tempfile.gettempdir(), f"{name}.rrd") if rerun else None
            res = fly_measured(
                {
                    "rate_hz": rate,
                    "control": "brain",
                    "bci": f"lsl:name={name}",
                    "altitude_m": 5.0,
                    "measure_s": MEASURE_S,
                    "toggle_send_now_s": TOGGLE_S,
                    "rerun": rrd,
                },
                relay=True,
                outlet=name,
            )
            a = analyse(res)
            key = f"{int(rate)}hz_rerun_{'on' if rerun else 'off'}"
            a["immediate_sends"] = res.get("immediate_sends")
            a["setpoints_sent"] = res.get("setpoints_sent")
            results["cases"][key] = a
            for mode in ("immediate", "next_tick"):
                s = a.get(mode, {}).get("total_ms", {"n": 0})
                if not s.get("n"):
                    print(f"   {key:>18} {mode:>9}: no samples")
                    continue
                lsl, gcs = a[mode]["lsl_ms"], a[mode]["gcs_ms"]
                print(
                    f"   {key:>18} {mode:>9}: push->arrival p50 {s['median']:6.2f} p99 {s['p99']:6.2f} "
                    f"max {s['max']:6.2f} ms (n={s['n']}); LSL p50 {lsl['median']:.2f} p99 {lsl['p99']:.2f}, "
                    f"GCS p50 {gcs['median']:.2f} p99 {gcs['p99']:.2f} ms"
                )
            imm = a.get("immediate", {}).get("total_ms", {}).get("median")
            nxt = a.get("next_tick", {}).get("total_ms", {}).get("median")
            if imm and nxt:
                a["median_ratio_next_tick_over_immediate"] = nxt / imm
    write("latency", results)


if __name__ == "__main__":
    main()
