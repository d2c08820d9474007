"""Lab Streaming Layer input: decoded commands from OpenViBE, BCI2000, Timeflux, MNE-LSL or any pylsl outlet.

Spec: `lsl:name=NAME[,type=T][,source_id=ID][,timeout=S][,classes=a+b+c][,map=CODE:LABEL+...][,silence=S][,nowait]`
(`timeout`: how long to wait for the stream when opening, default 5 s; `silence`: log a quiet stream after S s;
both wall-clock seconds, as LSL's clock is; `nowait`: open at once and pick the stream up when it appears).

Owns one dedicated thread at the edge: it resolves the stream (always with a timeout, so it never blocks
forever), pulls samples with short timeouts and hands each one to the event loop through
`loop.call_soon_threadsafe`. Everything else (decoding, clock mapping, counting) runs on the loop.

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
the outlet returns. Malformed samples and unknown labels are dropped and counted in the `CommandLog`.
Use on a real-time (or scaled) loop: LSL's clock is wall time.

liblsl's own log: see `quiet_liblsl` (its INFO lines are kept off stderr unless the user configures LSL).
"""

from __future__ import annotations

import asyncio
import json
import logging
import math
import os
import tempfile
import threading
from collections.abc import AsyncIterator
from dataclasses import dataclass
from typing import Any, Self

from gcs.core.clock import speedup_of
from gcs.core.errors import FlightError, UserError
from gcs.core.types import BciCommand, Intent

from . import labels
from .base import AdapterContext, drain, parse_kv
from .hygiene import DROPPED, RECEIVED, CommandLog

log = logging.getLogger(__name__)

RESOLVE_CHUNK_S = 0.3  # one resolve round (minimum=0: liblsl waits it out; minimum=1 overstays)
PULL_TIMEOUT_S = 0.1
CORRECTION_REFRESH_S = 5.0
PROB_SUM_TOLERANCE = 0.05
QUEUE_MAX = 1000
CLOCK_SANITY_S = 30.0  # a first sample further than this from local_clock() is on another clock
STREAM = "stream"  # CommandLog action for stream events (connected, lost, silent, resumed)


# liblsl logs to stderr (loguru) at INFO unless configured otherwise, so its first use in a process prints
# "... api_config.cpp:126   INFO| Loaded default config". That line appears only when liblsl finds no
# configuration and runs on its defaults; we then hand it those same defaults with the log level lowered to
# loguru's WARNING (-1): liblsl's warnings and errors (a socket it cannot open, a broken transmission) still
# show, its INFO lines do not. A configuration of the user's (LSLAPICFG, or lsl_api.cfg in the working
# directory, ~/lsl_api/ or /etc/lsl_api/: liblsl's search order) is left alone, its log level included;
# `[log] level = 0` there brings the INFO lines back.
LIBLSL_QUIET_CONFIG = "[log]\nlevel = -1\n"
LIBLSL_CONFIG_FILES = ("lsl_api.cfg", "~/lsl_api/lsl_api.cfg", "/etc/lsl_api/lsl_api.cfg")
_liblsl_quieted = False


def user_lsl_config() -> str | None:
    """The LSL configuration of the user's that liblsl would read in this process (None: liblsl's defaults)."""
    env = os.environ.get("LSLAPICFG")
    if env:
        return env
    for name in LIBLSL_CONFIG_FILES:
        path = os.path.expanduser(name)
        if os.path.isfile(path):
            return path
    return None


def quiet_liblsl() -> None:
    """Keep liblsl's INFO lines off stderr (see LIBLSL_QUIET_CONFIG); call before this process first uses LSL.

    Once per process; a no-op where the user has an LSL configuration or liblsl has already read its own.
    Raises ImportError without pylsl.
    """
    global _liblsl_quieted
    import pylsl

    if _liblsl_quieted:
        return
    _liblsl_quieted = True
    if user_lsl_config() is not None:
        return
    set_config_content = getattr(pylsl, "set_config_content", None)  # pylsl >= 1.18.2 on liblsl >= 1.17.6
    if set_config_content is not None:
        try:
            set_config_content(LIBLSL_QUIET_CONFIG)
            return
        except RuntimeError:  # pylsl on an older liblsl (PYLSL_LIB): fall through
            pass
    # Older pylsl or liblsl: LSLAPICFG, which liblsl reads once, when it loads its configuration. Set it only
    # while protocol_version() makes liblsl do that, so no child process inherits it.
    with tempfile.NamedTemporaryFile("w", prefix="brainpilot-liblsl-", suffix=".cfg", delete=False) as f:
        f.write(LIBLSL_QUIET_CONFIG)
    os.environ["LSLAPICFG"] = f.name
    try:
        pylsl.protocol_version()
    finally:
        del os.environ["LSLAPICFG"]
        os.unlink(f.name)


def _positive(text: str) -> float:
    x = float(text)
    if not (math.isfinite(x) and x > 0):
        raise ValueError("expected a number > 0")
    return x


def _xpath_value(text: str) -> str:
    if "'" in text or not text:
        raise ValueError("must be non-empty and contain no single quote")
    return text


@dataclass(frozen=True, slots=True)
class StreamEvent:
    t_s: float  # session clock
    kind: str  # connected | lost | silent | resumed | error
    detail: str


class SampleDecoder:
    """Turns one LSL sample into (label, confidence, probabilities); raises ValueError if malformed."""

    def __init__(
        self,
        channel_format: int,
        channel_count: int,
        channel_labels: list[str],
        classes: tuple[str, ...] | None,
        code_map: dict[int, Intent] | None,
        nominal_srate: float = 0.0,
    ) -> None:
        import pylsl

        self.code_map = code_map
        self.kind = "markers"
        self.classes: tuple[str, ...] = ()
        self.problem = ""
        if channel_format == pylsl.cf_string:
            self.kind = "strings"
        elif channel_format in (pylsl.cf_int8, pylsl.cf_int16, pylsl.cf_int32, pylsl.cf_int64):
            self.kind = "codes"
        elif channel_count > 1 or classes:
            self.kind = "probabilities"
            names = tuple(classes) if classes else tuple(channel_labels)
            if len(names) != channel_count or not all(names):
                self.problem = (
                    f"stream has {channel_count} channels but {len(names)} class names "
                    f"(give classes=a+b+... or channel labels in the stream's desc)"
                )
            self.classes = names
        else:
            self.kind = "codes"  # a single float channel carrying integer codes
            if nominal_srate > 0:
                # a regular-rate float channel is a signal (e.g. OpenViBE's LSL Export of a classifier's
                # distance), not a marker stream: every sample would fail as "not an integer code"
                self.problem = (
                    f"single float channel at {nominal_srate:g} Hz looks like a signal, not "
                    f"markers: send int/string markers, or give classes=a+b for probabilities"
                )

    def __call__(self, sample: list[Any]) -> tuple[str, float, tuple[tuple[str, float], ...] | None]:
        if self.problem:
            raise ValueError(self.problem)
        if not sample:
            raise ValueError("empty sample")
        if self.kind == "strings":
            return self._string(sample[0])
        if self.kind == "codes":
            return self._code(sample[0])
        return self._probs(sample)

    def _code(self, value: Any) -> tuple[str, float, None]:
        x = float(value)
        if not math.isfinite(x) or x != int(x):
            raise ValueError(f"marker code must be an integer, got {value!r}")
        code = int(x)
        intent = labels.map_code(code, self.code_map)
        return (intent.value if intent else str(code)), 1.0, None

    def _string(self, text: Any) -> tuple[str, float, tuple[tuple[str, float], ...] | None]:
        if not isinstance(text, str) or not text.strip():
            raise ValueError(f"expected a label, got {text!r}")
        text = text.strip()
        if text.startswith("{"):
            from .replay_format import RecordError, parse_record

            try:
                obj = json.loads(text)
                if isinstance(obj, dict):
                    obj.setdefault("t_s", 0.0)
                    obj.setdefault("confidence", 1.0)
                entry = parse_record(obj, allow_extra=("version", "schema"))
            except (json.JSONDecodeError, RecordError) as exc:
                field = getattr(exc, "field", "json")
                raise ValueError(f"field {field!r}: {exc}") from None
            return entry.label, entry.confidence, entry.probabilities
        if text.lstrip("+-").isdigit():
            return self._code(int(text))
        label, sep, conf_text = text.rpartition(":")
        if sep and label:
            conf = float(conf_text)
            if not (math.isfinite(conf) and 0.0 <= conf <= 1.0):
                raise ValueError(f"confidence must be in [0, 1], got {conf_text!r}")
            return label, conf, None
        return text, 1.0, None

    def _probs(self, sample: list[Any]) -> tuple[str, float, tuple[tuple[str, float], ...]]:
        if len(sample) != len(self.classes):
            raise ValueError(f"expected {len(self.classes)} probabilities, got {len(sample)}")
        ps = [float(v) for v in sample]
        if not all(math.isfinite(p) and p >= -1e-6 for p in ps):
            raise ValueError(f"probabilities must be finite and >= 0, got {ps}")
        total = sum(ps)
        if abs(total - 1.0) > PROB_SUM_TOLERANCE:
            raise ValueError(f"probabilities must sum to 1, got {total:.4g}")
        ps = [max(p, 0.0) / total for p in ps]
        best = max(range(len(ps)), key=ps.__getitem__)
        return self.classes[best], ps[best], tuple(zip(self.classes, ps))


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
    ) -> None:
        if not (stream_name or stream_type or source_id):
            raise UserError("--bci lsl: give at least one of name=, type=, source_id=")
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
        self.malformed = 0
        self.unknown = 0
        self.overflow = 0
        self._loop: asyncio.AbstractEventLoop | None = None
        self._queue: asyncio.Queue[BciCommand | None] | None = None
        self._thread: threading.Thread | None = None
        self._stop = threading.Event()
        self._pinned: tuple[str, str] | None = None  # (source_id, host) of the stream first opened
        self._ambiguous_reported: tuple | None = None
        self._clock_checked = False
        self._by_arrival = False
        self._first: asyncio.Future[None] | None = None
        self._decoder: SampleDecoder | None = None
        self._decoder_gen = 0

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
            },
            flags=frozenset({"nowait"}),
        )
        try:
            quiet_liblsl()
        except ImportError as exc:
            raise UserError(f"--bci lsl: pylsl is not installed ({exc}); pip install 'brainpilot[lsl]'") from None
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
        self._thread = threading.Thread(target=self._run, name=f"lsl-{self.predicate()}", daemon=True)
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
                    f"lsl: no LSL stream matching {self.predicate()} within {self.timeout_s:g} s "
                    f"(is the decoder's outlet running? across machines see KnownPeers in "
                    f"docs/adapters.md)"
                ) from None
        return self

    async def __aexit__(self, *exc: object) -> None:
        await self._shutdown()

    async def _shutdown(self) -> None:
        self._stop.set()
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

    # -- thread (the only code that calls blocking pylsl functions) ---------------------------------
    def _post(self, fn: Any, *args: Any) -> bool:
        loop = self._loop
        if loop is None or loop.is_closed():
            return False
        try:
            loop.call_soon_threadsafe(fn, *args)
        except RuntimeError:  # loop closed meanwhile
            return False
        return True

    def _run(self) -> None:
        import pylsl
        from pylsl.util import LostError

        pred = self.predicate()
        while not self._stop.is_set():
            try:
                infos = pylsl.resolve_bypred(pred, 0, RESOLVE_CHUNK_S)
            except Exception as exc:  # noqa: BLE001 - report, back off, retry
                self._post(self._on_event, "error", f"resolve failed: {exc}")
                self._stop.wait(RESOLVE_CHUNK_S)
                continue
            if not infos:
                continue
            infos = self._choose(infos, pred)
            if not infos:
                self._stop.wait(RESOLVE_CHUNK_S)
                continue
            inlet = None
            try:
                inlet = pylsl.StreamInlet(infos[0], max_buflen=30, recover=False)
                info = inlet.info(timeout=2.0)
                if self._pinned is None:
                    self._pinned = (info.source_id(), info.hostname())
                channel_labels = []
                ch = info.desc().child("channels").child("channel")
                while not ch.empty():
                    channel_labels.append(ch.child_value("label"))
                    ch = ch.next_sibling()
                decoder = SampleDecoder(
                    info.channel_format(),
                    info.channel_count(),
                    channel_labels,
                    self.classes,
                    self.code_map,
                    nominal_srate=info.nominal_srate(),
                )
                correction = inlet.time_correction(timeout=2.0)
                corrected_at = pylsl.local_clock()
                desc = (
                    f"name={info.name()!r} type={info.type()!r} source_id={info.source_id()!r} "
                    f"channels={info.channel_count()} kind={decoder.kind} classes={list(decoder.classes)} "
                    f"time_correction={correction:+.6f} s"
                )
                if decoder.problem:
                    desc += f" PROBLEM: {decoder.problem}"
                self._post(self._on_connected, decoder, desc)
                last_sample = pylsl.local_clock()
                silent = False
                while not self._stop.is_set():
                    sample, stamp = inlet.pull_sample(timeout=PULL_TIMEOUT_S)
                    now = pylsl.local_clock()
                    if sample is None:
                        if not silent and now - last_sample > self.silence_s:
                            silent = True
                            self._post(self._on_event, "silent", f"no sample for {self.silence_s:g} s")
                        continue
                    if silent:
                        silent = False
                        self._post(self._on_event, "resumed", "samples again")
                    last_sample = now
                    if now - corrected_at > CORRECTION_REFRESH_S:
                        try:
                            correction = inlet.time_correction(timeout=0.5)
                        except Exception:  # noqa: BLE001 - keep the last correction
                            pass
                        corrected_at = now
                    if not self._post(self._on_sample, list(sample), float(stamp), float(correction)):
                        return
            except LostError:
                self._post(self._on_lost, "inlet lost (outlet gone)")
            except Exception as exc:  # noqa: BLE001 - any pylsl failure = stream loss
                self._post(self._on_lost, f"{type(exc).__name__}: {exc}")
                self._stop.wait(RESOLVE_CHUNK_S)
            finally:
                if inlet is not None:
                    try:
                        inlet.close_stream()
                    except Exception:  # noqa: BLE001
                        pass
                    del inlet

    # -- loop side -----------------------------------------------------------------------------------
    def _now(self) -> float:
        assert self._loop is not None
        return self._loop.time()

    def _on_event(self, kind: str, detail: str) -> None:
        ev = StreamEvent(self._now(), kind, detail)
        self.events.append(ev)
        self.log.record(ev.t_s, STREAM, kind, source=self.name, detail=detail)
        (log.warning if kind in ("lost", "silent", "error", "clock") else log.info)("lsl stream %s: %s", kind, detail)

    def _choose(self, infos: list[Any], pred: str) -> list[Any]:
        """The one stream to open, or [] (reported once) when several different outlets match: OpenViBE's
        Acquisition Server and its LSL Export box are both `openvibeMarkers` by default, and following the
        experiment's cue stimulations instead of the classifier must never happen silently. A stream seen
        before (same source_id and host) wins over newcomers."""
        ident = {(i.source_id(), i.hostname(), i.uid()): i for i in infos}
        if len(ident) == 1:
            self._ambiguous_reported = None
            return [infos[0]]
        if self._pinned is not None:
            same = [i for (sid, host, _), i in ident.items() if (sid, host) == self._pinned and sid]
            if len(same) == 1:
                return same
        key = tuple(sorted(ident))
        if key != self._ambiguous_reported:
            self._ambiguous_reported = key
            listed = "; ".join(
                f"name={i.name()!r} type={i.type()!r} source_id={i.source_id()!r} host={i.hostname()!r}"
                for i in ident.values()
            )
            self._post(
                self._on_event,
                "error",
                f"{len(ident)} LSL streams match {pred}: {listed}; "
                f"give source_id= or a unique stream name (not connecting)",
            )
        return []

    def _on_connected(self, decoder: SampleDecoder, desc: str) -> None:
        self._decoder = decoder
        self._clock_checked = False
        self._by_arrival = False
        self.connected = True
        self.connections += 1
        self._on_event("connected", desc)
        if self._first is not None and not self._first.done():
            self._first.set_result(None)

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
            self.log.record(now, RECEIVED, "sample", source=self.name, label=str(sample)[:40])
            self.log.record(now, DROPPED, "malformed", source=self.name, label=str(sample)[:40], detail=str(exc))
            return
        intent = labels.map_label(label)
        if intent is None:
            self.unknown += 1
            self.log.record(now, RECEIVED, "sample", source=self.name, label=label)
            self.log.record(now, DROPPED, "unknown_label", source=self.name, label=label, confidence=confidence)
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
        if self._queue.full():
            self.overflow += 1
            self._queue.get_nowait()
            self.log.record(now, DROPPED, "queue_overflow", source=self.name, label=label)
        self._queue.put_nowait(cmd)
