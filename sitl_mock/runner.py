"""Runs one mock vehicle on the event loop: physics + autopilot + MAVLink endpoint, paced by the loop clock.

Owns: composing `Simulator`, `ParamTable`, `MockAutopilot` and `MavlinkEndpoint` on a set of transports, the
pacing loop (real time, `ScaledTimeLoop` speedup, or `VirtualTimeLoop` lock-step), fault injection handles
(`set_link_outage`, `outage`, `set_link_faults`, `fail_motor`, `set_wind`, `command_faults`), the simulated RC
transmitter (`rc`, `rc_script`) and `SimProcess`, a helper that runs `python -m sitl_mock` as a subprocess and
always ends it. Must not: implement
physics, mode logic or the MAVLink protocol itself, or read a clock other than the running loop's.

Pacing: the runner wakes every `wake_wall_s` of WALL time (a few ms; in loop time that is
`wake_wall_s * speedup`), then runs every physics step that is due (`while sim.t_s + dt <= loop_time`),
calling `autopilot.tick` before and `endpoint.service` after each step, so telemetry carries the right
sample times even when a hundred steps run per wake. One asyncio sleep per physics step would cap the
speedup at ~40x on a small machine. If the machine cannot keep up, the vehicle clock slips (the achieved
speedup is lower than requested) rather than the loop starving its sockets, and the runner says so every
`SLIP_REPORT_WALL_S` of wall time while it slips ("sim runs at 6.1x, asked for 10x (slipped 3.2 s): the machine
cannot keep up", passed to `on_event`, else logged). `clock_rate` (tests): the vehicle's clock runs at that many
times the loop's (physics, autopilot and telemetry schedule alike), a vehicle slower or faster than its GCS
inside one process.
"""

from __future__ import annotations

import asyncio
import inspect
import logging
import math
import os
import re
import signal
import subprocess
import sys
import threading
import time
from collections.abc import Callable, Iterable, Sequence
from typing import Any, cast

import numpy as np

from gcs.core.clock import speedup_of
from gcs.core.loopback import LoopbackEnd
from sitl_mock.autopilot import MockAutopilot
from sitl_mock.autopilot.rc import RcAction, RcTransmitter
from sitl_mock.endpoint import ARDUPILOT, PX4, CommandFaults, MavlinkEndpoint
from sitl_mock.endpoint.signing import VehicleSigning
from sitl_mock.params import ParamTable
from sitl_mock.radio import RadioConfig, RadioLink
from sitl_mock.sim import Simulator
from sitl_mock.transports import LinkFaults, VehicleTransport, open_transport

log = logging.getLogger(__name__)

#: homes of the real SITLs: PX4's Zurich default, ArduPilot's CMAC field (Canberra)
DEFAULT_HOMES = {PX4: (47.397742, 8.545594, 488.0), ARDUPILOT: (-35.363261, 149.165230, 584.0)}
DEFAULT_URLS = {PX4: ("udpout:127.0.0.1:14540", "udpout:127.0.0.1:14550"), ARDUPILOT: ("tcpin:127.0.0.1:5760",)}

MAX_LAG_S = 0.5  # vehicle seconds the sim may fall behind the loop clock before it slips
MAX_STEPS_PER_WAKE = 2500  # then yield to the loop so sockets are served
SLIP_REPORT_WALL_S = 10.0  # while slipping, say how fast the sim really runs this often (wall seconds)


class MockVehicle:
    """One in-process mock vehicle; an async context manager.

    ```python
    a, b = loopback_pair()
    async with MockVehicle("px4", [b], seed=0) as vehicle:   # on VirtualTimeLoop for lock-step tests
        ...                                                   # talk MAVLink on `a`
        vehicle.set_link_outage(True); vehicle.fail_motor(0); vehicle.set_wind((3, 0, 0), gust_m_s=1)
        vehicle.rc.select_mode("POSCTL"); vehicle.rc.move_sticks(throttle=-0.5)  # the safety pilot
    ```
    `transports` are URLs (`udpout:…`, `udpin:…`, `tcpin:…`, `DEVICE,BAUD`), `LoopbackEnd`s or `VehicleTransport`s;
    None means the personality's SITL defaults. Loss/latency apply to every transport, both directions.
    """

    def __init__(
        self,
        autopilot: str = PX4,
        transports: Iterable[str | LoopbackEnd | VehicleTransport] | None = None,
        *,
        home: tuple[float, float, float] | None = None,
        seed: int = 0,
        wind: Sequence[float] = (0.0, 0.0, 0.0),
        gust: float = 0.0,
        loss: float = 0.0,
        latency_s: float = 0.0,
        boot_to_armable_s: float | None = None,
        physics_hz: int = 250,
        wake_wall_s: float = 0.004,
        on_event: Callable[[float, str], None] | None = None,
        local_offset_ned_m: Sequence[float] = (0.0, 0.0, 0.0),
        command_faults: CommandFaults | None = None,
        rc_script: Sequence[RcAction] = (),
        signing_key: bytes | None = None,
        secure_links: Iterable[int] = (0,),
        clock_rate: float = 1.0,
        radio: RadioConfig | None = None,
    ) -> None:
        personality = str(autopilot).lower()
        if personality not in (PX4, ARDUPILOT):
            raise ValueError(f"autopilot must be px4 or ardupilot, got {autopilot!r}")
        self.personality = personality
        if not (clock_rate > 0 and math.isfinite(clock_rate)):
            raise ValueError(f"clock_rate must be a finite number > 0, got {clock_rate!r}")
        self.clock_rate = float(clock_rate)
        self.targets = list(transports) if transports is not None else list(DEFAULT_URLS[personality])
        self.home = cast(tuple[float, float, float], tuple(home) if home is not None else DEFAULT_HOMES[personality])
        self.seed = int(seed)
        self.wind = tuple(float(v) for v in wind)
        self.gust = float(gust)
        self.faults = LinkFaults(loss, loss, latency_s, latency_s)
        self.boot_to_armable_s = boot_to_armable_s
        self.physics_hz = physics_hz
        self.wake_wall_s = float(wake_wall_s)
        self.on_event = on_event
        # a 3-vector by contract; MavlinkEndpoint checks it
        self.local_offset_ned_m = cast(tuple[float, float, float], tuple(float(v) for v in local_offset_ned_m))
        # lost ACKs, ignored commands, refused mode changes (sitl_mock.endpoint.faults); mutable while running
        self.command_faults = command_faults if command_faults is not None else CommandFaults()
        # MAVLink 2 signing (sitl_mock.endpoint.signing): the stored key, and which links count as USB; kept
        # across reboots like the real ones keep theirs
        self.signing = VehicleSigning(personality, signing_key, frozenset(int(i) for i in secure_links))
        self.rc_script = list(rc_script)
        # a SiK radio pair between the endpoint and every transport (sitl_mock.radio); None: a plain link
        self.radio = radio
        self.radios: list[RadioLink] = []
        self.events: list[tuple[float, str]] = []
        self.transports: list[VehicleTransport] = []
        self.sim: Simulator | None = None
        self.params: ParamTable | None = None
        self.autopilot: MockAutopilot | None = None
        self.endpoint: MavlinkEndpoint | None = None
        self._task: asyncio.Task | None = None
        self._stopping = False
        self._outage_handle: asyncio.TimerHandle | None = None
        self.t0_loop_s = 0.0
        self.steps = 0
        self.slipped_s = 0.0

    # ------------------------------------------------------------------ lifecycle
    async def __aenter__(self) -> MockVehicle:
        await self.start()
        return self

    async def __aexit__(self, *exc) -> None:
        await self.stop()

    async def start(self) -> None:
        rng = np.random.default_rng(self.seed)
        sim_seed, link_seed = (int(v) for v in rng.integers(0, 2**63 - 1, size=2))
        self.sim = Simulator(physics_hz=self.physics_hz, seed=sim_seed)
        if any(self.wind) or self.gust:
            self.sim.set_wind(self.wind, self.gust)
        self.params = ParamTable(self.personality)
        kwargs: dict[str, Any] = {}
        sig = inspect.signature(MockAutopilot)
        if self.boot_to_armable_s is not None:
            for name in ("boot_to_armable_s", "boot_s"):
                if name in sig.parameters:
                    kwargs[name] = self.boot_to_armable_s
                    break
        self.autopilot = MockAutopilot(self.personality, self.sim, self.params, self.home, **kwargs)
        self.autopilot.rc.schedule(self.rc_script)
        self.endpoint = MavlinkEndpoint(
            self.personality,
            self.sim,
            self.autopilot,
            self.params,
            uid=self.seed + 0x5EED,
            local_offset_ned_m=self.local_offset_ned_m,
            command_faults=self.command_faults,
            signing=self.signing,
        )
        link_rng = np.random.default_rng(link_seed)
        try:
            for target in self.targets:
                t = open_transport(target, self.faults, np.random.default_rng(link_rng.integers(0, 2**63 - 1)))
                if self.radio is not None:
                    t = RadioLink(
                        t, self.radio, np.random.default_rng(link_rng.integers(0, 2**63 - 1)), self._distance_m
                    )
                    self.radios.append(t)
                await t.start()
                self.transports.append(t)
                self.endpoint.attach(t)
        except BaseException:
            for t in self.transports:
                t.close()
            raise
        loop = asyncio.get_running_loop()
        self.t0_loop_s = loop.time()
        self._task = asyncio.create_task(self._run(), name=f"mock-vehicle-{self.personality}")

    async def stop(self) -> None:
        self._stopping = True
        if self._task is not None:
            self._task.cancel()
            try:
                await self._task
            except asyncio.CancelledError:
                pass
            self._task = None
        if self._outage_handle is not None:
            self._outage_handle.cancel()
        for t in self.transports:
            t.close()

    async def wait(self) -> None:
        """Until the run task ends (it only ends on error or stop)."""
        if self._task is not None:
            await self._task

    # ------------------------------------------------------------------ faults / test API
    def set_link_outage(self, on: bool) -> None:
        """Drop everything on every transport, both directions, until switched off."""
        for t in self.transports:
            t.outage = bool(on)

    def outage(self, duration_s: float) -> None:
        """A link outage for `duration_s` loop seconds, starting now."""
        self.set_link_outage(True)
        if self._outage_handle is not None:
            self._outage_handle.cancel()
        self._outage_handle = asyncio.get_running_loop().call_later(duration_s, self.set_link_outage, False)

    def set_link_faults(self, faults: LinkFaults) -> None:
        """Replace the link faults (loss, latency, jitter, reordering, duplicates, loss bursts) on every
        transport from now on; frames already in flight keep the delay they were given."""
        self.faults = faults
        for t in self.transports:
            t.faults = faults

    def link_fault_counts(self) -> dict[str, int]:
        """What the link faults did so far, summed over the transports (`VehicleTransport.fault_counts`)."""
        out: dict[str, int] = {}
        for t in self.transports:
            for key, n in t.fault_counts.items():
                out[key] = out.get(key, 0) + n
        return out

    def _distance_m(self) -> float:
        """The vehicle's distance from where it booted (m): the radio's range model."""
        if self.sim is None:
            return 0.0
        n, e, d = self.sim.state().pos_ned_m
        return math.sqrt(n * n + e * e + d * d)

    def radio_stats(self) -> dict[str, dict[str, int]]:
        """The radios' counters (`sitl_mock.radio.RadioStats`) summed over the transports, by radio."""
        out: dict[str, dict[str, int]] = {}
        for r in self.radios:
            for side, counts in r.stats().items():
                mine = out.setdefault(side, {})
                for key, n in counts.items():
                    mine[key] = min(mine.get(key, n), n) if key == "txbuf_min" else mine.get(key, 0) + n
        return out

    def fail_motor(self, index: int, efficiency: float = 0.0) -> None:
        assert self.sim is not None, "start() first"
        self.sim.fail_motor(index, efficiency)

    def set_wind(self, steady_ned_m_s: Sequence[float] = (0.0, 0.0, 0.0), gust_m_s: float = 0.0) -> None:
        assert self.sim is not None, "start() first"
        self.sim.set_wind(tuple(float(v) for v in steady_ned_m_s), float(gust_m_s))

    @property
    def rc(self) -> RcTransmitter:
        """The safety pilot's simulated RC transmitter: `vehicle.rc.set_mode_switch(2)`, `.select_mode("POSCTL")`,
        `.move_sticks(throttle=-0.5)`, `.center_sticks()` (see `sitl_mock.autopilot.rc`)."""
        assert self.autopilot is not None, "start() first"
        return self.autopilot.rc

    def endpoints(self) -> list[str]:
        return [t.describe() for t in self.transports]

    @property
    def t_s(self) -> float:
        """Vehicle time since boot (simulated seconds)."""
        assert self.sim is not None, "start() first"
        return self.sim.t_s

    async def run_for(self, duration_s: float) -> None:
        """Let `duration_s` loop seconds pass (virtual or scaled)."""
        await asyncio.sleep(duration_s)

    async def wait_until(self, predicate: Callable[[], bool], timeout_s: float, poll_s: float = 0.05) -> bool:
        """Poll `predicate` every `poll_s` loop seconds; True when it held within `timeout_s`."""
        loop = asyncio.get_running_loop()
        end = loop.time() + timeout_s
        while True:
            if predicate():
                return True
            if loop.time() >= end:
                return False
            await asyncio.sleep(poll_s)

    # ------------------------------------------------------------------ pacing
    def _wake_s(self, loop: asyncio.AbstractEventLoop) -> float:
        assert self.sim is not None
        dt = self.sim.dt_s
        speedup = speedup_of(loop)
        if math.isinf(speedup):  # virtual time: lock-step, a couple of physics steps per wake
            return dt * max(1, round(0.008 / dt))
        return max(dt, self.wake_wall_s * speedup)

    async def _run(self) -> None:
        loop = asyncio.get_running_loop()
        sim, ap, ep = self.sim, self.autopilot, self.endpoint
        assert sim is not None and ap is not None and ep is not None  # start() made them
        dt = sim.dt_s
        wake = self._wake_s(loop)
        eps = dt * 1e-6
        rate = self.clock_rate
        ep.service(sim.t_s)
        report = (loop.time(), sim.t_s, self.slipped_s)  # since when the slip report counts
        while not self._stopping:
            woke = loop.time()
            target = (woke - self.t0_loop_s) * rate
            lag = target - sim.t_s
            if lag > MAX_LAG_S:  # can't keep up: slip the vehicle clock, stay responsive
                self.t0_loop_s += (lag - MAX_LAG_S) / rate
                self.slipped_s += lag - MAX_LAG_S
                target = (loop.time() - self.t0_loop_s) * rate
            report = self._report_slip(loop, woke, report)
            n = 0
            while sim.t_s + dt <= target + eps and n < MAX_STEPS_PER_WAKE:
                ap.tick(sim.t_s)
                sim.step(1)
                ep.service(sim.t_s)
                n += 1
            self.steps += n
            if n:
                self._log_events()
            # fixed wake cadence: the work just done counts against the sleep (0 = just poll the sockets)
            await asyncio.sleep(max(0.0, wake - (loop.time() - woke)))

    def _report_slip(
        self, loop: asyncio.AbstractEventLoop, woke: float, report: tuple[float, float, float]
    ) -> tuple[float, float, float]:
        """Every SLIP_REPORT_WALL_S of wall time: if the vehicle clock slipped meanwhile, say how fast it ran."""
        speedup = speedup_of(loop)
        since_s, sim_s, slipped_s = report
        if math.isinf(speedup) or woke - since_s < SLIP_REPORT_WALL_S * speedup:
            return report
        assert self.sim is not None
        if self.slipped_s > slipped_s:
            achieved = (self.sim.t_s - sim_s) / (woke - since_s) * speedup
            text = (
                f"sim runs at {achieved:.1f}x, asked for {self.clock_rate * speedup:g}x "
                f"(slipped {self.slipped_s:.1f} s): the machine cannot keep up"
            )
            if self.on_event is not None:
                self.on_event(self.sim.t_s, text)
            else:
                log.warning("%s", text)
        return (woke, self.sim.t_s, self.slipped_s)

    def _log_events(self) -> None:
        assert self.sim is not None and self.autopilot is not None  # called from _run only
        try:
            events = self.autopilot.pop_events()
        except Exception:  # noqa: BLE001 - event logging never stops the vehicle
            return
        for e in events:
            self.events.append((self.sim.t_s, e))
            if self.on_event is not None:
                self.on_event(self.sim.t_s, e)


# ---------------------------------------------------------------------- subprocess helper for tests/tools
class SimProcess:
    """Run `python -m sitl_mock ARGS…` for the duration of a `with` block; always terminated on exit.

    Waits for the startup line and exposes `endpoints` (the resolved `--mavlink` addresses, e.g. the real
    port of `tcpin:127.0.0.1:0`) and `lines` (everything it printed, collected by a reader thread).
    """

    STARTUP_RE = re.compile(r"MAVLink on (.*)$")

    def __init__(self, *args: str, startup_timeout_s: float = 15.0, env: dict | None = None) -> None:
        self.args = [str(a) for a in args]
        self.startup_timeout_s = startup_timeout_s
        self.env = env
        self.proc: subprocess.Popen | None = None
        self.lines: list[str] = []
        self.endpoints: list[str] = []
        self._cond = threading.Condition()
        self._reader: threading.Thread | None = None

    def __enter__(self) -> SimProcess:
        env = dict(os.environ if self.env is None else self.env)
        env.setdefault("PYTHONUNBUFFERED", "1")
        self.proc = subprocess.Popen(
            [sys.executable, "-m", "sitl_mock", *self.args],
            stdout=subprocess.PIPE,
            stderr=subprocess.STDOUT,
            text=True,
            env=env,
        )
        self._reader = threading.Thread(target=self._read, daemon=True)
        self._reader.start()
        try:
            deadline = time.monotonic() + self.startup_timeout_s
            with self._cond:
                while not self.endpoints:
                    if self.proc.poll() is not None and not self._reader.is_alive():
                        raise RuntimeError(f"sitl_mock exited with {self.proc.returncode}: {self.output()}")
                    left = deadline - time.monotonic()
                    if left <= 0:
                        raise TimeoutError(f"sitl_mock did not start in {self.startup_timeout_s} s: {self.output()}")
                    self._cond.wait(min(left, 0.1))
        except BaseException:
            self.terminate()
            raise
        return self

    def __exit__(self, *exc) -> None:
        self.terminate()

    def _read(self) -> None:
        assert self.proc is not None and self.proc.stdout is not None
        for line in self.proc.stdout:
            line = line.rstrip("\n")
            with self._cond:
                self.lines.append(line)
                m = self.STARTUP_RE.search(line)
                if m and not self.endpoints:
                    self.endpoints = m.group(1).split()
                self._cond.notify_all()
        with self._cond:
            self._cond.notify_all()

    def output(self) -> str:
        with self._cond:
            return "\n".join(self.lines)

    def wait_for_line(self, pattern: str, timeout_s: float) -> str | None:
        """The first printed line matching regex `pattern` (waits up to `timeout_s` wall seconds)."""
        rx = re.compile(pattern)
        deadline = time.monotonic() + timeout_s
        with self._cond:
            while True:
                for line in self.lines:
                    if rx.search(line):
                        return line
                left = deadline - time.monotonic()
                if left <= 0:
                    return None
                self._cond.wait(min(left, 0.1))

    def terminate(self, timeout_s: float = 5.0) -> int | None:
        """SIGTERM, wait, SIGKILL if needed; returns the exit code."""
        p = self.proc
        if p is None:
            return None
        if p.poll() is None:
            p.send_signal(signal.SIGTERM)
            try:
                p.wait(timeout_s)
            except subprocess.TimeoutExpired:
                p.kill()
                p.wait(timeout_s)
        if self._reader is not None:
            self._reader.join(timeout_s)
        if p.stdout is not None and (self._reader is None or not self._reader.is_alive()):
            p.stdout.close()  # the pipe is ours: an unclosed one is a ResourceWarning at GC
        return p.returncode
