"""How fast the mock autopilot runs over real UDP, and how quickly it becomes armable.

Figures: achieved speedup (vehicle seconds per wall second, from time_boot_ms) for requested --speedup
10/30/100 on one PX4 ONBOARD-profile link, the telemetry message rate that came with it, start-to-armable
wall time of a subprocess with a fast boot, and the wall time of a 60 s lock-step (VirtualTimeLoop) run.
"""

from __future__ import annotations

import asyncio
import socket
import time

from pymavlink.dialects.v20 import ardupilotmega as mavlink

from benchmarks.common import write
from sitl_mock.runner import SimProcess

M = mavlink


def _socket() -> tuple[socket.socket, int]:
    s = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    s.bind(("127.0.0.1", 0))
    s.settimeout(0.2)
    return s, s.getsockname()[1]


def _measure_speedup(requested: float, wall_s: float = 3.0) -> dict:
    sock, port = _socket()
    gcs = M.MAVLink(None, srcSystem=245, srcComponent=190)
    parser = M.MAVLink(None)
    parser.robust_parsing = True
    samples: list[tuple[float, int]] = []
    n_msgs = 0
    with SimProcess(
        "--autopilot", "px4", "--mavlink", f"udpout:127.0.0.1:{port}", "--speedup", str(requested), "--boot-time", "1"
    ):
        t_end = time.monotonic() + wall_s + 1.0
        peer = None
        while time.monotonic() < t_end:
            try:
                data, addr = sock.recvfrom(65536)
            except TimeoutError:
                continue
            if peer is None:
                peer = addr
                sock.sendto(gcs.heartbeat_encode(6, 8, 0, 0, 4).pack(gcs), peer)
            now = time.monotonic()
            for m in parser.parse_buffer(data) or []:
                n_msgs += 1
                if m.get_type() == "ATTITUDE":
                    samples.append((now, m.time_boot_ms))
    sock.close()
    # skip the first second (process start-up), fit the rest
    t0 = samples[0][0] + 1.0 if samples else 0.0
    kept = [(t, ms) for t, ms in samples if t >= t0]
    if len(kept) < 2:
        return {"requested": requested, "achieved": 0.0, "msgs_per_wall_s": 0.0}
    (ta, ma), (tb, mb) = kept[0], kept[-1]
    achieved = (mb - ma) / 1000.0 / (tb - ta)
    return {
        "requested": requested,
        "achieved": achieved,
        "attitude_msgs": len(kept),
        "msgs_per_wall_s": n_msgs / (wall_s + 1.0),
    }


def _startup_to_armable(boot_s: float = 0.5) -> float:
    sock, port = _socket()
    gcs = M.MAVLink(None, srcSystem=245, srcComponent=190)
    parser = M.MAVLink(None)
    parser.robust_parsing = True
    t0 = time.monotonic()
    sim = SimProcess("--autopilot", "px4", "--mavlink", f"udpout:127.0.0.1:{port}", "--boot-time", str(boot_s))
    try:
        sim.__enter__()
        while time.monotonic() - t0 < 20.0:
            try:
                data, addr = sock.recvfrom(65536)
            except TimeoutError:
                continue
            for m in parser.parse_buffer(data) or []:
                if m.get_type() == "SYS_STATUS" and m.onboard_control_sensors_health & M.MAV_SYS_STATUS_PREARM_CHECK:
                    return time.monotonic() - t0
            sock.sendto(gcs.heartbeat_encode(6, 8, 0, 0, 4).pack(gcs), addr)
        return float("nan")
    finally:
        sim.terminate()
        sock.close()


def _lockstep_60s() -> float:
    from gcs.core.clock import run
    from gcs.core.loopback import loopback_pair
    from sitl_mock.runner import MockVehicle

    async def scenario():
        a, b = loopback_pair()
        a.set_receiver(lambda data: None)
        async with MockVehicle("px4", [b]):
            await asyncio.sleep(60.0)

    t = time.perf_counter()
    run(scenario(), speedup=float("inf"))
    return time.perf_counter() - t


def main() -> None:
    results = [_measure_speedup(s) for s in (10.0, 30.0, 100.0)]
    for r in results:
        print(
            f"  --speedup {r['requested']:>5.0f}: achieved {r['achieved']:6.1f}x over UDP, "
            f"{r['msgs_per_wall_s']:7.0f} msgs/wall s"
        )
    armable = {str(b): _startup_to_armable(b) for b in (0.0, 0.5)}
    for b, t in armable.items():
        print(f"  process spawn -> SYS_STATUS armable, --boot-time {b}: {t:.2f} s wall")
    lockstep = _lockstep_60s()
    print(f"  60 sim s lock-step on VirtualTimeLoop + loopback: {lockstep:.2f} s wall")
    write(
        "mock_link",
        {"speedup_over_udp": results, "startup_to_armable_wall_s": armable, "lockstep_60s_wall_s": lockstep},
    )


if __name__ == "__main__":
    main()
