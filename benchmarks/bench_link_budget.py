"""Link budget: uplink/downlink bytes/s at default rates, what fits a 57600-baud SiK radio, and the GCS keeping
its uplink under `--link-budget`.

Method: (1) real-time flights at the defaults of `brainpilot fly` (`--control autopilot`, 20 Hz setpoints)
against `brainpilot sim` over UDP (PX4 ONBOARD telemetry profile, the API link's default); probes on
`MavlinkLink` count every frame's bytes each way over a 10 s window on the track, per message type. Twice,
side by side: as shipped (the session switches off the high-rate streams it never reads on its own link,
`SessionConfig.unused_streams`) and with the vehicle's default streams left on (`unused_streams=()`).
(2) The highest setpoint rate that fits a 57600-baud telemetry radio, from the measured SET_POSITION_TARGET
frame size and the measured non-setpoint uplink, against the SiK figures in
/work/shared/research/mavlink-notes.md §9: UART 57600 8N1 = 5760 B/s per direction; air 64 kbps with ECC
off, ~90 % usable = ~7200 B/s of TDM air time shared by both directions; PX4 caps its own serial downlink at
baud/20 = 2880 B/s (NORMAL profile ~2840 B/s). Scenarios: each measured downlink, PX4's serial cap, none.
(3) `brainpilot fly --stream-rate 50 --link-budget 2000 --tlog F` as a subprocess against `brainpilot sim`;
the uplink is counted from the .tlog (frames with our sysid 245) between the first and last setpoint.
"""

from __future__ import annotations

import os
import subprocess
import sys
import tempfile
from pathlib import Path

from benchmarks.common import write
from benchmarks.rig import ROOT, SPTLN, fly_measured, free_udp_port

UART_B_S = 5760.0  # 57600 baud 8N1, per direction (notes §9)
AIR_B_S = 7200.0  # 64 kbps air rate, ECC off, ~90 % usable, shared by both directions (notes §9)
PX4_SERIAL_CAP_B_S = 2880.0  # PX4 budgets baud/20 on serial links (notes §9)
BUDGET_B_S = 2000.0
GCS_SYSID = 245


def _default_rates(keep_vehicle_streams: bool = False) -> dict:
    res = fly_measured(
        {
            "rate_hz": 20.0,
            "control": "autopilot",
            "measure_s": 10.0,
            "count_types": True,
            "keep_vehicle_streams": keep_vehicle_streams,
        }
    )
    w = res["window_wall_s"]
    up_types = {k: {"n": n, "bytes": b, "frame_b": b / n, "b_s": b / w} for k, (n, b) in res["up_types"].items()}
    down_types = {
        k: {"n": n, "bytes": b, "frame_b": b / n, "hz": n / w, "b_s": b / w} for k, (n, b) in res["down_types"].items()
    }
    return {
        "window_s": w,
        "uplink_b_s": res["up_bytes"] / w,
        "downlink_b_s": res["down_bytes"] / w,
        "uplink_by_type": up_types,
        "downlink_by_type": down_types,
        "setpoint_rate_hz": res["rate_hz"],
    }


def _radio_fit(d: dict, untrimmed_downlink_b_s: float | None = None) -> dict:
    sp = d["uplink_by_type"][SPTLN]["frame_b"]
    other_up = d["uplink_b_s"] - d["uplink_by_type"][SPTLN]["b_s"]
    rows = {}
    scenarios = [
        ("measured_downlink", d["downlink_b_s"]),
        ("px4_serial_cap_2880", PX4_SERIAL_CAP_B_S),
        ("no_downlink", 0.0),
    ]
    if untrimmed_downlink_b_s is not None:
        scenarios.insert(1, ("measured_downlink_untrimmed", untrimmed_downlink_b_s))
    for name, down in scenarios:
        air_left = AIR_B_S - down - other_up
        up_left = min(UART_B_S - other_up, air_left)
        rows[name] = {"downlink_b_s": down, "uplink_left_b_s": up_left, "max_setpoint_hz": max(0.0, up_left / sp)}
    return {
        "setpoint_frame_b": sp,
        "other_uplink_b_s": other_up,
        "uart_b_s": UART_B_S,
        "air_b_s": AIR_B_S,
        "scenarios": rows,
    }


def _tlog_uplink(path: Path) -> dict:
    from pymavlink import mavutil

    conn = mavutil.mavlink_connection(str(path), dialect="ardupilotmega")
    frames = []
    while True:
        m = conn.recv_msg()
        if m is None:
            break
        if m.get_type() == "BAD_DATA":
            continue
        frames.append((m._timestamp, m.get_srcSystem() == GCS_SYSID, m.get_type(), len(m.get_msgbuf())))
    conn.close()
    sp_t = [t for t, up, k, _ in frames if up and k == SPTLN]
    t0, t1 = sp_t[0], sp_t[-1]
    # (t0, t1]: the first setpoint opens the window, so N-1 setpoint frames fall inside it
    inside = [(up, k, n) for t, up, k, n in frames if t0 < t <= t1]
    dur = t1 - t0
    up = sum(n for u, _, n in inside if u)
    sp = sum(n for u, k, n in inside if u and k == SPTLN)
    by_type: dict[str, int] = {}
    for u, k, n in inside:
        if u:
            by_type[k] = by_type.get(k, 0) + n
    return {
        "window_s": dur,
        "uplink_b_s": up / dur,
        "setpoint_b_s": sp / dur,
        "setpoint_hz": (len(sp_t) - 1) / dur,
        "downlink_b_s": sum(n for u, _, n in inside if not u) / dur,
        "uplink_b_s_by_type": {k: v / dur for k, v in by_type.items()},
    }


def _budget_flight() -> dict:
    from sitl_mock.runner import SimProcess

    port = free_udp_port()
    tmp = Path(tempfile.mkdtemp(prefix="bp-budget-"))
    tlog = tmp / "budget.tlog"
    cmd = [
        sys.executable,
        "-m",
        "gcs",
        "fly",
        "--connect",
        f"udpin:127.0.0.1:{port}",
        "--track",
        "hover",
        "--duration",
        "10",
        "--altitude",
        "3",
        "--stream-rate",
        "50",
        "--link-budget",
        str(int(BUDGET_B_S)),
        "--tlog",
        str(tlog),
    ]
    with SimProcess("--autopilot", "px4", "--mavlink", f"udpout:127.0.0.1:{port}", "--boot-time", "0"):
        proc = subprocess.Popen(cmd, cwd=ROOT, stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True)
        try:
            out, _ = proc.communicate(timeout=90)
        except subprocess.TimeoutExpired:
            proc.kill()
            out, _ = proc.communicate()
    res = _tlog_uplink(tlog)
    res.update(command=" ".join(["brainpilot", *cmd[3:]]), exit_code=proc.returncode, output=out.strip()[-300:])
    tlog.unlink()
    os.rmdir(tmp)
    return res


def _print_rates(name: str, d: dict) -> None:
    print(f"   {name} ({d['window_s']:.1f} s): uplink {d['uplink_b_s']:.0f} B/s, downlink {d['downlink_b_s']:.0f} B/s")
    top = sorted(d["downlink_by_type"].items(), key=lambda kv: -kv[1]["b_s"])[:6]
    print("     downlink by type: " + ", ".join(f"{k} {v['hz']:.0f} Hz x {v['frame_b']:.0f} B" for k, v in top))


def main() -> None:
    d = _default_rates()
    _print_rates("defaults (autopilot control, 20 Hz setpoints, session trims unread streams)", d)
    raw = _default_rates(keep_vehicle_streams=True)
    _print_rates("same, vehicle's default streams left on", raw)
    ratio = raw["downlink_b_s"] / d["downlink_b_s"]
    print(f"     downlink untrimmed / trimmed: {ratio:.2f}x (side by side)")
    fit = _radio_fit(d, raw["downlink_b_s"])
    print(
        f"   SET_POSITION_TARGET_LOCAL_NED frame {fit['setpoint_frame_b']:.0f} B; other uplink "
        f"{fit['other_uplink_b_s']:.0f} B/s"
    )
    for name, row in fit["scenarios"].items():
        print(
            f"   57600-baud SiK, downlink {name} ({row['downlink_b_s']:.0f} B/s): max setpoint rate "
            f"{row['max_setpoint_hz']:.0f} Hz"
        )
    b = _budget_flight()
    print(
        f"   `{b['command']}`: exit {b['exit_code']}; setpoints {b['setpoint_hz']:.1f} Hz"
        f" = {b['setpoint_b_s']:.0f} B/s, total uplink {b['uplink_b_s']:.0f} B/s (budget {BUDGET_B_S:.0f})"
        f" over {b['window_s']:.1f} s"
    )
    write(
        "link_budget",
        {
            "method": __doc__.split("Method: ")[1].strip(),
            "defaults": d,
            "defaults_untrimmed_streams": raw,
            "downlink_ratio_untrimmed_over_trimmed": ratio,
            "radio_57600": fit,
            "budget_flight": {"budget_b_s": BUDGET_B_S, "requested_hz": 50.0, **b},
        },
    )


if __name__ == "__main__":
    main()
