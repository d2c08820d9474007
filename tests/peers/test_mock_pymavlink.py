"""End to end: a plain pymavlink `mavutil` script flies `brainpilot sim --autopilot ardupilot` over TCP.

The mock runs as a subprocess (`python -m sitl_mock`, sped up); mavutil is blocking, so it runs in this test's
own thread with no event loop. Timeouts are wall seconds = simulated seconds / SPEEDUP.
"""

from __future__ import annotations

import math
import os
import subprocess
import sys
import time

from pymavlink import mavutil

from tests.support.procs import SimProcess

SPEEDUP = 4.0
M = mavutil.mavlink


def _wall(sim_s: float) -> float:
    return sim_s / SPEEDUP


_vehicle_ms = [0]


def _recv_until(conn, mtype: str, pred, sim_timeout_s: float):
    """Next `mtype` message satisfying `pred` within `sim_timeout_s` of VEHICLE time (read from time_boot_ms,
    so a loaded machine running the sim slower than requested does not fail the test), capped in wall time."""
    start_ms = _vehicle_ms[0]
    wall_end = time.monotonic() + 5.0 * _wall(sim_timeout_s) + 2.0
    while time.monotonic() < wall_end:
        m = conn.recv_match(blocking=True, timeout=0.1)
        if m is None:
            continue
        ms = getattr(m, "time_boot_ms", None)
        if ms is not None and m.get_srcSystem() == 1:
            _vehicle_ms[0] = max(_vehicle_ms[0], ms)
            if start_ms == 0:
                start_ms = ms
        if m.get_type() == mtype and pred(m):
            return m
        if start_ms and _vehicle_ms[0] - start_ms > sim_timeout_s * 1000.0:
            break
    raise AssertionError(f"no {mtype} matching within {sim_timeout_s} sim s")


def _sleep_sim(conn, sim_s: float) -> None:
    try:
        _recv_until(conn, "NO_SUCH_MESSAGE", lambda m: False, sim_s)
    except AssertionError:
        pass


def _command(conn, cmd: int, *p: float, sim_timeout_s: float = 2.0):
    params = list(p) + [0.0] * (7 - len(p))
    for _ in range(3):
        conn.mav.command_long_send(1, 1, cmd, 0, *params)
        try:
            return _recv_until(conn, "COMMAND_ACK", lambda m: m.command == cmd, sim_timeout_s)
        except AssertionError:
            continue
    raise AssertionError(f"no COMMAND_ACK for {cmd}")


def _armed(hb) -> bool:
    return bool(hb.base_mode & M.MAV_MODE_FLAG_SAFETY_ARMED)


def test_mavutil_script_flies_ardupilot_guided_over_tcp():
    with SimProcess(
        "--autopilot",
        "ardupilot",
        "--mavlink",
        "tcpin:127.0.0.1:0",
        "--speedup",
        str(SPEEDUP),
        "--boot-time",
        "3",
        "--seed",
        "4",
    ) as sim:
        host, port = sim.endpoints[0].split(":")[1:]
        conn = mavutil.mavlink_connection(
            f"tcp:{host}:{port}", source_system=255, source_component=190, autoreconnect=False
        )
        try:
            hb = conn.wait_heartbeat(timeout=_wall(5))
            assert hb is not None and hb.autopilot == M.MAV_AUTOPILOT_ARDUPILOTMEGA
            assert conn.mode_mapping()["GUIDED"] == 4
            # ArduPilot sends nothing but HEARTBEAT until asked
            quiet = conn.recv_match(
                type=["GLOBAL_POSITION_INT", "ATTITUDE", "SYS_STATUS"], blocking=True, timeout=_wall(2.5)
            )
            assert quiet is None, quiet
            conn.mav.request_data_stream_send(1, 1, M.MAV_DATA_STREAM_ALL, 10, 1)
            _recv_until(conn, "GLOBAL_POSITION_INT", lambda m: True, 2)

            # pre-arm: SYS_STATUS health bit (as MAVSDK/QGC read it) and a valid EKF
            _recv_until(
                conn, "SYS_STATUS", lambda m: m.onboard_control_sensors_health & M.MAV_SYS_STATUS_PREARM_CHECK, 60
            )
            ekf = _recv_until(conn, "EKF_STATUS_REPORT", lambda m: True, 3)
            assert ekf.flags & M.EKF_POS_HORIZ_ABS

            conn.set_mode_apm(conn.mode_mapping()["GUIDED"])
            _recv_until(conn, "HEARTBEAT", lambda m: m.custom_mode == 4 and m.get_srcComponent() == 1, 3)
            ack = _command(conn, M.MAV_CMD_COMPONENT_ARM_DISARM, 1)
            assert ack.result == M.MAV_RESULT_ACCEPTED, ack
            _recv_until(conn, "HEARTBEAT", _armed, 3)
            ack = _command(conn, M.MAV_CMD_NAV_TAKEOFF, 0, 0, 0, 0, 0, 0, 5)
            assert ack.result == M.MAV_RESULT_ACCEPTED, ack
            _recv_until(conn, "GLOBAL_POSITION_INT", lambda m: m.relative_alt > 4700, 20)

            target = (20.0, 0.0, -5.0)
            # re-sent every second, as the ArduPilot wiki advises for GUIDED scripts
            for _ in range(30):
                conn.mav.set_position_target_local_ned_send(
                    0, 1, 1, M.MAV_FRAME_LOCAL_NED, 0b110111111000, *target, 0, 0, 0, 0, 0, 0, 0, 0
                )
                try:
                    _recv_until(conn, "LOCAL_POSITION_NED", lambda m: math.dist((m.x, m.y, m.z), target) < 1.0, 1.0)
                    break
                except AssertionError:
                    continue
            else:
                raise AssertionError(f"position target {target} not reached within 30 sim s")
            # and it holds there (a position target is held until replaced)
            _sleep_sim(conn, 3.0)
            lp = _recv_until(conn, "LOCAL_POSITION_NED", lambda m: True, 1)
            assert math.dist((lp.x, lp.y, lp.z), target) < 1.0

            conn.set_mode_apm(conn.mode_mapping()["LAND"])
            _recv_until(conn, "HEARTBEAT", lambda m: m.custom_mode == 9, 3)
            _recv_until(conn, "HEARTBEAT", lambda m: m.get_srcComponent() == 1 and not _armed(m), 40)
            lp = _recv_until(conn, "LOCAL_POSITION_NED", lambda m: True, 1)
            assert abs(lp.z) < 0.3 and abs(lp.x - target[0]) < 1.5
        finally:
            conn.close()
        output = sim.output()
    assert "GUIDED" in output and "LAND" in output  # one line per mode change
    assert "arm" in output.lower()


def test_sim_bad_flags_exit_2_naming_the_flag_and_sigterm_exits_0():
    """Bad flags: one line naming the flag, exit 2. SIGTERM: exit 0."""
    env = dict(os.environ, PYTHONUNBUFFERED="1")
    for flags, name in (
        (["--speedup", "0"], "--speedup"),
        (["--wind", "1,2"], "--wind"),
        (["--loss", "1.5"], "--loss"),
        (["--mavlink", "udpout:127.0.0.1"], "--mavlink"),
        (["--home", "91,0,0"], "--home"),
        (["--autopilot", "inav"], "--autopilot"),
        (["--local-offset", "1,2"], "--local-offset"),
        (["--local-offset", "1,x,0"], "--local-offset"),
    ):
        p = subprocess.run(
            [sys.executable, "-m", "sitl_mock", *flags], capture_output=True, text=True, timeout=30, env=env
        )
        assert p.returncode == 2, (flags, p.stderr)
        lines = [ln for ln in p.stderr.strip().splitlines() if ln.strip()]
        assert name in lines[-1] and "Traceback" not in p.stderr, p.stderr
    p = subprocess.run([sys.executable, "-m", "sitl_mock", "--help"], capture_output=True, text=True, timeout=30)
    for flag in (
        "--autopilot",
        "--mavlink",
        "--speedup",
        "--home",
        "--wind",
        "--gust",
        "--loss",
        "--latency",
        "--seed",
        "--local-offset",
        "--boot-time",
    ):
        assert flag in p.stdout
    # `brainpilot sim` is the same command
    p = subprocess.run(
        [sys.executable, "-m", "gcs", "sim", "--latency", "-1"], capture_output=True, text=True, timeout=30, env=env
    )
    assert p.returncode == 2 and "--latency" in p.stderr and "Traceback" not in p.stderr
    with SimProcess("--mavlink", "udpin:127.0.0.1:0", "--speedup", "2") as sim:
        assert sim.endpoints[0].startswith("udpin:127.0.0.1:")
        time.sleep(0.3)
        code = sim.terminate()
    assert code == 0
    assert "stopped" in sim.output()
