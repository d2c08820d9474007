"""BCI -> setpoint latency: from a pylsl outlet's push to the first SET_POSITION_TARGET_LOCAL_NED reflecting it
on the mock's side of a real UDP socket, the path at the start of this session (2beff34) and the new one side by
side, with pylsl's default and a synchronous outlet, and the LSL adapter's two pull paths.

Method (benchmarks/rig.py): a pylsl outlet process pushes "up"/"down" markers alternately every 0.25-0.45 s
(random gaps, so pushes land anywhere between stream ticks) and logs `time.monotonic()` just before each
`push_sample`. The GCS child flies `--control brain` with `--bci lsl:name=...,pull=P` against `brainpilot sim`
with Rerun recording on (`gcs.sinks.rerun.RerunSink("save=...")` + `viz.flight_task`); in brain mode up/down
set the commanded vertical velocity to -/+0.5 m/s at once, so the first setpoint whose `vz` has the new sign is
the one reflecting the command. A relay process between GCS and mock forwards every datagram; for each
SET_POSITION_TARGET_LOCAL_NED it logs the kernel's receive timestamp of the datagram on its socket
(SO_TIMESTAMPNS: CLOCK_REALTIME, taken as the loopback packet enters the receive path inside the GCS's sendto;
converted to CLOCK_MONOTONIC, the clock every process logs in, with the offset between the two read right after)
and, as before, its own wake-up time (which adds the relay's scheduling). Latency = the kernel's arrival - push,
on the shipped send path (the BCI pump wakes the control task, which steps and calls
`SetpointStreamer.send_now()`); the relay's wake-up figure is reported alongside. Cases: 20 and 50 Hz, each with
`pull=thread` (the adapter's thread pulls and hands each sample to the loop with `call_soon_threadsafe`; one
flight alternating 1.5 s blocks of the path at the start of this session, 2beff34, `benchmarks.rig.PathSwitch`,
and the new one, so both meet the same load), the same with a synchronous outlet (the decoder's choice:
`transport_flags=pylsl.transp_sync_blocking`, no liblsl send thread; liblsl makes those for numeric formats
only, so that outlet pushes int32 marker codes), and `pull=loop` (the new path; the loop
pulls the inlet with `pull_chunk(timeout=0.0)`, polled on every wake-up and at least every 1 ms), in consecutive
flights, the order alternating. Pushes within 0.1 s of a block's edges are left out. Each latency is split by
probes in the GCS: push -> the sample taken in (`liblsl`: the inlet thread's hand-over, or the loop's pull), ->
`SharedControl.push` (`handoff`: the hop to the loop, decoding, the pump), -> arrival (`gcs`: control step,
streamer, socket; split into `wake`, -> the control task's wake-up step begins, and `step`, -> arrival).
"""

from __future__ import annotations

import bisect
import os
import tempfile

from benchmarks.common import spread, write
from benchmarks.rig import fly_measured

MEASURE_S = 24.0  # pull=loop flights
TOGGLED_S = 44.0  # pull=thread flights: the previous path (2beff34) and the new one, in alternate blocks
BLOCK_S = 1.5
GUARD_S = 0.1  # pushes this close to a block's edges are left out (the path changed under them)
TARGET_P99_MS = 2.0
# (pull, outlet): the adapter's two pulls with pylsl's default outlet, and the default pull with a synchronous
# outlet (the decoder's choice: `transport_flags=pylsl.transp_sync_blocking`, docs/adapters.md)
CASES = (("thread", "default"), ("thread", "sync"), ("loop", "default"))
LEGS = ("liblsl", "handoff", "gcs", "wake", "step")
STEP_PARTS = (("law", "law_ms"), ("streamer+pack", "streamer_ms"), ("sendto", "sendto_ms"))
LEGEND = """\
   push->socket: a pylsl outlet's push_sample -> the kernel's receive stamp of the first SET_POSITION_TARGET_LOCAL_NED
   reflecting it on the mock's socket (Rerun on), ms p50/p99 over n commands; target p99 <= {target:g} ms.
   'previous' = the path at the start of this session (2beff34), 'new' = the shipped one, in alternate {block:g} s
   blocks of the same flight (same load). outlet 'sync': the decoder's outlet is synchronous (no liblsl send
   thread; liblsl makes those for numeric streams only: int32 marker codes 4/5 instead of the strings up/down).
   legs p50/p99: liblsl = push -> the sample leaves liblsl in the GCS; handoff = -> SharedControl.push (decode,
   the pump); gcs = -> arrival, split into wake = -> the control task's wake-up step begins (loop passes),
   step = -> arrival (law, envelope, encode, sendto); its wake-up steps: every wake-up step's law, streamer (choose,
   envelope, encode, pack) and sendto call. load = 1-minute load average (2 cores here)."""


def _first_at_or_after(ts: list[float], t: float, until: float) -> float | None:
    i = bisect.bisect_left(ts, t)
    return ts[i] if i < len(ts) and ts[i] <= until else None


def analyse(res: dict) -> dict:
    """Per send path ("phases" of a toggling flight; else one "immediate" phase over the window): total
    latency and its legs, in ms."""
    pushes = res["outlet"]["pushes"]
    arrivals = res["relay"]["arrivals"]
    commands = res["commands"]
    phases = res.get("phases") or [(res["window_t0"], res["window_t1"], "immediate")]
    # the sample leaves liblsl: in the inlet thread (pull=thread) or in the loop's pull (pull=loop)
    taken = res.get("lsl_thread") or res.get("lsl_loop") or []
    arr_t = [a[0] for a in arrivals]
    cmd_t = [c[0] for c in commands]
    wakes = res.get("wake_steps") or []  # the control task's wake-up steps begin (time.monotonic())
    out: dict[str, dict[str, list[float]]] = {}
    unmatched = 0
    for t_push, label in pushes:
        phase = next((p for p in phases if p[0] + GUARD_S <= t_push < p[1] - GUARD_S), None)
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
        d = out.setdefault(
            phase[2],
            {
                "total_ms": [],
                "wakeup_total_ms": [],
                "lsl_ms": [],
                "gcs_ms": [],
                "liblsl_ms": [],
                "handoff_ms": [],
                "wake_ms": [],
                "step_ms": [],
            },
        )
        d["total_ms"].append((arr_t[i] - t_push) * 1e3)
        if len(arrivals[i]) > 4:  # the relay's own wake-up (the arrival as measured before the kernel's stamps)
            d["wakeup_total_ms"].append((arrivals[i][4] - t_push) * 1e3)
        if j < len(commands) and cmd_t[j] <= arr_t[i]:
            d["lsl_ms"].append((cmd_t[j] - t_push) * 1e3)
            d["gcs_ms"].append((arr_t[i] - cmd_t[j]) * 1e3)
            t_wake = _first_at_or_after(wakes, cmd_t[j], arr_t[i])
            if t_wake is not None:
                d["wake_ms"].append((t_wake - cmd_t[j]) * 1e3)
                d["step_ms"].append((arr_t[i] - t_wake) * 1e3)
            t_in = _first_at_or_after(taken, t_push, cmd_t[j])
            if t_in is not None:
                d["liblsl_ms"].append((t_in - t_push) * 1e3)
                d["handoff_ms"].append((cmd_t[j] - t_in) * 1e3)
    # where a wake-up step's time goes (probe_step: start, law stepped, frame packed, sendto returned), per path
    parts: dict[str, dict[str, list[float]]] = {}
    for p in res.get("step_parts") or []:
        phase = next((ph for ph in phases if ph[0] + GUARD_S <= p[0] < ph[1] - GUARD_S), None)
        if phase is None or len(p) != 4:  # outside the window, or a wake-up step that sent nothing
            continue
        d = parts.setdefault(phase[2], {"law_ms": [], "streamer_ms": [], "sendto_ms": []})
        d["law_ms"].append((p[1] - p[0]) * 1e3)
        d["streamer_ms"].append((p[2] - p[1]) * 1e3)
        d["sendto_ms"].append((p[3] - p[2]) * 1e3)
    # per path: the spreads, and the raw latencies (ms, push order) so runs can be pooled
    return {
        "unmatched": unmatched,
        **{
            k: {
                **{m: spread(v) for m, v in d.items()},
                "raw_total_ms": d["total_ms"],
                "wake_step_parts": {m: spread(v) for m, v in parts.get(k, {}).items()},
            }
            for k, d in out.items()
        },
    }


def main() -> None:
    results: dict = {
        "method": __doc__.split("Method (benchmarks/rig.py): ")[1].strip(),
        "target_p99_ms": TARGET_P99_MS,
        "measure_s_per_flight": MEASURE_S,
        "load_before": os.getloadavg(),
        "cases": {},
    }
    print(LEGEND.format(target=TARGET_P99_MS, block=BLOCK_S), flush=True)
    verdicts: list[str] = []
    k = 0
    for rate in (20.0, 50.0):
        for pull, outlet in CASES if k % 2 == 0 else CASES[::-1]:
            k += 1
            name = f"lat-{os.getpid()}-{int(rate)}-{pull}-{outlet}"
            rrd = os.path.join(tempfile.gettempdir(), f"{name}.rrd")
            load = os.getloadavg()[0]
            spec = {
                "rate_hz": rate,
                "control": "brain",
                "bci": f"lsl:name={name},pull={pull}",
                "altitude_m": 5.0,
                "measure_s": MEASURE_S,
                "rerun": rrd,
                "probe_step": True,
            }
            if pull == "thread":  # the default pull, side by side with the previous path (benchmarks.rig.PathSwitch)
                spec.update(measure_s=TOGGLED_S, toggle_path_s=BLOCK_S)
            res = fly_measured(spec, relay=True, outlet=name, sync_outlet=outlet == "sync")
            a = analyse(res)
            key = f"{int(rate)}hz_rerun_on_pull_{pull}" + ("_sync_outlet" if outlet == "sync" else "")
            a["outlet"] = outlet
            a["immediate_sends"] = res.get("immediate_sends")
            a["setpoints_sent"] = res.get("setpoints_sent")
            a["cpu_pct"] = 100.0 * res["window_cpu_s"] / res["window_wall_s"]
            a["load_1min"] = [load, os.getloadavg()[0]]
            a["relay_no_stamp"] = res["relay"].get("no_stamp")
            results["cases"][key] = a
            for path in ("previous", "new", "immediate"):
                s = a.get(path, {}).get("total_ms")
                if s is None:
                    continue
                label = f"{int(rate)} Hz pull={pull} outlet={outlet} {'new' if path == 'immediate' else path}"
                if not s.get("n"):
                    print(f"   {label:>40}: no samples")
                    continue
                legs = " ".join(
                    f"{leg} {a[path][leg + '_ms']['median']:.2f}/{a[path][leg + '_ms']['p99']:.2f}"
                    for leg in LEGS
                    if a[path].get(leg + "_ms", {}).get("n")
                )
                w = a[path].get("wakeup_total_ms", {})
                woke = f" (relay wake-up {w['median']:.2f}/{w['p99']:.2f})" if w.get("n") else ""
                print(
                    f"   {label:>40}: push->socket p50 {s['median']:5.2f} p99 {s['p99']:6.2f} max {s['max']:6.2f} ms "
                    f"(n={s['n']}){woke}; legs {legs}; CPU {a['cpu_pct']:.1f} %; load {load:.1f}",
                    flush=True,
                )
                ws = a[path].get("wake_step_parts", {})
                if ws.get("law_ms", {}).get("n"):
                    print(
                        f"   {'':>40}  its wake-up steps (n={ws['law_ms']['n']}) p50/p99: "
                        + ", ".join(f"{what} {ws[m]['median']:.2f}/{ws[m]['p99']:.2f}" for what, m in STEP_PARTS)
                        + " ms",
                        flush=True,
                    )
                if path != "previous":
                    met = "met" if s["p99"] <= TARGET_P99_MS else "NOT met"
                    verdicts.append(f"{label}: p99 {s['p99']:.2f} ms, target {met} (load {load:.1f})")
    print(f"   summary against the p99 <= {TARGET_P99_MS:g} ms target (issue 14 item 6):")
    for v in verdicts:
        print("     " + v)
    write("latency", results)


if __name__ == "__main__":
    main()
