"""Real-time rig for the flight benchmarks: the GCS in its own process against `brainpilot sim` over UDP.

Owns the processes a measured flight needs and always ends them: the mock (`SimProcess`), an optional UDP
relay between mock and GCS that timestamps every SET_POSITION_TARGET_LOCAL_NED on arrival (the "mock side"
of a latency measurement: the kernel's receive timestamp, and the relay's own wake-up), an optional pylsl
outlet pushing up/down markers with their push times, an optional CPU burner, and the GCS child
(`python -m benchmarks.rig gcs SPEC_JSON`), which flies one `gcs.flight.flight.Flight` (built by
`gcs.flight.build.build_flight`) on the same loop `brainpilot fly` uses (`gcs.core.clock.run`, real time) and
prints one `RESULT {json}` line.

Timestamps across processes are `time.monotonic()` (CLOCK_MONOTONIC, one clock for the whole machine; the
kernel's CLOCK_REALTIME receive stamps are converted to it in the relay). These are measurement probes, not
control logic: the GCS itself still reads only its loop clock. `PathSwitch` puts earlier send paths (the one at
the start of this session, 2beff34, and the one before the last, 55a9b53) back on one flight, in blocks, for the
side-by-side runs.
Layout: sim --udpout--> relay:B ; relay:A --> GCS udpin:G ; GCS replies to A ; relay forwards them to the sim.
"""

from __future__ import annotations

import json
import os
import random
import signal
import socket
import struct
import subprocess
import sys
import tempfile
import time
from contextlib import ExitStack, contextmanager
from pathlib import Path
from typing import Any, cast

PY = sys.executable
ROOT = Path(__file__).resolve().parent.parent
SPTLN = "SET_POSITION_TARGET_LOCAL_NED"


def free_udp_port() -> int:
    s = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    s.bind(("127.0.0.1", 0))
    port = s.getsockname()[1]
    s.close()
    return port


def _end(proc: subprocess.Popen, timeout_s: float = 5.0) -> None:
    if proc.poll() is None:
        proc.send_signal(signal.SIGTERM)
        try:
            proc.wait(timeout_s)
        except subprocess.TimeoutExpired:
            proc.kill()
            proc.wait(timeout_s)


@contextmanager
def child(args: list[str], ready: str | None = None, timeout_s: float = 15.0):
    """Popen `args` (stdout piped); wait for a line starting with `ready`; always terminated on exit."""
    proc = subprocess.Popen(
        args,
        stdout=subprocess.PIPE,
        stderr=subprocess.DEVNULL,
        text=True,
        cwd=ROOT,
        env={**os.environ, "PYTHONUNBUFFERED": "1"},
    )
    assert proc.stdout is not None  # stdout=PIPE
    try:
        line = ""
        if ready is not None:
            deadline = time.monotonic() + timeout_s
            while not line.startswith(ready):
                if time.monotonic() > deadline or proc.poll() is not None:
                    raise RuntimeError(f"{args[2:4]} did not get ready (got {line!r})")
                line = proc.stdout.readline().strip()
        yield proc, line
    finally:
        _end(proc)


BURNER_MAX_S = 120.0


def burner_args(max_s: float = BURNER_MAX_S) -> list[str]:
    """A process spinning on one core; it also ends by itself after `max_s` in case its owner died."""
    code = (
        "import time\nprint('BURN', flush=True)\n"
        f"end = time.monotonic() + {float(max_s)!r}\n"
        "while time.monotonic() < end: pass"
    )
    return [PY, "-c", code]


@contextmanager
def burner():
    """One process spinning on a core for the duration of the block (the 'other core busy' case)."""
    with child(burner_args(), ready="BURN") as (proc, _):
        yield proc


def fly_measured(
    spec: dict,
    *,
    relay: bool = False,
    outlet: str | None = None,
    sync_outlet: bool = False,
    busy: bool = False,
    sim_args: tuple[str, ...] = (),
    timeout_s: float = 120.0,
) -> dict:
    """One measured flight; returns the GCS child's RESULT plus `relay` / `outlet` logs when used
    (`sync_outlet`: the outlet is a synchronous one, `outlet_main`)."""
    from sitl_mock.runner import SimProcess

    gcs_port = free_udp_port()
    tmp = Path(tempfile.mkdtemp(prefix="bp-bench-"))
    spec = {**spec, "gcs_port": gcs_port}
    with ExitStack() as stack:
        sim_port = gcs_port
        if relay:
            _, line = stack.enter_context(
                child([PY, "-m", "benchmarks.rig", "relay", str(gcs_port), str(tmp / "relay.json")], ready="RELAY")
            )
            sim_port = int(line.split()[1])
        if outlet:
            stack.enter_context(
                child(
                    [PY, "-m", "benchmarks.rig", "outlet", outlet, str(tmp / "outlet.json"), *(["sync"] * sync_outlet)],
                    ready="OUTLET",
                )
            )
        stack.enter_context(
            SimProcess("--autopilot", "px4", "--mavlink", f"udpout:127.0.0.1:{sim_port}", "--boot-time", "0", *sim_args)
        )
        if busy:
            stack.enter_context(burner())
        proc = subprocess.Popen(
            [PY, "-m", "benchmarks.rig", "gcs", json.dumps(spec)],
            stdout=subprocess.PIPE,
            stderr=subprocess.PIPE,
            text=True,
            cwd=ROOT,
        )
        try:
            out, err = proc.communicate(timeout=timeout_s)
        except subprocess.TimeoutExpired:
            proc.kill()
            out, err = proc.communicate()
        finally:
            _end(proc)
    # the with block terminated relay/outlet: they wrote their logs on SIGTERM
    result = None
    for line in out.splitlines():
        if line.startswith("RESULT "):
            result = json.loads(line[7:])
    if result is None:
        raise RuntimeError(f"GCS child gave no result (rc {proc.returncode}): {err.strip()[-500:]}")
    for name in ("relay", "outlet"):
        p = tmp / f"{name}.json"
        if p.exists():
            result[name] = json.loads(p.read_text())
            p.unlink()
    os.rmdir(tmp)
    return result


# ---- child roles ------------------------------------------------------------------------------------------------


def _on_term(flag: dict):
    def handler(signum, frame):
        flag["stop"] = True

    signal.signal(signal.SIGTERM, handler)
    signal.signal(signal.SIGINT, handler)


SO_TIMESTAMPNS = getattr(socket, "SO_TIMESTAMPNS", 35)  # Linux (asm-generic/socket.h); Python does not name it
_TIMESPEC = struct.Struct("@qq")  # struct timespec on a 64-bit Linux: tv_sec, tv_nsec


def _monotonic_minus_realtime() -> float:
    """CLOCK_MONOTONIC - CLOCK_REALTIME now, from one realtime read bracketed by two monotonic ones."""
    m0 = time.monotonic()
    r = time.time()
    m1 = time.monotonic()
    return 0.5 * (m0 + m1) - r


def _kernel_stamp(ancdata: list[tuple[int, int, bytes]]) -> float | None:
    """The kernel's receive time (SO_TIMESTAMPNS: CLOCK_REALTIME) of a datagram, from recvmsg's ancillary data."""
    for level, kind, data in ancdata:
        if level == socket.SOL_SOCKET and kind == SO_TIMESTAMPNS and len(data) >= _TIMESPEC.size:
            sec, nsec = _TIMESPEC.unpack_from(data)
            return sec + nsec * 1e-9
    return None


def relay_main(gcs_port: int, out_path: str) -> None:
    """Forward datagrams both ways; log every SET_POSITION_TARGET_LOCAL_NED from the GCS with two arrival times:
    the kernel's receive timestamp of the datagram (SO_TIMESTAMPNS, CLOCK_REALTIME, converted to CLOCK_MONOTONIC
    with the two clocks' offset read right after; the instant the frame was on the relay's socket) and the relay's
    own wake-up (`time.monotonic()` after recvmsg returns; includes the relay process's scheduling)."""
    import select

    from pymavlink.dialects.v20 import ardupilotmega as mavlink

    flag = {"stop": False}
    _on_term(flag)
    a = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)  # GCS side
    b = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)  # sim side
    a.bind(("127.0.0.1", 0))
    b.bind(("127.0.0.1", 0))
    a.setsockopt(socket.SOL_SOCKET, SO_TIMESTAMPNS, 1)
    gcs_addr = ("127.0.0.1", gcs_port)
    sim_addr = None
    parser = mavlink.MAVLink(None)
    parser.robust_parsing = True
    # (t_kernel_mono, vx, vy, vz, t_wakeup_mono); t_kernel_mono falls back to the wake-up without a stamp
    arrivals: list[tuple[float, float, float, float, float]] = []
    up_bytes = down_bytes = 0
    no_stamp = 0
    print(f"RELAY {b.getsockname()[1]}", flush=True)
    while not flag["stop"]:
        try:
            ready, _, _ = select.select([a, b], [], [], 0.1)
        except InterruptedError:
            continue
        for s in ready:
            if s is b:
                data, addr = s.recvfrom(65536)
                sim_addr = addr
                down_bytes += len(data)
                a.sendto(data, gcs_addr)
                continue
            data, ancdata, _, _ = s.recvmsg(65536, socket.CMSG_SPACE(_TIMESPEC.size))
            t_wake = time.monotonic()
            stamp = _kernel_stamp(ancdata)
            if stamp is None:
                no_stamp += 1
                t_kernel = t_wake
            else:
                t_kernel = stamp + _monotonic_minus_realtime()
            up_bytes += len(data)
            if sim_addr is not None:
                b.sendto(data, sim_addr)
            for m in parser.parse_buffer(data) or []:
                if m.get_type() == SPTLN:
                    arrivals.append((t_kernel, m.vx, m.vy, m.vz, t_wake))
    Path(out_path).write_text(
        json.dumps({"arrivals": arrivals, "up_bytes": up_bytes, "down_bytes": down_bytes, "no_stamp": no_stamp})
    )


OUTLET_CODES = {"up": 4, "down": 5}  # the sync outlet's int32 codes: bci_adapters.labels.DEFAULT_MARKER_CODES


def outlet_main(name: str, out_path: str, sync: bool = False) -> None:
    """Push 'up'/'down' alternately every 0.25-0.45 s (random, so pushes fall anywhere between stream ticks;
    about 3 commands/s, above any real BCI decoder's rate, and within the streamer's share of immediate sends).
    `sync`: a synchronous outlet (`transport_flags=pylsl.transp_sync_blocking`: `push_sample` writes to the
    inlet's socket in the pushing thread, no liblsl send thread to wake), the decoder's choice; liblsl makes
    those only for numeric formats, so it pushes int32 marker codes (OUTLET_CODES) instead of strings."""
    import pylsl

    from bci_adapters.lsl import quiet_liblsl

    quiet_liblsl()
    flag = {"stop": False}
    _on_term(flag)
    fmt = pylsl.cf_int32 if sync else pylsl.cf_string
    info = pylsl.StreamInfo(name, "Markers", 1, pylsl.IRREGULAR_RATE, fmt, f"bench-{os.getpid()}")
    outlet = pylsl.StreamOutlet(info, transport_flags=pylsl.transp_sync_blocking if sync else 0)
    rng = random.Random(0)
    pushes: list[tuple[float, str]] = []
    print("OUTLET", flush=True)
    label = "down"
    while not flag["stop"]:
        time.sleep(rng.uniform(0.25, 0.45))
        label = "up" if label == "down" else "down"
        t = time.monotonic()
        outlet.push_sample([OUTLET_CODES[label]] if sync else [label])
        pushes.append((t, label))
    Path(out_path).write_text(json.dumps({"pushes": pushes}))


def _trace_lsl(adapter: Any, probe: dict) -> None:
    """Probes on an LSL adapter: when its inlet thread hands a sample over (`lsl_thread`, thread path only) and
    when the loop takes it in (`lsl_loop`), both time.monotonic()."""
    reader = getattr(adapter, "_reader", None)
    if reader is None:
        return
    post0, on_sample0 = reader._post, adapter._on_sample

    def post(fn: Any, *args: Any) -> bool:
        if fn is reader._on_sample:
            probe["lsl_thread"].append(time.monotonic())
        return post0(fn, *args)

    def on_sample(*args: Any) -> None:
        probe["lsl_loop"].append(time.monotonic())
        on_sample0(*args)

    reader._post = post
    reader._on_sample = on_sample
    adapter._on_sample = on_sample


PREVIOUS_SWITCH_INTERVAL_S = 0.005  # CPython's default, which the GCS ran BCI flights at before


class PathSwitch:
    """Earlier send paths and the shipped one, switchable inside one flight, so they are measured side by side
    under the same load. `set(mode)`: "new" (the shipped code), "previous" (the path at the start of this
    session, 2beff34: the new one with this session's pieces, SESSION_PIECES, put back), "55a9b53" (the path
    before the last session: every piece put back), or "new-PIECE[-PIECE]" (the new path with those pieces
    put back as they were, to tell what each one brings). The pieces:
    - `direct` (2beff34): the adapter queues each command for the BCI pump's task (`asyncio.Queue`, one loop
      pass later) instead of handing it to the pump in the callback that decoded it (`deliver_to`);
    - `wake` (55a9b53): the control task waits on its fresh-sample and wake-up Events through `asyncio.wait`
      (a wake-up reaches it three loop passes later, after whatever else was ready), and a wake-up step
      publishes its ControlStep before the setpoint leaves (`gcs.flight.control`);
    - `sleep` (55a9b53): the last part of a loop wait sleeps blind instead of waiting on the descriptors
      (`gcs.core.clock`);
    - `gil` (55a9b53): the GIL switch interval is CPython's 5 ms instead of the BCI pump's 0.5 ms
      (`gcs.flight.pipeline`)."""

    PIECES = ("direct", "wake", "sleep", "gil")
    SESSION_PIECES = ("direct",)  # what this session changed: "previous" puts these back

    def __init__(self, flight: Any) -> None:
        from gcs.core import clock

        self._clock = clock
        self._wait_io = clock._wait_io
        self.control = flight.control
        self.pump = flight.bci
        self.mode = "new"

    def set(self, mode: str) -> None:
        from gcs.flight.pipeline import BCI_SWITCH_INTERVAL_S

        if mode == "previous":
            old = set(self.SESSION_PIECES)
        elif mode == "55a9b53":
            old = set(self.PIECES)
        else:
            head, *rest = mode.split("-")
            if head != "new" or not set(rest) <= set(self.PIECES):
                raise ValueError(f"unknown path {mode!r}")
            old = set(rest)
        self.mode = mode
        self._set_direct(previous="direct" in old)
        self._set_wake(previous="wake" in old)
        sleep = lambda selector, timeout_s: time.sleep(timeout_s)  # noqa: E731 - the blind sleep, as it was
        self._clock._wait_io = sleep if "sleep" in old else self._wait_io
        sys.setswitchinterval(PREVIOUS_SWITCH_INTERVAL_S if "gil" in old else BCI_SWITCH_INTERVAL_S)

    def _set_direct(self, previous: bool) -> None:
        """The adapter's commands through its queue and the pump's task (previous), or handed to the pump in
        the callback that decoded them (new; only while the pump delivers directly, i.e. it is running)."""
        pump = self.pump
        deliver_to = getattr(getattr(pump, "adapter", None), "deliver_to", None)
        receiver = getattr(pump, "deliver", None)
        if deliver_to is None or receiver is None:
            return
        deliver_to(None if previous else receiver)

    def _set_wake(self, previous: bool) -> None:
        import asyncio

        ct = self.control
        if not previous:
            ct.__dict__.pop("_wait", None)
            ct.__dict__.pop("_step", None)
            if self.pump is not None:
                self.pump.wake = ct.wake
            return

        async def wait(deadline: float) -> None:
            fresh = ct.session.position_fresh
            if fresh.is_set() or ct._wake.is_set():
                return
            waits = (asyncio.ensure_future(fresh.wait()), asyncio.ensure_future(ct._wake.wait()))
            try:
                timeout = max(0.0, deadline - asyncio.get_running_loop().time())
                await asyncio.wait(waits, timeout=timeout, return_when=asyncio.FIRST_COMPLETED)
            finally:
                for w in waits:
                    w.cancel()

        def step(now: float, dt_s: float, state: Any, ref: Any, *, send_now: bool = False) -> None:
            st = ct.controller.step(now, dt_s, state, ref)
            ct._last = (now, state, ref)
            ct.steps += 1
            ct.streamer.submit(st.setpoint)
            ct.feed.control.publish(st)
            if st.authority is not None:
                ct.feed.authority.publish(st.authority)
            if send_now:
                ct.streamer.send_now()

        def wake() -> None:
            ct._wake.set()
            waiter = ct._waiter  # a wait begun on the new path just before the switch (at most one sample long)
            if waiter is not None and not waiter.done():
                waiter.set_result(None)

        ct._wait = wait
        ct._step = step
        if self.pump is not None:
            self.pump.wake = wake


def gcs_main(spec: dict) -> None:
    import asyncio
    import resource

    from gcs.core import clock
    from gcs.core.types import BciCommand
    from gcs.flight.build import BciSpec, SharedControlSpec, build_flight
    from gcs.flight.flight import Flight, FlightConfig
    from gcs.flight.pipeline import SharedControl
    from gcs.flight.supervision import SignalAction
    from gcs.flight.topics import FlightFeed

    measure_s = float(spec.get("measure_s", 20.0))
    warmup_s = float(spec.get("warmup_s", 1.0))
    control = spec.get("control", "autopilot")
    rerun_path = spec.get("rerun")
    toggle_s = spec.get("toggle_send_now_s")
    path_s = spec.get("toggle_path_s")  # blocks of the earlier paths and the new one (PathSwitch)
    count_types = bool(spec.get("count_types"))
    # probe_step: per wake-up step (start, law stepped, frame packed, sendto returned), time.monotonic()
    step_parts: list[list[float]] | None = [] if spec.get("probe_step") else None
    out: dict = {"spec": spec}

    async def main() -> None:
        config = FlightConfig(
            connect=f"udpin:127.0.0.1:{spec['gcs_port']}",
            track=spec.get("track", "runway"),
            altitude_m=float(spec.get("altitude_m", 3.0)),
            duration_s=measure_s + warmup_s + 30.0,
            control=control,
            stream_hz=float(spec.get("rate_hz", 20.0)),
            budget_bytes_s=spec.get("budget_bytes_s"),
            signal_action=SignalAction.HOLD,
            heartbeat_timeout_s=15.0,
            ready_timeout_s=30.0,
        )
        if spec.get("keep_vehicle_streams"):  # leave the vehicle's default telemetry untrimmed
            import dataclasses

            config = dataclasses.replace(config, session=dataclasses.replace(config.session, unused_streams=()))
        control_spec, bci, extra = None, None, []
        if control != "autopilot":
            control_spec = SharedControlSpec(control)
            if spec.get("bci"):
                from bci_adapters import registry

                def open_traced(context: Any) -> Any:
                    adapter = registry.open_adapter(spec["bci"], context)
                    _trace_lsl(adapter, probe)
                    return adapter

                bci = BciSpec(adapter=open_traced)
        sink = None
        if rerun_path:
            from gcs.sinks import rerun as viz

            sink = viz.RerunSink(f"save={rerun_path}")
            extra.append(viz.flight_task(sink))

        probe: dict = {
            "sends": [],
            "lsl_thread": [],
            "lsl_loop": [],
            "wake_steps": [],
            "commands": [],
            "phases": [],
            "step_cpu": [],
            "up_bytes": 0,
            "down_bytes": 0,
            "up_types": {},
            "down_types": {},
        }
        flight: Flight | None = None

        async def measure(feed: FlightFeed) -> None:
            fl = flight
            assert fl is not None
            while fl.phase != "track" or fl.control_task is None:
                await asyncio.sleep(0.05)
            await asyncio.sleep(warmup_s)
            steps0 = fl.control.steps
            n_steps0 = len(probe["step_cpu"])
            up0, down0 = probe["up_bytes"], probe["down_bytes"]
            probe["up_types"].clear()
            probe["down_types"].clear()
            probe["measuring"] = True
            w0, c0 = time.monotonic(), time.process_time()
            sent0 = fl.streamer.setpoints_sent
            imm0 = fl.streamer.immediate_sends
            if path_s:
                # the previous path (2beff34) and the new one in alternating blocks (PathSwitch, spec "paths")
                k = 0
                end = w0 + measure_s
                modes = spec.get("paths", ("previous", "new"))
                while time.monotonic() < end - 0.5:
                    mode = modes[k % len(modes)]
                    paths.set(mode)
                    t_a = time.monotonic()
                    await asyncio.sleep(min(path_s, end - t_a))
                    probe["phases"].append((t_a, time.monotonic(), mode))
                    k += 1
                paths.set("new")
            elif toggle_s:
                # cycle the BCI send path in blocks: shipped send_now / the plain next-tick alternative
                modes = ("immediate", "next_tick")
                k = 0
                end = w0 + measure_s
                while time.monotonic() < end - 0.5:
                    mode = modes[k % len(modes)]
                    fl.streamer.__dict__.pop("send_now", None)
                    if mode == "next_tick":
                        # a woken control step then only submits (the instance's probe, popped again below)
                        fl.streamer.send_now = lambda: False  # type: ignore[method-assign]  # shadows the method
                    t_a = time.monotonic()
                    await asyncio.sleep(min(toggle_s, end - t_a))
                    probe["phases"].append((t_a, time.monotonic(), mode))
                    k += 1
                fl.streamer.__dict__.pop("send_now", None)
            elif spec.get("busy_after_s") is not None:
                # first part idle, then one process spinning on a core (started and ended here, in the window)
                await asyncio.sleep(float(spec["busy_after_s"]))
                t_busy = time.monotonic()
                proc = subprocess.Popen(burner_args(measure_s + 10.0), stdout=subprocess.DEVNULL)
                out["_burner"] = proc
                try:
                    await asyncio.sleep(max(0.0, w0 + measure_s - time.monotonic()))
                finally:
                    proc.kill()
                    proc.wait()
                    out.pop("_burner", None)
                out["busy_from_t"] = t_busy
            else:
                await asyncio.sleep(measure_s)
            w1, c1 = time.monotonic(), time.process_time()
            probe["measuring"] = False
            out.update(
                window_wall_s=w1 - w0,
                window_cpu_s=c1 - c0,
                window_t0=w0,
                window_t1=w1,
                setpoints_sent=fl.streamer.setpoints_sent - sent0,
                immediate_sends=fl.streamer.immediate_sends - imm0,
                rate_hz=fl.streamer.rate_hz,
                requested_rate_hz=fl.streamer.requested_rate_hz,
                control_steps=len(probe["step_cpu"]) - n_steps0,
                law_ticks=fl.control.steps - steps0,
                up_bytes=probe["up_bytes"] - up0,
                down_bytes=probe["down_bytes"] - down0,
                up_types=dict(probe["up_types"]),
                down_types=dict(probe["down_types"]),
            )
            fl.abort.request("benchmark window over")

        measure.__name__ = "measure"
        flight = build_flight(config, control_spec, bci=bci, tasks=[*extra, measure])

        # ---- probes (wrappers around the GCS's own calls; counted only inside the window) ----
        link = flight.link
        send0, outgoing0, on_bytes0 = link.send, link._on_outgoing, link._on_bytes

        def send(msg: Any) -> None:
            send0(msg)
            if probe.get("measuring") and msg.get_type() == SPTLN:
                probe["sends"].append(time.monotonic())

        def on_outgoing(frame: bytes) -> None:
            cur = probe.get("cur")
            if cur is not None:
                cur.append(time.monotonic())  # the frame is packed: the link hands it to the transport
            outgoing0(frame)
            if cur is not None:
                cur.append(time.monotonic())  # sendto returned
            if probe.get("measuring"):
                probe["up_bytes"] += len(frame)

        def on_bytes(data: bytes) -> None:
            on_bytes0(data)
            if probe.get("measuring"):
                probe["down_bytes"] += len(data)

        probes = send, on_outgoing, on_bytes
        link.send, link._on_outgoing, link._on_bytes = probes  # type: ignore[method-assign]  # wrap the link's own
        if count_types:
            from pymavlink.dialects.v20 import ardupilotmega as mavlink

            up_parser = mavlink.MAVLink(None)

            def on_outgoing_typed(frame: bytes) -> None:
                on_outgoing(frame)
                if probe.get("measuring"):
                    for m in up_parser.parse_buffer(frame) or []:
                        k = m.get_type()
                        n, b = probe["up_types"].get(k, (0, 0))
                        probe["up_types"][k] = (n + 1, b + len(frame))

            def typed(msg: Any) -> None:
                if probe.get("measuring"):
                    k = msg.get_type()
                    n, b = probe["down_types"].get(k, (0, 0))
                    probe["down_types"][k] = (n + 1, b + len(msg.get_msgbuf()))

            link._on_outgoing = on_outgoing_typed  # type: ignore[method-assign]  # a probe, as above
            link.add_handler(typed)
        controller = flight.control.controller
        step0 = controller.step

        def step(*a: Any, **kw: Any) -> Any:
            c = time.thread_time()
            r = step0(*a, **kw)
            cur = probe.get("cur")
            if cur is not None:
                cur.append(time.monotonic())  # the law stepped
            if probe.get("measuring"):
                probe["step_cpu"].append(time.thread_time() - c)
            return r

        controller.step = step  # type: ignore[method-assign]  # a probe on this instance, like the link's
        control_task = flight.control
        paths = PathSwitch(flight)
        wake_step0 = control_task._wake_step

        def wake_step(now: float) -> None:
            t0 = time.monotonic()
            probe["wake_steps"].append(t0)
            if step_parts is not None:  # spec probe_step: where the wake-up step's time goes
                probe["cur"] = [t0]
                try:
                    wake_step0(now)
                finally:
                    step_parts.append(probe.pop("cur"))
            else:
                wake_step0(now)

        control_task._wake_step = wake_step  # type: ignore[method-assign]  # a probe, as above
        if control_spec is not None:
            shared = cast(SharedControl, controller)  # what build_flight makes for a control spec
            push0 = shared.push

            def push(cmd: BciCommand, now_s: float) -> bool:
                probe["commands"].append((time.monotonic(), cmd.intent.value))
                return push0(cmd, now_s)

            shared.push = push  # type: ignore[method-assign]  # a probe, as above
        try:
            result = await flight.run()
        finally:
            if sink is not None:
                sink.close()
        out["result"] = result.summary()
        out["sends"] = probe["sends"]
        out["commands"] = probe["commands"]
        out["phases"] = probe["phases"]
        out["lsl_thread"] = probe["lsl_thread"]
        out["lsl_loop"] = probe["lsl_loop"]
        out["wake_steps"] = probe["wake_steps"]
        if step_parts is not None:
            out["step_parts"] = step_parts
        out["step_cpu_s"] = probe["step_cpu"]
        if sink is not None:
            out["rerun_stats"] = sink.stats

    if spec.get("switch_interval"):
        sys.setswitchinterval(float(spec["switch_interval"]))
    try:
        if spec.get("profile"):  # cProfile the whole GCS process (for docs/performance.md)
            import cProfile

            cProfile.runctx(
                "clock.run(main(), speedup=1.0)", globals(), {"clock": clock, "main": main}, spec["profile"]
            )
        else:
            clock.run(main(), speedup=1.0)
    finally:
        proc = out.pop("_burner", None)
        if proc is not None and proc.poll() is None:
            proc.kill()
    # Peak RSS of this process: VmHWM (this mm's high-water mark). getrusage's ru_maxrss is kept too, but on
    # Linux it carries the spawning parent's peak across exec (subprocess uses vfork), so it can overstate.
    out["ru_maxrss_kb"] = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss
    out["maxrss_kb"] = out["ru_maxrss_kb"]
    try:
        for line in Path("/proc/self/status").read_text().splitlines():
            if line.startswith("VmHWM:"):
                out["maxrss_kb"] = int(line.split()[1])
    except OSError:
        pass
    if rerun_path and os.path.exists(rerun_path):
        out["rrd_bytes"] = os.path.getsize(rerun_path)
        os.unlink(rerun_path)
    print("RESULT " + json.dumps(out, default=float), flush=True)


if __name__ == "__main__":
    role = sys.argv[1]
    if role == "relay":
        relay_main(int(sys.argv[2]), sys.argv[3])
    elif role == "outlet":
        outlet_main(sys.argv[2], sys.argv[3], sync=sys.argv[4:] == ["sync"])
    elif role == "gcs":
        gcs_main(json.loads(sys.argv[2]))
    else:
        raise SystemExit(f"unknown role {role!r}")
