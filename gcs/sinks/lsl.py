"""brainpilot's side of a BCI experiment as two LSL outlets (`brainpilot fly --lsl-out [NAME]`), so LabRecorder
records what the drone did in the same XDF as the EEG and the decoder, on LSL's clock.

- `NAME-events` (type `Markers`, string, irregular): one JSON object per event — `{"event": "phase", "phase":
  "track"}`, every authority hand-over the summary counts as a switch (`{"event": "authority", "holder":
  "brain", "alpha": 1.0, "score": 0.42, "reason": ...}`), every BCI command's fate from the hygiene log
  (`{"event": "bci", "action": "accepted" | "gated" | "dropped" | ..., "reason": ..., "label": ...}`), and the
  session's events (link lost / regained, mode, armed, STATUSTEXT, reboot); a takeover shows as the `pilot`
  phase and the mode event. Each carries `t_s`, the flight's session time.
- `NAME-state` (type `brainpilot.state`, double64, nominal rate = the control rate): one sample per regular
  control step — position, velocity, the reference (flight frame NED, m and m/s), cross-track, along-track and
  altitude errors (m), the brain's authority α, the assistant's PID gains per axis, and the session time —
  with channel labels, units and types in the stream's `desc/channels` (STATE_CHANNELS).

Both carry `source_id` `brainpilot-NAME-events` / `-state`. Time stamps are LSL's clock (`pylsl.local_clock`)
at the moment the data was measured: the sample's session time mapped through the loop's speedup, so a state
sample lines up with the LOCAL_POSITION_NED it came from (and with the flight's tlog) to well under 5 ms.
Pushing a sample is non-blocking (liblsl queues it); outlets are created when the flight starts.
Must not: stall or fail the flight: a feed that errs is logged once and stops.
"""

from __future__ import annotations

import asyncio
import contextlib
import json
import logging
import math
from collections.abc import Callable, Coroutine
from typing import Any

from gcs.core.clock import speedup_of
from gcs.core.errors import UserError
from gcs.core.extras import require
from gcs.flight.topics import FlightFeed, FlightPhase

log = logging.getLogger(__name__)

DEFAULT_NAME = "brainpilot"
QUEUE = 4096  # events a slow feed may have pending (every one is sent)

# (label, unit, type) per channel of the state stream, in order
STATE_CHANNELS: tuple[tuple[str, str, str], ...] = (
    ("pos_north", "m", "position"),
    ("pos_east", "m", "position"),
    ("pos_down", "m", "position"),
    ("vel_north", "m/s", "velocity"),
    ("vel_east", "m/s", "velocity"),
    ("vel_down", "m/s", "velocity"),
    ("ref_north", "m", "reference"),
    ("ref_east", "m", "reference"),
    ("ref_down", "m", "reference"),
    ("cross_track", "m", "error"),
    ("along_track", "m", "error"),
    ("altitude_error", "m", "error"),
    ("alpha", "1", "authority"),
    ("kp_north", "1/s", "gain"),
    ("kp_east", "1/s", "gain"),
    ("kp_down", "1/s", "gain"),
    ("ki_north", "1/s2", "gain"),
    ("ki_east", "1/s2", "gain"),
    ("ki_down", "1/s2", "gain"),
    ("kd_north", "1", "gain"),
    ("kd_east", "1", "gain"),
    ("kd_down", "1", "gain"),
    ("session_time", "s", "time"),
)


def require_pylsl(flag: str = "--lsl-out") -> None:
    require("pylsl", flag)


def _outlets(name: str, state_hz: float) -> tuple[Any, Any]:
    import pylsl

    from bci_adapters.lsl_inlet import quiet_liblsl

    quiet_liblsl()
    events = pylsl.StreamInfo(f"{name}-events", "Markers", 1, 0, "string", f"brainpilot-{name}-events")
    events.desc().append_child_value("manufacturer", "brainpilot")
    ch = events.desc().append_child("channels").append_child("channel")
    ch.append_child_value("label", "event")
    ch.append_child_value("type", "Markers")
    state = pylsl.StreamInfo(
        f"{name}-state", "brainpilot.state", len(STATE_CHANNELS), state_hz, "double64", f"brainpilot-{name}-state"
    )
    state.desc().append_child_value("manufacturer", "brainpilot")
    state.desc().append_child_value("frame", "flight frame NED, origin at the take-off point")
    chans = state.desc().append_child("channels")
    for label, unit, kind in STATE_CHANNELS:
        c = chans.append_child("channel")
        c.append_child_value("label", label)
        c.append_child_value("unit", unit)
        c.append_child_value("type", kind)
    return pylsl.StreamOutlet(events), pylsl.StreamOutlet(state)


def _nan3(v: Any) -> tuple[float, float, float]:
    return (math.nan, math.nan, math.nan) if v is None else (float(v[0]), float(v[1]), float(v[2]))


def flight_task(name: str = DEFAULT_NAME, state_hz: float = 20.0) -> Callable[[FlightFeed], Coroutine[Any, Any, None]]:
    """The `--lsl-out NAME` observer task for `build_flight(..., tasks=[...])` (pylsl checked now)."""
    require_pylsl()
    if not name or any(c in name for c in "'\"\n"):
        raise UserError(f"--lsl-out {name!r}: expected a plain stream name")

    async def lsl_outlets(feed: FlightFeed) -> None:
        import pylsl

        loop = asyncio.get_running_loop()
        speedup = speedup_of(loop)
        scale = speedup if math.isfinite(speedup) and speedup > 0 else 1.0
        events_out, state_out = _outlets(name, state_hz)
        counts = {"events": 0, "state": 0}

        def lsl_time(t_s: float) -> float:
            """LSL's clock when the session clock read `t_s` (now, minus the wall time since then)."""
            return pylsl.local_clock() - max(0.0, loop.time() - t_s) / scale

        def marker(t_s: float, event: str, **data: Any) -> None:
            text = json.dumps({"event": event, "t_s": round(t_s, 6), **data}, default=str)
            events_out.push_sample([text], lsl_time(t_s))
            counts["events"] += 1

        def guarded(what: str, fn: Callable[[], Coroutine[Any, Any, None]]) -> Coroutine[Any, Any, None]:
            async def run() -> None:
                try:
                    await fn()
                except asyncio.CancelledError:
                    raise
                except Exception as exc:  # noqa: BLE001 - a sink never takes the flight down
                    log.error("lsl outlets: %s feed stopped: %r", what, exc)

            return run()

        async def phases() -> None:
            def on(phase: FlightPhase) -> None:
                marker(loop.time(), "phase", phase=str(phase))

            await feed.phase.subscribe(maxsize=64, replay_latest=True).forward(on)

        async def authority() -> None:
            async for a in feed.authority.subscribe(maxsize=QUEUE):
                if a.extra.get("switched"):
                    marker(
                        a.t_s,
                        "authority",
                        holder=str(a.holder),
                        alpha=a.alpha,
                        score=a.score,
                        reason=a.reason,
                        switches=a.extra.get("switches"),
                    )

        async def bci() -> None:
            def on(e: Any) -> None:
                conf = None if not math.isfinite(e.confidence) else e.confidence
                marker(e.t_s, "bci", action=e.action, reason=e.reason, label=e.label, intent=e.intent, confidence=conf)

            await feed.bci.subscribe(maxsize=QUEUE).forward(on)

        async def events() -> None:
            async for ev in feed.events.subscribe(maxsize=256):
                marker(ev.t_s, str(ev.kind), text=ev.text, **{k: v for k, v in ev.data.items() if k != "event"})

        async def state() -> None:
            async for err in feed.tracking.subscribe(maxsize=QUEUE):
                st, ref, step = feed.vehicle.latest(), feed.reference.latest(), feed.control.latest()
                gains = step.gains if step is not None else None
                alpha = step.authority.alpha if step is not None and step.authority is not None else math.nan
                t_meas = st.t_s if st is not None else err.t_s
                row = [
                    *_nan3(st.pos_ned_m if st is not None else None),
                    *_nan3(st.vel_ned_m_s if st is not None else None),
                    *_nan3(ref.pos_ned_m if ref is not None else None),
                    err.cross_track_m,
                    err.along_track_m,
                    err.altitude_error_m,
                    alpha,
                    *_nan3(gains.kp if gains is not None else None),
                    *_nan3(gains.ki if gains is not None else None),
                    *_nan3(gains.kd if gains is not None else None),
                    t_meas,
                ]
                state_out.push_sample(row, lsl_time(t_meas))
                counts["state"] += 1

        try:
            async with asyncio.TaskGroup() as tg:
                for what, fn in (
                    ("phase", phases),
                    ("authority", authority),
                    ("bci", bci),
                    ("events", events),
                    ("state", state),
                ):
                    tg.create_task(guarded(what, fn), name=f"lsl-{what}")
        finally:
            with contextlib.suppress(Exception):
                marker(loop.time(), "end", events=counts["events"], states=counts["state"])
            log.info("lsl outlets %s: %d events, %d state samples", name, counts["events"], counts["state"])

    lsl_outlets.__name__ = "lsl_outlets"
    return lsl_outlets
