"""The soak's flights: one seed = a long shared-control flight under the recoverable faults, then a short one
ending in an autopilot reboot and a short one ending in a pilot takeover; every invariant checked as it flies.

Owns: `run_seed(seed, minutes)` (the three flights on the in-process mock, virtual time, PX4 personality), the
fault injector (`Injector`: the schedule of tests.soak.faults applied at the mock, its link and the BCI), the
invariant monitor (`Monitor`: counts checks and violations per invariant, with the first few violations
described) and the log capture (`LogCapture`). Must not: change what the flight does, or relax an invariant.

Invariants (each a count of checks and of violations):
- `fence`: the vehicle's true position (the mock's physics, 10 Hz) is inside brainpilot's fence (+ FENCE_TOL_M)
  and under its ceiling while airborne;
- `stale_setpoint`: every setpoint the streamer picks to fly is either a hold or younger than stale_s;
- `stream_gap`: while the link is up and the stream enabled, a setpoint leaves at least every 3 periods;
- `outage_detected`: every injected outage longer than link_timeout_s is reported lost within link_timeout_s
  (+ DETECT_TOL_S) of its start;
- `ending`: each flight ends the way its faults say (long: completed and landed, or landed by brainpilot after
  a step failed under the faults (a FlightError, never an internal error), or held by the autopilot's
  own failsafe when the uplink faded longer than its offboard timeout: brainpilot counts that as a takeover,
  commands nothing after it, and the operator quits after HOLD_QUIT_S with the vehicle holding; reboot: the
  flight names the reboot and the new autopilot is never armed or sent a setpoint; takeover: exit reason names
  it and nothing commanding arrives after brainpilot saw the pilot's mode) and never leaves the vehicle armed
  and airborne outside the autopilot's failsafe modes;
- `task_died`: no flight task failed (no "internal error", no control loop failure, no ERROR record);
- `queues`: every flight topic subscription within its bound, the BCI queues, the loop's tasks and timers
  bounded (sampled at 1 Hz);
- `memory`: RSS grows by at most RSS_GROWTH_MB from a quarter into the long flight to its end;
- `log`: the logs are complete: every detected outage has its "link lost" and "link back" lines, every
  command the BCI delivered is in the hygiene log (received), every malformed one has its drop record, the
  reboot and the takeover have theirs.
"""

from __future__ import annotations

import asyncio
import contextlib
import logging
import math
import os
import resource
import time
from collections import Counter, deque
from collections.abc import Callable
from dataclasses import dataclass, field
from typing import Any, ClassVar

from bci_adapters.sim import SimOperatorAdapter
from bci_adapters.sim_operator import OperatorConfig
from controllers.shared import ControlConfig
from controllers.trajectory import make_track
from gcs.core.loopback import LoopbackEnd, loopback_pair
from gcs.flight.build import BciSpec, SharedControlSpec, build_flight
from gcs.flight.flight import Flight, FlightConfig
from gcs.flight.safety import SafetyConfig
from gcs.flight.supervision import PILOT_TOOK_OVER
from gcs.flight.topics import FlightPhase
from gcs.vehicle.events import EventKind
from sitl_mock.runner import MockVehicle
from sitl_mock.transports import LinkFaults
from tests.soak.faults import FaultKind, Schedule, draw_schedule

log = logging.getLogger(__name__)

FENCE_TOL_M = 2.0  # the true position may pass brainpilot's fence by this much (estimator error, braking)
CEILING_TOL_M = 2.0
DETECT_TOL_S = 0.25  # a loss is reported at most this long after link_timeout_s of silence
RSS_GROWTH_MB = 64.0
MAX_TASKS = 64
MAX_TIMERS = 20_000
MAX_BCI_DEPTH = 512
TICK_S = 0.02  # a frame in flight when brainpilot saw the takeover (less than one 20 Hz period)
LEG_SLACK_S = 240.0  # a flight ends at most this long after its duration (landing, a pilot's descent)
HOLD_QUIT_S = 30.0  # standing by under the vehicle's failsafe this long: the operator quits (as a person would)
FAILSAFE_MODES = ("AUTO.LOITER", "AUTO.LAND", "AUTO.RTL")  # what PX4's offboard-loss failsafe may choose
REBOOT_SEEN_S = 0.5  # brainpilot hears that the autopilot restarted within this long
REBOOT_REACT_S = 0.1  # then the stream stops within the supervisor's 50 ms poll plus one 20 Hz period
SAMPLE_S = 0.1
SERIES_S = 5.0
MAX_EXAMPLES = 10
COMMANDING = ("SET_POSITION_TARGET_LOCAL_NED", "SET_POSITION_TARGET_GLOBAL_INT", "SET_MODE")
COMMANDS = (176, 21, 20, 22, 400, 185, 17)  # DO_SET_MODE, NAV_LAND, RTL, TAKEOFF, ARM_DISARM, TERMINATION, LOITER
INVARIANTS = ("fence", "stale_setpoint", "stream_gap", "outage_detected", "ending", "task_died", "queues")
INVARIANTS += ("memory", "log")


def rss_mb() -> float:
    try:
        with open("/proc/self/statm") as f:
            return int(f.read().split()[1]) * os.sysconf("SC_PAGE_SIZE") / 2**20
    except OSError:  # not Linux: the peak is all there is
        return resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024.0


# ---- what is watched ------------------------------------------------------------------------------------------
@dataclass
class Monitor:
    """Counts per invariant: checks made, violations, and the first few violations described."""

    checks: Counter[str] = field(default_factory=Counter)
    violations: Counter[str] = field(default_factory=Counter)
    examples: list[str] = field(default_factory=list)

    def check(self, name: str, ok: bool, what: Any = "") -> bool:
        self.checks[name] += 1
        if not ok:
            self.violations[name] += 1
            if len(self.examples) < MAX_EXAMPLES:
                self.examples.append(f"{name}: {what() if callable(what) else what}")
        return ok


class LogCapture(logging.Handler):
    """The flight's log records (gcs.*, bci_adapters.*) counted by what they say; WARNING+ kept (bounded)."""

    PATTERNS: ClassVar[dict[str, str]] = {
        "link_lost": "link lost during the flight",
        "link_back": "link back after",
        "rebooted": "rebooted",
        "took_over": PILOT_TOOK_OVER,
        "bci_malformed": "bci dropped malformed",
        "bci_stale": "bci dropped stale_on_arrival",
        "bci_future": "bci dropped future_timestamp",
        "task_failed": "flight task failed",
    }
    LOGGERS: ClassVar[tuple[str, ...]] = ("gcs", "bci_adapters")

    def __init__(self) -> None:
        super().__init__(logging.INFO)
        self.counts: Counter[str] = Counter()
        self.levels: Counter[str] = Counter()
        self.kept: deque[tuple[float, str, str]] = deque(maxlen=2000)
        self._saved: list[tuple[logging.Logger, int]] = []

    def emit(self, record: logging.LogRecord) -> None:
        msg = record.getMessage()
        self.levels[record.levelname] += 1
        for key, text in self.PATTERNS.items():
            if text in msg:
                self.counts[key] += 1
        if record.levelno >= logging.WARNING:
            with contextlib.suppress(RuntimeError):
                self.kept.append((round(asyncio.get_running_loop().time(), 3), record.levelname, msg[:300]))

    def __enter__(self) -> LogCapture:
        for name in self.LOGGERS:
            lg = logging.getLogger(name)
            self._saved.append((lg, lg.level))
            lg.setLevel(logging.INFO)
            lg.addHandler(self)
        return self

    def __exit__(self, *exc: object) -> None:
        for lg, level in self._saved:
            lg.removeHandler(self)
            lg.setLevel(level)
        self._saved.clear()


class Outbound:
    """On our side: every commanding message the flight's link sends, in loop time (what left, not what arrived:
    frames already in flight when brainpilot saw a takeover arrive later by the link's latency)."""

    def __init__(self, flight: Flight) -> None:
        self.rows: list[tuple[float, str, int, float]] = []
        link = flight.link
        send = link.send

        def recording_send(msg: Any) -> Any:
            mtype = msg.get_type()
            now = asyncio.get_running_loop().time()
            if mtype in COMMANDING:
                self.rows.append((now, mtype, -1, math.nan))
            elif mtype in ("COMMAND_LONG", "COMMAND_INT") and msg.command in COMMANDS:
                self.rows.append((now, mtype, int(msg.command), float(msg.param1)))
            return send(msg)

        link.send = recording_send  # type: ignore[method-assign]


class Inbound:
    """On the mock's side: every commanding message from our sysid as it arrives, in loop time."""

    def __init__(self, vehicle: MockVehicle) -> None:
        self.rows: list[tuple[float, str, int, float]] = []  # (t, type, command, param1)
        ep = vehicle.endpoint
        assert ep is not None
        handle = ep.handle
        loop = asyncio.get_running_loop()

        def recording_handle(link: Any, msg: Any) -> None:
            mtype = msg.get_type()
            if mtype in COMMANDING:
                self.rows.append((loop.time(), mtype, -1, math.nan))
            elif mtype in ("COMMAND_LONG", "COMMAND_INT") and msg.command in COMMANDS:
                self.rows.append((loop.time(), mtype, int(msg.command), float(msg.param1)))
            handle(link, msg)

        ep.handle = recording_handle  # type: ignore[method-assign]


# ---- one flight -----------------------------------------------------------------------------------------------
@dataclass
class Leg:
    """One flight of a seed and what it needs: its name, the schedule, and what the injector found."""

    name: str  # long | reboot | takeover
    schedule: Schedule
    minutes: float
    occurred: Counter[str] = field(default_factory=Counter)
    outages: list[tuple[float, float]] = field(default_factory=list)  # (loop start, duration)
    series: list[dict[str, float]] = field(default_factory=list)
    t_track_s: float | None = None
    vehicles: list[MockVehicle] = field(default_factory=list)
    inbound: list[Inbound] = field(default_factory=list)
    outbound: Any = None  # Outbound, once the flight is built
    armed_after_reboot: bool = False
    reboot_t: float | None = None  # when the new autopilot started
    held_in: str | None = None  # the mode the vehicle held in when the operator quit a standing-by flight
    result: dict[str, Any] = field(default_factory=dict)


def _safety(track: Any) -> SafetyConfig:
    """A box fence 25 m around the track: near enough that a fault pushing the vehicle out would show."""
    pts = track.sample(2.0)
    n = [p[0] for p in pts]
    e = [p[1] for p in pts]
    return SafetyConfig(
        fence="box", fence_north_m=(min(n) - 25.0, max(n) + 25.0), fence_east_m=(min(e) - 25.0, max(e) + 25.0)
    )


def _link(weather: dict[str, Any]) -> LinkFaults:
    return LinkFaults(
        loss_tx=weather["loss"],
        loss_rx=weather["loss"],
        latency_tx_s=weather["latency_s"],
        latency_rx_s=weather["latency_s"],
        jitter_s=weather["jitter_s"],
        reorder=weather["reorder"],
        duplicate=weather["duplicate"],
        burst=weather["burst"],
        burst_frames=weather["burst_frames"],
    )


async def _wait_track(flight: Flight) -> float:
    loop = asyncio.get_running_loop()
    while flight.phase is not FlightPhase.TRACK:
        await asyncio.sleep(0.05)
    return loop.time()


async def _inject(leg: Leg, flight: Flight, bci: Any, vehicle_end: LoopbackEnd, mon: Monitor) -> None:
    """Apply the leg's faults at their times into the tracking phase."""
    loop = asyncio.get_running_loop()
    leg.t_track_s = t0 = await _wait_track(flight)
    sched, vehicle = leg.schedule, leg.vehicles[0]
    if leg.name == "long":
        for f in sched.faults:
            await asyncio.sleep(max(0.0, t0 + f.at_s - loop.time()))
            v = leg.vehicles[-1]
            if f.kind is FaultKind.LOSS:
                v.set_link_faults(_link(f.params))
                loop.call_later(f.duration_s, v.set_link_faults, LinkFaults())
                for kind in (FaultKind.LATENCY, FaultKind.JITTER):
                    if f.params[{FaultKind.LATENCY: "latency_s", FaultKind.JITTER: "jitter_s"}[kind]] > 0:
                        leg.occurred[kind.value] += 1
            elif f.kind is FaultKind.OUTAGE:
                v.outage(f.duration_s)
                leg.outages.append((loop.time(), f.duration_s))
                leg.occurred[f.kind.value] += 1
            elif f.kind is FaultKind.GUST:
                v.set_wind(f.params["wind"], f.params["gust"])
                loop.call_later(f.duration_s, v.set_wind, (0.0, 0.0, 0.0), 0.0)
                leg.occurred[f.kind.value] += 1
            elif f.kind is FaultKind.WEAK_MOTOR:
                v.fail_motor(f.params["motor"], f.params["efficiency"])
                loop.call_later(f.duration_s, v.fail_motor, f.params["motor"], 1.0)
                leg.occurred[f.kind.value] += 1
            elif f.kind is FaultKind.BCI_DROPOUT:
                bci.dropout(f.duration_s)
            elif f.kind is FaultKind.BCI_GARBAGE:
                bci.garbage(f.params["n"], f.duration_s, f.params["seed"])
    elif leg.name == "reboot":
        vehicle.set_link_faults(LinkFaults(loss_tx=sched.reboot.params["loss"], loss_rx=sched.reboot.params["loss"]))
        await asyncio.sleep(max(0.0, t0 + sched.reboot.at_s - loop.time()))
        await vehicle.stop()  # the autopilot restarts: a new one boots on the same link, disarmed on the ground
        new = MockVehicle("px4", [vehicle_end], seed=sched.seed * 7 + 1000, boot_to_armable_s=0.5)
        await new.start()
        leg.reboot_t = loop.time()
        leg.vehicles.append(new)
        leg.inbound.append(Inbound(new))
        leg.occurred[FaultKind.REBOOT.value] += 1
        while True:
            leg.armed_after_reboot |= bool(new.autopilot and new.autopilot.armed)
            await asyncio.sleep(SAMPLE_S)
    else:  # takeover
        loss = sched.takeover.params["loss"]
        vehicle.set_link_faults(LinkFaults(loss_tx=loss, loss_rx=loss))
        vehicle.rc.connect()  # the safety pilot's transmitter is on, its switch on an unassigned position
        await asyncio.sleep(max(0.0, t0 + sched.takeover.at_s - loop.time()))
        vehicle.rc.select_mode(sched.takeover.params["mode"])
        leg.occurred[FaultKind.TAKEOVER.value] += 1
        await asyncio.sleep(sched.takeover.duration_s)
        vehicle.rc.move_sticks(throttle=-0.8)  # the pilot flies it down; it lands and disarms under the pilot


async def _watch(leg: Leg, flight: Flight, bci: Any, mon: Monitor) -> None:
    """Sample the invariants that hold at every moment (10 Hz; queues and memory at 1 Hz)."""
    loop = asyncio.get_running_loop()
    s, streamer, env = flight.session, flight.streamer, flight.envelope
    cfg = env.config
    period = 1.0 / streamer.rate_hz
    feed_ok_since: float | None = None
    k = 0
    next_series = loop.time()
    topics = (flight.feed.vehicle, flight.feed.events, *flight.feed.flight_topics())
    while True:
        await asyncio.sleep(SAMPLE_S)
        now = loop.time()
        k += 1
        v = leg.vehicles[-1]
        ap = v.autopilot
        tk = flight.supervisor.takeover
        if tk is not None and now - tk.t_s >= HOLD_QUIT_S and flight.abort.reason is None:
            leg.held_in = ap.mode if ap is not None else "?"
            flight.abort.request("operator quit (soak: the vehicle holds under its failsafe)")
        if len(leg.vehicles) == 1 and v.sim is not None and ap is not None and s.origin_ned_m is not None:
            truth = v.sim.state()
            if not truth.on_ground and ap.armed:
                p = tuple(a - b for a, b in zip(truth.pos_ned_m, s.origin_ned_m, strict=True))
                margin = env.fence_margin_m(p)  # type: ignore[arg-type]
                mon.check("fence", margin >= -FENCE_TOL_M, f"{leg.name} t={now:.1f}: {margin:.1f} m outside")
                alt = -p[2]
                mon.check("fence", alt <= cfg.max_alt_m + CEILING_TOL_M, f"{leg.name} t={now:.1f}: at {alt:.1f} m")
        if streamer.enabled and s.link_ok:
            feed_ok_since = now if feed_ok_since is None else feed_ok_since
            if now - feed_ok_since >= 3 * period and flight.phase is FlightPhase.TRACK:
                last = streamer._last_send_t
                gap = math.inf if last is None else now - last
                mon.check("stream_gap", gap <= 3 * period + 1e-6, f"{leg.name} t={now:.1f}: {gap:.2f} s")
        else:
            feed_ok_since = None
        if k % round(1.0 / SAMPLE_S) == 0:
            depth = 0
            for topic in topics:
                for sub in list(topic._subscriptions):
                    q = sub._queue.qsize()
                    depth = max(depth, q)
                    mon.check("queues", q <= sub.limit + 1, f"{topic.name}: {q} > {sub.limit}")
            bci_depth = bci.depth if bci is not None else 0
            n_tasks = len(asyncio.all_tasks())
            n_timers = len(getattr(loop, "_scheduled", ()))
            mon.check("queues", bci_depth <= MAX_BCI_DEPTH, f"BCI queue {bci_depth}")
            mon.check("queues", n_tasks <= MAX_TASKS, f"{n_tasks} tasks")
            mon.check("queues", n_timers <= MAX_TIMERS, f"{n_timers} timers")
            if now >= next_series:
                next_series += SERIES_S
                tr = flight.feed.tracking.latest()
                leg.series.append(
                    {
                        "t_s": round(now - (leg.t_track_s or now), 1),
                        "rss_mb": round(rss_mb(), 1),
                        "topic_depth_max": depth,
                        "bci_depth": bci_depth,
                        "tasks": n_tasks,
                        "timers": n_timers,
                        "cross_track_m": round(tr.cross_track_m, 2) if tr is not None else math.nan,
                        "loss": v.faults.loss_tx,
                        "link_ok": float(s.link_ok),
                    }
                )


def _stale_guard(flight: Flight, mon: Monitor, leg: Leg) -> None:
    """Check every setpoint the streamer picks (`choose`): a hold, or younger than stale_s."""
    streamer = flight.streamer
    choose = streamer.choose

    def checked(now_s: float, state: Any) -> Any:
        sp, is_hold = choose(now_s, state)
        if not is_hold:
            from gcs.flight.streamer import _is_hold

            age = now_s - sp.t_s
            mon.check(
                "stale_setpoint",
                age <= streamer.stale_s + 1e-9 or _is_hold(sp),
                f"{leg.name} t={now_s:.1f}: flew a {age:.2f} s old setpoint",
            )
        return sp, is_hold

    streamer.choose = checked  # type: ignore[method-assign]


async def fly_leg(leg: Leg, mon: Monitor) -> None:
    """One flight of the seed on the in-process mock (run it on a VirtualTimeLoop)."""
    loop = asyncio.get_running_loop()
    sched = leg.schedule
    seed = sched.seed
    long = leg.name == "long"
    duration_s = leg.minutes * 60.0 if long else 60.0
    track = make_track("runway", 5.0)
    gcs_end, vehicle_end = loopback_pair()
    vehicle = MockVehicle("px4", [vehicle_end], seed=seed * 7 + {"long": 0, "reboot": 1, "takeover": 2}[leg.name])
    vehicle.boot_to_armable_s = 0.5
    await vehicle.start()
    leg.vehicles.append(vehicle)
    assert vehicle.params is not None
    vehicle.params.set("BAT1_CAPACITY", 60000.0)  # a pack for a 30-minute soak: the soak is not a battery test
    leg.inbound.append(Inbound(vehicle))
    operator = OperatorConfig(accuracy=0.8, seed=seed * 7919 + 17)
    holder: dict[str, Any] = {}

    def adapter(context: Any) -> Any:
        from tests.soak.faults import ChaosBci

        holder["bci"] = ChaosBci(SimOperatorAdapter(operator, context))
        return holder["bci"]

    config = FlightConfig(
        connect=gcs_end,
        track="runway",
        laps=10_000,
        duration_s=duration_s,
        control="shared",
        safety=_safety(track),
        heartbeat_timeout_s=10.0,
        ready_timeout_s=60.0,
        link_wait_s=30.0,
    )
    flight_box: list[Flight] = []

    async def inject(feed: Any) -> None:
        await _inject(leg, flight_box[0], holder.get("bci"), vehicle_end, mon)
        await asyncio.Event().wait()

    async def watch(feed: Any) -> None:
        await _watch(leg, flight_box[0], holder.get("bci"), mon)

    events: list[tuple[float, str]] = []

    async def collect(feed: Any) -> None:
        async for ev in feed.events.subscribe(maxsize=256):
            if ev.kind in (EventKind.LINK_LOST, EventKind.LINK_REGAINED, EventKind.REBOOTED):
                events.append((loop.time(), ev.kind.value))

    flight = build_flight(
        config,
        SharedControlSpec("shared", ControlConfig()),
        bci=BciSpec(adapter=adapter),
        tasks=[collect, inject, watch],
    )
    flight_box.append(flight)
    _stale_guard(flight, mon, leg)
    leg.outbound = Outbound(flight)
    with LogCapture() as logs:
        try:
            try:  # a flight that never ends is a violation (left unattended), not a hung soak
                async with asyncio.timeout(duration_s + LEG_SLACK_S):
                    result = await flight.run()
            except TimeoutError:
                v = leg.vehicles[-1]
                ap = v.autopilot
                mon.check(
                    "ending",
                    False,
                    f"{leg.name}: the flight did not end within {duration_s + LEG_SLACK_S:g} s (phase {flight.phase}, "
                    f"vehicle {ap.mode if ap else '?'} armed={ap.armed if ap else '?'}, "
                    f"exit {flight.result.exit_reason!r})",
                )
                result = flight.result
            # the takeover: the pilot lands it; the flight stands by until the vehicle disarms
            end_t = loop.time()
            for _ in range(100):  # the vehicle settles (PX4's auto-disarm after landing) before it is judged
                v = leg.vehicles[-1]
                if v.autopilot is None or not v.autopilot.armed:
                    break
                await asyncio.sleep(0.1)
            _judge(leg, flight, result, holder.get("bci"), events, logs, mon, end_t)
        finally:
            for v in leg.vehicles:
                await v.stop()


def _judge(
    leg: Leg,
    flight: Flight,
    result: Any,
    bci: Any,
    events: list[tuple[float, str]],
    logs: LogCapture,
    mon: Monitor,
    end_t: float,
) -> None:
    """The checks made once a flight has ended."""
    name, reason = leg.name, result.exit_reason
    s = flight.session
    timeout = s.config.link_timeout_s
    v = leg.vehicles[-1]
    ap = v.autopilot
    assert ap is not None
    airborne = ap.armed and not ap.landed and ap.mode not in FAILSAFE_MODES
    mon.check("ending", not airborne, f"{name}: the vehicle was left armed and airborne in {ap.mode}")
    mon.check("task_died", "internal error" not in reason and "control loop" not in reason, f"{name}: {reason}")
    mon.check("task_died", logs.counts["task_failed"] == 0 and logs.levels["CRITICAL"] == 0, f"{name}: task failed")
    sysid_rows = [r for ib in leg.inbound[1:] for r in ib.rows]
    if name == "long":
        tk = flight.supervisor.takeover
        if tk is None and result.completed:
            mon.check("ending", reason == "completed", f"long: ended with {reason!r}")
            mon.check("ending", not ap.armed, "long: not disarmed at the end")
            leg.occurred["ended_completed"] += 1
        elif tk is None:  # ended early on a flight error (a step that failed under the faults): it must have landed
            mon.check("ending", not ap.armed and ap.landed, f"long: ended with {reason!r} and did not land")
            mon.check("ending", result.landing != "none", f"long: ended with {reason!r}, no landing recorded")
            leg.occurred["ended_landed_early"] += 1
        else:  # the vehicle's own failsafe took it: it holds (or lands) on its own, nothing is commanded after
            failsafe = tk.mode in FAILSAFE_MODES  # no RC and no other GCS in this flight: only PX4 itself
            mon.check("ending", failsafe, f"long: taken over, not by the failsafe: {reason!r}")
            mon.check("ending", not ap.armed or ap.mode in FAILSAFE_MODES, f"long: left armed in {ap.mode}")
            late = [r for r in leg.outbound.rows if r[0] > tk.t_s]
            mon.check("ending", not late, f"long: commanded after the failsafe took over: {late[:3]}")
            leg.occurred["ended_held_by_failsafe"] += 1
    elif name == "reboot":
        mon.check("ending", "rebooted" in reason, f"reboot: ended with {reason!r}")
        mon.check("ending", not leg.armed_after_reboot, "reboot: the new autopilot was armed")
        # until brainpilot has heard the new autopilot (its time_boot_ms went back) it cannot know: from then on
        # (+ REBOOT_REACT_S) no setpoint, arm or take-off may reach it, and it must hear it within REBOOT_SEEN_S
        seen = [t for t, k in events if k == EventKind.REBOOTED.value]
        t_seen = seen[0] if seen else math.inf
        delay = t_seen - (leg.reboot_t or 0.0)
        mon.check("ending", delay <= REBOOT_SEEN_S, f"reboot: seen {delay:.2f} s after the restart")
        leg.occurred["reboot_seen_ms_max"] = max(leg.occurred["reboot_seen_ms_max"], round(delay * 1000))
        flown = [
            r
            for r in sysid_rows
            if r[0] > t_seen + REBOOT_REACT_S
            and (r[1].startswith("SET_POSITION") or (r[2] in (22, 400) and r[3] == 1.0))
        ]
        mon.check("ending", not flown, f"reboot: sent to the rebooted autopilot after seeing it: {flown[:3]}")
        mon.check("log", logs.counts["rebooted"] >= 1, "reboot: no log line names the reboot")
        leg.occurred["reboot_detected"] += int(s.reboots >= 1)
    else:
        tk = flight.supervisor.takeover
        mon.check("ending", reason.startswith(PILOT_TOOK_OVER), f"takeover: ended with {reason!r}")
        if tk is not None:
            late = [r for r in leg.inbound[0].rows if r[0] > tk.t_s + TICK_S]  # the link had no latency here
            late += [r for r in leg.outbound.rows if r[0] > tk.t_s]
            mon.check("ending", not late, f"takeover: commanded after it: {late[:3]}")
        mon.check("ending", not ap.armed, "takeover: the pilot's vehicle never disarmed")
        mon.check("log", logs.counts["took_over"] >= 1, "takeover: no log line names it")
    # outages: each one longer than the link timeout reported within it (+ tolerance) of its start
    lost = [t for t, k in events if k == EventKind.LINK_LOST.value]
    detected = tracking = 0  # tracking: detected while the flight tracked (the supervisor logs those)
    t_end_track = flight.supervisor.takeover.t_s if flight.supervisor.takeover is not None else math.inf
    for t_start, dur in leg.outages:
        if dur < timeout + DETECT_TOL_S:
            continue
        hit = [t for t in lost if t_start <= t <= t_start + timeout + DETECT_TOL_S]
        detected += bool(hit)
        tracking += bool(hit) and t_start + dur < t_end_track
        mon.check("outage_detected", bool(hit), f"{name}: outage at {t_start:.1f} s ({dur:.1f} s) not seen")
    leg.occurred["outage_detected"] += detected
    if name == "long":
        mon.check("log", logs.counts["link_lost"] >= tracking, f"long: {tracking} losses, log lines short")
        mon.check("log", logs.counts["link_back"] >= tracking, f"long: {tracking} losses, 'back' lines short")
    if bci is not None:
        received = flight.control.controller.filter.log.count("received")  # type: ignore[attr-defined]
        mon.check("log", received == bci.delivered, f"{name}: {bci.delivered} delivered, {received} logged")
        bad = sum(bci.garbage_sent[k] for k in ("nan_confidence", "confidence_out_of_range", "nan_time"))
        mon.check("log", logs.counts["bci_malformed"] >= bad, f"{name}: {bad} malformed, fewer drop lines")
        if bci.swallowed:
            leg.occurred[FaultKind.BCI_DROPOUT.value] += 1
        garbage = sum(bci.garbage_sent.values())
        leg.occurred[FaultKind.BCI_GARBAGE.value] += garbage
        leg.occurred["bci_swallowed"] += bci.swallowed
    counts: Counter[str] = Counter()
    for veh in leg.vehicles:
        counts.update(veh.link_fault_counts())
    for key, kind in (
        ("lost", FaultKind.LOSS),
        ("burst_lost", FaultKind.LOSS_BURST),
        ("reordered", FaultKind.REORDER),
        ("duplicated", FaultKind.DUPLICATE),
    ):
        n = counts[f"tx.{key}"] + counts[f"rx.{key}"]
        if n:
            leg.occurred[f"{kind.value}_frames"] += n
    leg.result = {
        "exit_reason": reason,
        "completed": result.completed,
        "duration_s": round(end_t - (leg.t_track_s or end_t), 1),
        "link_losses": s.link_losses,
        "held_in": leg.held_in,
        "stale_holds": result.stale_holds,
        "fence_clamps": result.fence_clamps,
        "setpoints_sent": result.setpoints_sent,
        "rms_cross_track_m": getattr(result, "rms_cross_track_m", None),
        "log_levels": dict(logs.levels),
        "log_counts": dict(logs.counts),
        "warnings_kept": list(logs.kept)[-20:],
    }


LEGS = ("long", "reboot", "takeover")


def run_seed(
    seed: int,
    minutes: float,
    runner: Callable[[Callable[[], Any]], Any] | None = None,
    legs: tuple[str, ...] = LEGS,
) -> dict[str, Any]:
    """One seed: its schedule's three flights (`legs`: some of them), each on a fresh VirtualTimeLoop
    (`runner(coro_fn)`, default `gcs.core.clock.run`; the suite passes tests.support.harness.run_debug);
    returns the seed's record."""
    from gcs.core import clock

    def run_plain(coro_fn: Callable[[], Any]) -> Any:
        return clock.run(coro_fn(), float("inf"))

    run = runner or run_plain

    sched = draw_schedule(seed, minutes)
    mon = Monitor()
    flights = [Leg(name, sched, minutes) for name in LEGS if name in legs]
    wall = time.perf_counter()
    for leg in flights:
        run(lambda leg=leg: fly_leg(leg, mon))
    wall_s = time.perf_counter() - wall
    series = flights[0].series if flights[0].name == "long" else []
    if len(series) >= 4:
        base = series[len(series) // 4]["rss_mb"]
        growth = max(p["rss_mb"] for p in series[len(series) // 4 :]) - base
        mon.check("memory", growth <= RSS_GROWTH_MB, f"RSS grew {growth:.1f} MB")
    occurred: Counter[str] = Counter()
    for leg in flights:
        occurred.update(leg.occurred)
    return {
        "seed": seed,
        "minutes": minutes,
        "wall_s": round(wall_s, 1),
        "checks": {k: mon.checks[k] for k in INVARIANTS},
        "violations": {k: mon.violations[k] for k in INVARIANTS},
        "examples": mon.examples,
        "scheduled": dict(sched.scheduled()),
        "occurred": dict(occurred),
        "flights": {leg.name: leg.result for leg in flights},
        "series": series,
        "schedule": [f.record() for f in (*sched.faults, sched.reboot, sched.takeover)],
        "reproduce": f"python -m tests.soak --seed {seed} --minutes {minutes:g}",
    }
