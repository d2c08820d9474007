"""`gcs.sinks.zenoh`: a flight on the in-process mock streams telemetry to a subscriber in another process."""

from __future__ import annotations

import json
import math
import queue
import socket
import subprocess
import sys
import threading
import time
from collections.abc import Callable
from itertools import pairwise
from pathlib import Path
from typing import IO

import pytest

from gcs.core import clock
from gcs.core.errors import UserError
from gcs.core.types import Intent, VehicleState
from gcs.flight.build import BciSpec, SharedControlSpec
from gcs.flight.flight import FeedTask
from gcs.flight.metrics import FlightResult
from gcs.flight.safety import SafetyConfig
from gcs.sinks import zenoh as bz
from sitl_mock.radio import RadioConfig
from tests.support.mock import fly_on_mock
from tests.support.ports import free_port
from tests.support.procs import Processes, end

ROOT = Path(__file__).resolve().parents[2]
pytestmark = [pytest.mark.needs("zenoh"), pytest.mark.timeout(90)]


class Subscriber:
    """`python -m gcs.sinks.zenoh ...` in its own process (ended at the latest by the `processes` fixture); its
    output lines are collected by threads."""

    def __init__(self, processes: Processes, *args: str) -> None:
        self.proc = processes.popen(
            [sys.executable, "-m", "gcs.sinks.zenoh", *args],
            cwd=ROOT,
            stdout=subprocess.PIPE,
            stderr=subprocess.PIPE,
            text=True,
        )
        self.out: list[str] = []
        self.err: queue.Queue[str] = queue.Queue()
        self.err_lines: list[str] = []
        self._threads = [
            threading.Thread(target=self._pump, args=(self.proc.stdout, self.out.append), daemon=True),
            threading.Thread(target=self._pump, args=(self.proc.stderr, self.err.put), daemon=True),
        ]
        for t in self._threads:
            t.start()

    @staticmethod
    def _pump(stream: IO[str], sink: Callable[[str], None]) -> None:
        for line in stream:
            sink(line.rstrip("\n"))

    def wait_stderr(self, needle: str, timeout_s: float) -> bool:
        deadline = time.monotonic() + timeout_s
        while time.monotonic() < deadline:
            try:
                line = self.err.get(timeout=0.1)
            except queue.Empty:
                if self.proc.poll() is not None:
                    return False
                continue
            self.err_lines.append(line)
            if needle in line:
                return True
        return False

    def finish(self, timeout_s: float = 10.0) -> int:
        """Terminate it (killed after `timeout_s`), read its output to the end, reap it, close its pipes."""
        if self.proc.poll() is None:
            self.proc.terminate()
        try:
            self.proc.wait(timeout_s)
        except subprocess.TimeoutExpired:
            self.proc.kill()
            self.proc.wait(5)
        for t in self._threads:
            t.join(5)
        rc = end(self.proc)  # reaped already: closes the pipes the readers have drained
        while not self.err.empty():
            self.err_lines.append(self.err.get_nowait())
        return rc

    def messages(self) -> dict[str, list[dict]]:
        by_kind: dict[str, list[dict]] = {}
        for line in self.out:
            key, _, text = line.partition(" ")
            payload = json.loads(text)
            kind = key.rsplit("/", 1)[-1]
            assert payload["schema"] == f"brainpilot.{kind}", line
            assert payload["version"] == bz.SCHEMA_VERSION
            assert key == f"brainpilot/{payload['vehicle']}/{kind}"
            by_kind.setdefault(kind, []).append(payload)
        return by_kind


def _endpoint() -> str:
    return f"tcp/127.0.0.1:{free_port(socket.SOCK_STREAM)}"


def _assert_increasing_seq(msgs: list[dict]) -> None:
    seqs = [m["seq"] for m in msgs]
    assert seqs == sorted(seqs) and len(set(seqs)) == len(seqs), seqs


async def _fly(control: str, observer: FeedTask, length_m: float = 30.0) -> tuple[FlightResult, object]:
    """One flight on the in-process mock (the `gcs.app.experiment.fly_one` pattern) with the bridge task;
    returns the result and the shared-control law (None for the autopilot baseline)."""
    from bci_adapters.sim import SimOperatorAdapter
    from bci_adapters.sim_operator import OperatorConfig
    from controllers.shared import ControlConfig

    control_spec = bci = None
    if control != "autopilot":
        control_spec = SharedControlSpec(control, ControlConfig())
        operator = OperatorConfig(accuracy=0.9, period_s=0.5, latency_s=0.2, seed=3)
        bci = BciSpec(adapter=lambda ctx: SimOperatorAdapter(operator, ctx))
    config = dict(
        track="line",
        track_dims={"length_m": length_m},
        altitude_m=5.0,
        speed_m_s=3.0,
        control=control,
        safety=SafetyConfig(),
        heartbeat_timeout_s=10.0,
        ready_timeout_s=60.0,
    )
    # over the radio emulator (SiK's defaults: it carries this easily), so its RADIO_STATUS reaches the bridge
    result, flight, _ = await fly_on_mock(
        config,
        "px4",
        seed=1,
        control=control_spec,
        bci=bci,
        tasks=[observer],
        boot_to_armable_s=0.5,
        radio=RadioConfig(),
    )
    return result, flight.control.controller if control_spec is not None else None


def test_shared_flight_streams_every_key_to_a_subscriber_process(processes):
    endpoint = _endpoint()
    bridge = bz.ZenohBridge(endpoint, vehicle="uav7", mode="listen")
    bridge.start()
    sub = None
    try:
        assert bridge.opened.wait(10) and bridge.failed is None, bridge.failed
        sub = Subscriber(processes, "--connect", endpoint, "--vehicle", "uav7")
        assert bridge.wait_subscriber(15), "the subscriber process never matched"
        for kind in ("authority", "bci", "event"):
            assert bridge.wait_subscriber(5, kind)
        result, law = clock.run(_fly("shared", bz.bridge_task(bridge)), speedup=10)  # ScaledTimeLoop(10)
        assert result.completed, result.exit_reason
        time.sleep(0.5)  # let the last samples arrive
    finally:
        bridge.close()
        rc = sub.finish() if sub is not None else None
    assert rc == 0, sub.err_lines
    assert bridge.errors == {}
    msgs = sub.messages()
    assert set(msgs) == set(bz.KINDS), sorted(msgs)
    assert bridge.sent == sum(len(v) for v in msgs.values())  # nothing lost on the way
    for kind_msgs in msgs.values():
        _assert_increasing_seq(kind_msgs)

    states = msgs["state"]
    alts = [s["altitude_m"] for s in states]
    assert alts[0] < 1.0 and max(alts) > 4.0, alts  # on the ground, then up near the 5 m track
    top = alts.index(max(alts))
    assert all(b >= a - 0.5 for a, b in pairwise(alts[: top + 1]))  # rising through the climb
    assert "OFFBOARD" in {s["mode"] for s in states} and any(s["armed"] for s in states)
    assert max(s["pos_ned_m"][0] for s in states) > 15.0  # flew north along the 30 m line
    # <= 10 Hz per wall second: on the 10x loop at least 1 s of session time between two samples
    for kind in ("state", "setpoint"):
        gaps = [b["bridge_t_s"] - a["bridge_t_s"] for a, b in pairwise(msgs[kind])]
        assert min(gaps) >= 0.99, (kind, min(gaps))

    setpoints = msgs["setpoint"]
    assert len(setpoints) >= 5 and all(s["frame"] == "LOCAL_NED" for s in setpoints)
    assert any(s["vel_ned_m_s"] is not None and s["vel_ned_m_s"][0] > 0.5 for s in setpoints)

    events = msgs["event"]
    phases = [e["text"] for e in events if e["kind"] == "phase"]
    for phase in ("connect", "takeoff", "offboard", "track", "landing"):
        assert phase in phases, phases
    assert phases.index("takeoff") < phases.index("track") < phases.index("landing")
    bridge_events = [e["text"] for e in events if e["kind"] == "bridge"]
    assert bridge_events[0] == "online" and bridge_events[-1] == "offline"
    assert events[0]["data"]["control"] == "shared"
    assert {"armed", "mode"} <= {e["kind"] for e in events}  # session events pass through

    auth = msgs["authority"]
    assert len(auth) >= 3
    assert all(0.0 <= a["alpha"] <= 1.0 and a["holder"] in ("brain", "assistant", "blend") for a in auth)
    holders = [a["holder"] for a in auth]
    assert sum(1 for a, b in pairwise(holders) if a != b) <= law.switches
    # without a change of holder <= 2 Hz, changes <= 20 Hz (per wall second; session time on the 10x loop)
    for a, b in pairwise(auth):
        assert b["bridge_t_s"] - a["bridge_t_s"] >= (4.95 if a["holder"] == b["holder"] else 0.495), auth

    radio = msgs["radio"]
    assert len(radio) >= 5 and all((r["sysid"], r["compid"]) == (51, 68) for r in radio)  # the radio's own
    assert all(0 <= r["txbuf_pct"] <= 100 and 0 < r["rssi"] < 255 and r["rssi_dbm"] < 0 for r in radio)

    bci = msgs["bci"]
    received = [b for b in bci if b["action"] == "received"]
    assert len(received) == law.bci_commands_received > 0  # every command, none lost
    assert all(b["source"] == "sim" for b in received)
    assert {b["intent"] for b in received} <= {i.value for i in Intent}
    assert len(bci) == sum(law.filter.log.counts.values())  # and every hygiene decision


def test_flight_task_connects_to_a_listening_viewer(processes):
    """`flight_task` as `brainpilot fly --zenoh` uses it: the bridge connects, the viewer listens."""
    endpoint = _endpoint()
    sub = Subscriber(processes, "--listen", endpoint, "--vehicle", "vehicle1", "--kind", "state")
    try:
        assert sub.wait_stderr("# subscribed", 15), sub.err_lines
        task = bz.flight_task(endpoint)  # vehicle1, connect mode
        assert task.bridge.mode == "connect"
        result, _ = clock.run(_fly("autopilot", task, length_m=15.0), speedup=10)
        assert result.completed, result.exit_reason
        time.sleep(0.5)
    finally:
        rc = sub.finish()
    assert rc == 0, sub.err_lines
    msgs = sub.messages()
    assert set(msgs) == {"state"}  # --kind state filters
    alts = [s["altitude_m"] for s in msgs["state"]]
    assert max(alts) > 4.0, alts
    assert task.bridge.errors == {} and task.bridge.sent > len(alts)  # the other keys went out unseen


def test_a_bridge_that_cannot_open_does_not_take_the_flight_down(caplog):
    with socket.socket() as busy:  # zenoh cannot listen on a port someone holds
        busy.bind(("127.0.0.1", 0))
        busy.listen()
        endpoint = f"tcp/127.0.0.1:{busy.getsockname()[1]}"
        task = bz.flight_task(endpoint, "uav1", listen=True)
        result, _ = clock.run(_fly("autopilot", task, length_m=10.0), speedup=float("inf"))
    assert result.completed, result.exit_reason
    bridge = task.bridge
    assert bridge.failed and bridge.errors["open"] == 1 and bridge.sent == 0
    assert sum("zenoh bridge disabled" in r.getMessage() for r in caplog.records) == 1


class RecordingBridge(bz.ZenohBridge):
    """The real bridge minus its zenoh thread: keeps what the flight task hands it (with loop time)."""

    def __init__(self) -> None:
        super().__init__("tcp/127.0.0.1:7447", "v")
        self.got: list[tuple[str, dict]] = []

    def start(self) -> None:
        pass

    def publish(self, kind: str, payload: dict) -> None:
        self.got.append((kind, payload))


def test_rate_limits_and_authority_changes_on_virtual_time():
    """The sink alone, fed at 50 Hz (authority 30 Hz): state/setpoint <= 10 Hz, authority 2 Hz + each change."""
    import asyncio
    import contextlib
    from types import SimpleNamespace

    from gcs.core.types import Authority, Setpoint
    from gcs.flight.topics import FlightInfo, FlightPhase
    from tests.support.mock import bare_feed

    bridge = RecordingBridge()
    info = FlightInfo("shared", SimpleNamespace(name="line"), 1, None, lambda pos: 0.0)
    feed = bare_feed(info)
    feed.phase.publish(FlightPhase.TRACK)

    async def main() -> None:
        loop = asyncio.get_running_loop()
        task = asyncio.create_task(bz.bridge_task(bridge)(feed))
        for k in range(500):  # 10 s at 50 Hz
            now = loop.time()
            feed.vehicle.publish(VehicleState(t_s=now, pos_ned_m=(0.0, 0.0, -k / 100)))
            feed.setpoint.publish(Setpoint(t_s=now, vel_ned_m_s=(1.0, 0.0, 0.0)))
            if k % 5 < 3:  # authority at 30 Hz
                holder = "brain" if 150 <= k < 300 else "assistant"
                feed.authority.publish(Authority(now, 1.0 if holder == "brain" else 0.0, holder))
            if k == 250:
                feed.phase.publish(FlightPhase.LANDING)
            await asyncio.sleep(0.02)
        task.cancel()
        with contextlib.suppress(asyncio.CancelledError):
            await task

    clock.run(main(), speedup=float("inf"))
    by: dict[str, list[dict]] = {}
    for kind, payload in bridge.got:
        by.setdefault(kind, []).append(payload)
    for kind in ("state", "setpoint"):
        stamps = [p["bridge_t_s"] for p in by[kind]]
        assert 95 <= len(stamps) <= 101, len(stamps)  # 10 Hz over 10 s
        assert min(b - a for a, b in pairwise(stamps)) >= 0.1 - 1e-6
    auth = [(p["holder"], p["bridge_t_s"]) for p in by["authority"]]
    assert [h for h, _ in auth if h == "brain"] and auth[0][0] == "assistant"
    change_at = {h: t for h, t in reversed(auth)}  # first message of each holder
    assert abs(change_at["brain"] - 3.0) < 0.03  # published at once, not at the next 2 Hz tick
    assert 18 <= len(auth) <= 23, auth  # 2 Hz over 10 s, plus two changes
    phases = [p["text"] for p in by["event"] if p["kind"] == "phase"]
    assert phases == ["track", "landing"]
    assert [p["text"] for p in by["event"] if p["kind"] == "bridge"] == ["online", "offline"]


def test_queue_is_bounded_and_drops_the_oldest():
    bridge = bz.ZenohBridge("tcp/127.0.0.1:7447", queue_max=10)  # never started: nothing drains
    for k in range(300):
        bridge.publish("state", bz.state_payload("vehicle1", VehicleState(t_s=float(k))))
    assert bridge.queued == 10 and bridge.dropped == 290
    assert [p["t_s"] for _, p in bridge._queue] == [float(k) for k in range(290, 300)]
    with pytest.raises(ValueError):
        bridge.publish("nonsense", {})


def test_user_errors_are_one_line(monkeypatch):
    with pytest.raises(UserError, match=r"^--zenoh: expected PROTO/HOST:PORT"):
        bz.flight_task("localhost:7447")
    with pytest.raises(UserError, match="vehicle name"):
        bz.flight_task("tcp/127.0.0.1:7447", "a/b")
    assert bz.main([]) == 2  # the subscriber needs an endpoint
    monkeypatch.setitem(sys.modules, "zenoh", None)  # as if the `bus` extra were not installed
    with pytest.raises(UserError) as info:
        bz.flight_task("tcp/127.0.0.1:7447")
    assert "\n" not in str(info.value) and "brainpilot[bus]" in str(info.value) and "--zenoh" in str(info.value)


def test_payloads_are_strict_json():
    st = VehicleState(t_s=1.5, pos_ned_m=(1.0, 2.0, -3.0))  # battery NaN, link_age inf
    data = json.loads(bz.encode(bz.state_payload("v", st)))
    assert data["altitude_m"] == 3.0 and data["battery_v"] is None and data["link_age_s"] is None
    assert bz.jsonable({"a": (1, math.nan), "b": Intent.LEFT}) == {"a": [1, None], "b": "left"}
    limiter = bz.RateLimiter(1.0)
    assert [limiter.ready(t) for t in (0.0, 0.5, 1.0, 1.2, 2.1)] == [True, False, True, False, True]
