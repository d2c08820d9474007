"""Lab Streaming Layer input: decoded commands from OpenViBE, BCI2000, Timeflux, MNE-LSL or any pylsl outlet.

Spec: `lsl:name=NAME[,type=T][,source_id=ID][,timeout=S][,classes=a+b+c][,map=CODE:LABEL+...][,silence=S][,nowait]
[,pull=thread|loop]` (`timeout`: how long to wait for the stream when opening, default 5 s; `silence`: log a
quiet stream after S s; both wall-clock seconds, as LSL's clock is; `nowait`: open at once and pick the stream
up when it appears; `pull`: who pulls the samples, below).

Owns: the spec, the adapter's lifecycle and its loop side. One dedicated thread at the edge runs
`bci_adapters.lsl_inlet.InletReader`: it resolves the stream (always with a timeout, so it never blocks
forever), opens it and refreshes its time correction. With `pull=thread` (the default) it also pulls samples
with short timeouts and hands each one to the event loop through `loop.call_soon_threadsafe`; with
`pull=loop` it hands the open inlet to the loop instead, which pulls it without blocking
(`lsl_inlet.LoopPull`: `pull_chunk(timeout=0.0)` whenever liblsl has samples, checked on every wake-up of the
loop and at least every LOOP_POLL_S, `gcs.core.clock.add_poller`). Everything else runs on the loop, here:
decoding (`bci_adapters.lsl_decode`), label → intent, clock mapping, the queue, counting and logging stream
events. docs/performance.md §1 measures the two side by side. Direct delivery (`deliver_to(receiver)`, what
`gcs.flight.pipeline.BciPump` uses): each command is handed to the receiver in the loop callback that decoded
it, instead of the queue and `commands()`'s task wake-up (one loop pass fewer between a sample and its setpoint).
Must not: call blocking pylsl functions on the loop, or import pylsl before the adapter is used (it works
without the `lsl` extra until then).

Accepted streams:
- string markers (1 channel): `label`, `label:confidence`, an integer code, or a JSON object
  `{"label": ..., "confidence": ..., "probabilities": {...}}`;
- integer markers (1 channel): codes mapped by a table (`labels.DEFAULT_MARKER_CODES` or `map=`);
- float class probabilities (one channel per class): class names from the stream's
  `desc/channels/channel/label` or `classes=`; label = argmax, confidence = max p.

Timing: an LSL stamp is in the outlet's clock; `inlet.time_correction()` maps it onto this machine's LSL
clock; the sample's age there is mapped onto the session clock (`t_s = loop.time() - age * speedup`).
The raw stamp and the correction are kept in `BciCommand.raw_timestamp` / `clock_offset_s`.
Stream loss (inlet lost) is detected, logged and counted; the thread resolves again and input resumes when
the outlet returns. The source first opened is pinned (its `source_id` and host): another outlet matching the
spec later (a spoof, a second decoder) is never read, and is reported and counted (`refused_streams`, the
"refused" stream event), also while the pinned one is gone — its samples are no commands, the assistant flies.
Malformed samples and unknown labels are dropped and counted in the `CommandLog`.
Use on a real-time (or scaled) loop: LSL's clock is wall time.

liblsl's own log: see `lsl_inlet.quiet_liblsl` (its INFO lines are kept off stderr unless the user configures LSL).
"""

from __future__ import annotations

import asyncio
import logging
import math
import threading
from collections.abc import AsyncIterator, Callable
from dataclasses import dataclass
from typing import Any, Self

from gcs.core.clock import add_poller, speedup_of
from gcs.core.errors import FlightError, UserError
from gcs.core.extras import require
from gcs.core.types import BciCommand, Intent

from . import labels
from .base import AdapterContext, drain, parse_kv, put_dropping_oldest
from .hygiene import CommandLog
from .lsl_decode import PROB_SUM_TOLERANCE, SampleDecoder
from .lsl_inlet import (
    CORRECTION_REFRESH_S,
    LIBLSL_CONFIG_FILES,
    LIBLSL_QUIET_CONFIG,
    PULL_TIMEOUT_S,
    RESOLVE_CHUNK_S,
    InletReader,
    LoopPull,
    list_streams,
    quiet_liblsl,
    user_lsl_config,
)

__all__ = [
    "CLOCK_SANITY_S",
    "CORRECTION_REFRESH_S",
    "LIBLSL_CONFIG_FILES",
    "LIBLSL_QUIET_CONFIG",
    "LOOP_POLL_S",
    "PROB_SUM_TOLERANCE",
    "PULL_MODES",
    "PULL_TIMEOUT_S",
    "QUEUE_MAX",
    "RESOLVE_CHUNK_S",
    "STREAM",
    "LslAdapter",
    "SampleDecoder",
    "StreamEvent",
    "quiet_liblsl",
    "user_lsl_config",
]

log = logging.getLogger(__name__)

QUEUE_MAX = 1000
CLOCK_SANITY_S = 30.0  # a first sample further than this from local_clock() is on another clock
STREAM = "stream"  # CommandLog action for stream events (connected, lost, silent, resumed)
PULL_MODES = ("thread", "loop")
LOOP_POLL_S = 0.001  # pull=loop: the loop waits at most this long (epoll's resolution) before it looks again


def _positive(text: str) -> float:
    x = float(text)
    if not (math.isfinite(x) and x > 0):
        raise ValueError("expected a number > 0")
    return x


def _pull_mode(text: str) -> str:
    if text not in PULL_MODES:
        raise ValueError(f"expected {' or '.join(PULL_MODES)}")
    return text


def _xpath_value(text: str) -> str:
    if "'" in text or not text:
        raise ValueError("must be non-empty and contain no single quote")
    return text


@dataclass(frozen=True, slots=True)
class StreamEvent:
    t_s: float  # session clock
    kind: str  # connected | lost | silent | resumed | error
    detail: str


class LslAdapter:
    """Commands from one LSL stream, resolved by name/type/source_id (see module docstring)."""

    name = "lsl"

    def __init__(
        self,
        *,
        stream_name: str | None = None,
        stream_type: str | None = None,
        source_id: str | None = None,
        timeout_s: float = 5.0,
        classes: tuple[str, ...] | None = None,
        code_map: dict[int, Intent] | None = None,
        silence_s: float = 2.0,
        wait: bool = True,
        log: CommandLog | None = None,
        pull: str = "thread",
    ) -> None:
        if not (stream_name or stream_type or source_id):
            raise UserError("--bci lsl: give at least one of name=, type=, source_id=")
        if pull not in PULL_MODES:
            raise UserError(f"--bci lsl: pull must be one of {'|'.join(PULL_MODES)}, got {pull!r}")
        self.pull = pull
        self._puller: LoopPull | None = None
        self.stream_name, self.stream_type, self.source_id = stream_name, stream_type, source_id
        self.timeout_s = timeout_s
        self.classes = classes
        self.code_map = code_map
        self.silence_s = silence_s
        self.wait = wait
        self.log = log if log is not None else CommandLog()
        self.events: list[StreamEvent] = []
        self.connected = False
        self.connections = 0
        self.losses = 0
        self.refused_streams = 0  # other outlets matching the spec after the pin: never read (lsl_inlet)
        self.malformed = 0
        self.unknown = 0
        self.overflow = 0
        self._loop: asyncio.AbstractEventLoop | None = None
        self._queue: asyncio.Queue[BciCommand | None] | None = None
        self._thread: threading.Thread | None = None
        self._stop = threading.Event()
        self._clock_checked = False
        self._by_arrival = False
        self._first: asyncio.Future[None] | None = None
        self._receiver: Callable[[BciCommand], None] | None = None  # direct delivery (deliver_to)
        self._decoder: SampleDecoder | None = None
        self._decoder_gen = 0
        self._reader = InletReader(
            on_event=self._on_event,
            on_connected=self._on_connected,
            on_lost=self._on_lost,
            on_sample=self._on_sample,
            on_inlet=self._on_inlet if pull == "loop" else None,
        )

    @classmethod
    def from_spec(cls, args: str, context: AdapterContext | None = None) -> Self:
        opts = parse_kv(
            args,
            "lsl",
            {
                "name": _xpath_value,
                "type": _xpath_value,
                "source_id": _xpath_value,
                "timeout": _positive,
                "classes": labels.parse_class_list,
                "map": labels.parse_code_map,
                "silence": _positive,
                "pull": _pull_mode,
            },
            flags=frozenset({"nowait"}),
        )
        require("pylsl", "--bci lsl")  # before anything imports pylsl (one line naming the `lsl` extra)
        try:
            quiet_liblsl()
        except (ImportError, RuntimeError) as exc:  # pylsl there, liblsl not: RuntimeError ("... not found")
            first = str(exc).strip().splitlines()[0] if str(exc).strip() else type(exc).__name__
            raise UserError(f"--bci lsl: pylsl does not load ({first}); see docs/adapters.md (liblsl)") from None
        context = context or AdapterContext()
        return cls(
            stream_name=opts.get("name"),
            stream_type=opts.get("type"),
            source_id=opts.get("source_id"),
            timeout_s=opts.get("timeout", 5.0),
            classes=opts.get("classes"),
            code_map=opts.get("map"),
            silence_s=opts.get("silence", 2.0),
            wait=not opts.get("nowait", False),
            log=context.extra.get("command_log"),
            pull=opts.get("pull", "thread"),
        )

    def predicate(self) -> str:
        parts = [
            f"{k}='{v}'"
            for k, v in (("name", self.stream_name), ("type", self.stream_type), ("source_id", self.source_id))
            if v
        ]
        return " and ".join(parts)

    # -- lifecycle -----------------------------------------------------------------------------------
    async def __aenter__(self) -> Self:
        self._loop = asyncio.get_running_loop()
        self._queue = asyncio.Queue(maxsize=QUEUE_MAX)
        self._first = self._loop.create_future()
        self._stop.clear()
        quiet_liblsl()  # before the thread's first resolve (an adapter built without from_spec)
        self._thread = threading.Thread(
            target=self._reader.run,
            args=(self._loop, self._stop, self.predicate()),
            kwargs={"classes": self.classes, "code_map": self.code_map, "silence_s": self.silence_s},
            name=f"lsl-{self.predicate()}",
            daemon=True,
        )
        self._thread.start()
        if self.wait:
            try:
                # timeout is wall time (LSL's clock); on a scaled loop that is more loop seconds
                async with asyncio.timeout(self.timeout_s * min(speedup_of(), 1e6)):
                    await asyncio.shield(self._first)
            except TimeoutError:
                await self._shutdown()
                ambiguous = [e.detail for e in self.events if e.kind == "error" and "streams match" in e.detail]
                if ambiguous:
                    raise FlightError(f"lsl: {ambiguous[-1]}") from None
                raise FlightError(
                    f"lsl: no LSL stream matching {self.predicate()} within {self.timeout_s:g} s; "
                    + await self._visible()
                ) from None
        return self

    async def __aexit__(self, *exc: object) -> None:
        await self._shutdown()

    async def _visible(self) -> str:
        """What LSL can see instead, with the spec that would pick each (for the "no stream matching" error)."""
        assert self._loop is not None
        try:
            streams = await self._loop.run_in_executor(None, list_streams, 1.0)
        except Exception as exc:  # noqa: BLE001 - the listing is a hint; the error stands without it
            return f"could not list the visible streams ({exc})"
        if not streams:
            return (
                "no LSL stream is visible at all (is the decoder's outlet running? across machines see "
                "KnownPeers in docs/adapters.md)"
            )
        shown = "; ".join(f"{s.describe()} (--bci {s.spec()})" for s in streams[:8])
        more = f"; and {len(streams) - 8} more (brainpilot lsl list)" if len(streams) > 8 else ""
        return f"visible: {shown}{more}"

    async def _shutdown(self) -> None:
        self._stop.set()
        self._receiver = None  # what the thread still posts goes to the queue, after the end
        if self._puller is not None:
            self._puller.stop()  # the loop lets go of the inlet; the thread closes it
            self._puller = None
        thread, self._thread = self._thread, None
        if thread is not None:
            await asyncio.get_running_loop().run_in_executor(None, thread.join, 3.0)
        if self._queue is not None:
            try:
                self._queue.put_nowait(None)
            except asyncio.QueueFull:
                self._queue.get_nowait()
                self._queue.put_nowait(None)

    async def commands(self) -> AsyncIterator[BciCommand]:
        assert self._queue is not None, "use 'async with adapter' first"
        async for cmd in drain(self._queue):
            yield cmd

    def deliver_to(self, receiver: Callable[[BciCommand], None] | None) -> None:
        """Hand each command to `receiver` on the loop, in the callback that decoded it, instead of queueing it
        for `commands()` (which then only ends when the source does). What the queue holds now is handed over
        first, in order. None: back to the queue. Call on the loop."""
        if receiver is not None and self._queue is not None:
            pending: list[BciCommand] = []
            while not self._queue.empty():
                cmd = self._queue.get_nowait()
                if cmd is None:  # the source ended: commands() must still see it
                    self._queue.put_nowait(None)
                    break
                pending.append(cmd)
            for cmd in pending:
                receiver(cmd)
        self._receiver = receiver

    # -- loop side -----------------------------------------------------------------------------------
    def _now(self) -> float:
        assert self._loop is not None
        return self._loop.time()

    def _on_event(self, kind: str, detail: str) -> None:
        ev = StreamEvent(self._now(), kind, detail)
        self.events.append(ev)
        self.log.record(ev.t_s, STREAM, kind, source=self.name, detail=detail)
        if kind == "refused":
            self.refused_streams += 1
        warn = kind in ("lost", "silent", "error", "clock", "refused")
        (log.warning if warn else log.info)("lsl stream %s: %s", kind, detail)

    def _on_connected(self, decoder: SampleDecoder, desc: str) -> None:
        self._decoder = decoder
        self._clock_checked = False
        self._by_arrival = False
        self.connected = True
        self.connections += 1
        self._on_event("connected", desc)
        if self._first is not None and not self._first.done():
            self._first.set_result(None)

    def _on_inlet(self, inlet: Any, released: threading.Event) -> None:
        """pull=loop: the reader's thread opened `inlet`; pull it here, on the loop, until it is lost."""
        assert self._loop is not None
        if self._stop.is_set():
            released.set()
            return
        puller = LoopPull(
            inlet,
            released,
            self._loop,
            self._reader,
            on_sample=self._on_sample,
            on_event=self._on_event,
            on_lost=self._on_lost,
            silence_s=self.silence_s,
        )
        puller.remove_poller = add_poller(puller.poll, LOOP_POLL_S, self._loop)
        self._puller = puller

    def _on_lost(self, detail: str) -> None:
        if self.connected:
            self.losses += 1
        self.connected = False
        self._on_event("lost", detail)

    def _on_sample(self, sample: list[Any], stamp: float, correction: float) -> None:
        import pylsl

        assert self._loop is not None and self._queue is not None
        now = self._loop.time()
        # LSL-clock age of the sample (corrected into this machine's LSL clock), mapped onto the session clock.
        age_s = pylsl.local_clock() - (stamp + correction)
        if not self._clock_checked:
            self._clock_checked = True
            if abs(age_s) > CLOCK_SANITY_S:
                # not LSL's clock (Timeflux pushes epoch nanoseconds, OpenViBE with LSL_UseOVTimestamps pushes
                # scenario seconds): judging age by it would make every command fresh or every one stale
                self._by_arrival = True
                self._on_event(
                    "clock",
                    f"outlet stamps are {age_s:+.1f} s off LSL's clock: not local_clock(); "
                    f"timing this connection's commands by arrival instead",
                )
        age_s = 0.0 if self._by_arrival else max(0.0, age_s)
        t_s = now - age_s * min(speedup_of(self._loop), 1e6)
        decoder = self._decoder
        try:
            if decoder is None:
                raise ValueError("no decoder")
            label, confidence, probs = decoder(sample)
        except (ValueError, TypeError) as exc:
            self.malformed += 1
            self.log.drop_sample(now, "malformed", source=self.name, label=str(sample)[:40], detail=str(exc))
            return
        intent = labels.map_label(label)
        if intent is None:
            self.unknown += 1
            self.log.drop_sample(now, "unknown_label", source=self.name, label=label, confidence=confidence)
            return
        cmd = BciCommand(
            t_s=t_s,
            intent=intent,
            confidence=confidence,
            source=self.name,
            label=label,
            probabilities=probs,
            raw_timestamp=stamp,
            clock_offset_s=correction,
        )
        receiver = self._receiver
        if receiver is not None:
            receiver(cmd)
            return
        if put_dropping_oldest(self._queue, cmd, self.log, now):
            self.overflow += 1
