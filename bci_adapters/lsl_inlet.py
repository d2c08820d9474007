"""The pylsl edge of `bci_adapters.lsl`: liblsl's configuration and the body of the adapter's inlet thread.

Owns: keeping liblsl's INFO lines off stderr (`quiet_liblsl`, `user_lsl_config`) and `InletReader`, the only
code that calls blocking pylsl functions: it resolves the stream (always with a timeout, so it never blocks
forever), refuses to pick one of several different matching outlets, opens the inlet, reads the stream's
description into a `SampleDecoder`, refreshes the time correction, pulls samples with short timeouts, notices
silence and loss, and hands everything to the event loop through `loop.call_soon_threadsafe`; and `LoopPull`,
its `pull=loop` alternative on the loop side, which pulls an inlet the thread opened with non-blocking calls only
(`samples_available`, `pull_chunk(timeout=0.0)`) while the thread keeps resolving, watching and correcting.
Must not: decode or judge samples, touch the adapter's queue or `CommandLog`, or read the loop's clock (the
adapter's handlers, on the loop, do all of that).
"""

from __future__ import annotations

import asyncio
import os
import tempfile
import threading
from collections.abc import Callable
from dataclasses import dataclass
from typing import Any

from gcs.core.types import Intent

from .lsl_decode import SampleDecoder

RESOLVE_CHUNK_S = 0.3  # one resolve round (minimum=0: liblsl waits it out; minimum=1 overstays)
PULL_TIMEOUT_S = 0.1
CORRECTION_REFRESH_S = 5.0
WATCH_PERIOD_S = 1.0  # while reading: look this often for other outlets matching the spec (non-blocking)
WATCH_FORGET_S = 3.0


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


_FORMATS = {1: "float32", 2: "double64", 3: "string", 4: "int32", 5: "int16", 6: "int8", 7: "int64"}


@dataclass(frozen=True, slots=True)
class StreamSummary:
    """One LSL stream visible on the network (what `brainpilot lsl list` prints)."""

    name: str
    type: str
    source_id: str
    hostname: str
    channel_count: int
    nominal_srate_hz: float  # 0: irregular (markers)
    channel_format: str

    def spec(self) -> str:
        """The `--bci` spec that picks exactly this stream."""
        out = f"lsl:name={self.name}"
        return out + (f",source_id={self.source_id}" if self.source_id else "")

    def describe(self) -> str:
        return (
            f"name={self.name!r} type={self.type!r} source_id={self.source_id!r} host={self.hostname!r} "
            f"channels={self.channel_count} rate={self.nominal_srate_hz:g} format={self.channel_format}"
        )


def list_streams(wait_s: float = 1.0) -> list[StreamSummary]:
    """Every LSL stream visible within `wait_s` (blocking: call it off the loop), sorted by name. Raises
    ImportError without pylsl."""
    import pylsl

    quiet_liblsl()
    infos = pylsl.resolve_streams(wait_time=wait_s)
    seen = {}
    for i in infos:
        summary = StreamSummary(
            i.name(),
            i.type(),
            i.source_id(),
            i.hostname(),
            i.channel_count(),
            float(i.nominal_srate()),
            _FORMATS.get(i.channel_format(), str(i.channel_format())),
        )
        seen[(i.uid(), summary)] = summary
    return sorted(seen.values(), key=lambda s: (s.name, s.source_id, s.hostname))


class InletReader:
    """The body of the adapter's thread: `run` resolves, opens and reads the stream until `stop` is set.

    Everything it sees is posted to the loop, to the handlers it was built with: `on_event(kind, detail)`
    (error, silent, resumed), `on_connected(decoder, desc)`, `on_lost(detail)` and `on_sample(sample, stamp,
    correction)`; it returns early once the loop is closed. The stream first opened (source_id, host) is
    remembered for the reader's life, across reconnects and runs.
    """

    def __init__(
        self,
        *,
        on_event: Callable[[str, str], None],
        on_connected: Callable[[SampleDecoder, str], None],
        on_lost: Callable[[str], None],
        on_sample: Callable[[list[Any], float, float], None],
        on_inlet: Callable[[Any, threading.Event], None] | None = None,
    ) -> None:
        self._on_event = on_event
        self._on_connected = on_connected
        self._on_lost = on_lost
        self._on_sample = on_sample
        # pull=loop: `on_inlet(inlet, released)` hands each opened inlet to the loop, which pulls it and sets
        # `released` once it stops (lost, or the adapter closing); this thread keeps `correction` fresh
        self._on_inlet = on_inlet
        self.correction = 0.0
        self._loop: asyncio.AbstractEventLoop | None = None
        self._pinned: tuple[str, str] | None = None  # (source_id, host) of the stream first opened
        self._ambiguous_reported: tuple | None = None
        self._refused: set[tuple[str, str, str]] = set()  # other outlets matching after the pin, reported once

    def _post(self, fn: Any, *args: Any) -> bool:
        loop = self._loop
        if loop is None or loop.is_closed():
            return False
        try:
            loop.call_soon_threadsafe(fn, *args)
        except RuntimeError:  # loop closed meanwhile
            return False
        return True

    def run(
        self,
        loop: asyncio.AbstractEventLoop,
        stop: threading.Event,
        pred: str,
        *,
        classes: tuple[str, ...] | None,
        code_map: dict[int, Intent] | None,
        silence_s: float,
    ) -> None:
        """Read the stream matching the LSL predicate `pred` until `stop` is set or `loop` is closed."""
        import pylsl
        from pylsl.util import LostError

        self._loop = loop
        watcher = None
        while not stop.is_set():
            try:
                infos = pylsl.resolve_bypred(pred, 0, RESOLVE_CHUNK_S)
            except Exception as exc:  # noqa: BLE001 - report, back off, retry
                self._post(self._on_event, "error", f"resolve failed: {exc}")
                stop.wait(RESOLVE_CHUNK_S)
                continue
            if not infos:
                continue
            infos = self._choose(infos, pred)
            if not infos:
                stop.wait(RESOLVE_CHUNK_S)
                continue
            inlet = None
            try:
                inlet = pylsl.StreamInlet(infos[0], max_buflen=30, recover=False)
                info = inlet.info(timeout=2.0)
                if self._pinned is None:
                    self._pinned = self._pin_of(info)
                channel_labels = []
                ch = info.desc().child("channels").child("channel")
                while not ch.empty():
                    channel_labels.append(ch.child_value("label"))
                    ch = ch.next_sibling()
                decoder = SampleDecoder(
                    info.channel_format(),
                    info.channel_count(),
                    channel_labels,
                    classes,
                    code_map,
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
                last_sample = watched_at = pylsl.local_clock()
                silent = False
                if watcher is None:  # other outlets matching while we read: reported (`_choose`), never read
                    watcher = pylsl.ContinuousResolver(pred=pred, forget_after=WATCH_FORGET_S)
                if self._on_inlet is not None:
                    # pull=loop: the loop pulls this inlet (`LoopPull`); here only the blocking rest
                    self.correction = correction
                    released = threading.Event()
                    if not self._post(self._on_inlet, inlet, released):
                        return
                    while not stop.is_set() and not released.wait(WATCH_PERIOD_S):
                        now = pylsl.local_clock()
                        self._choose(watcher.results(), pred)
                        if now - corrected_at > CORRECTION_REFRESH_S:
                            try:
                                self.correction = inlet.time_correction(timeout=0.5)
                            except Exception:  # noqa: BLE001 - keep the last one; a lost inlet shows on the loop
                                pass
                            corrected_at = now
                    released.wait(3.0)  # on stop: the loop lets go of the inlet before it is closed
                    continue  # lost (the loop reported it) or stopped: close it, resolve again
                while not stop.is_set():
                    sample, stamp = inlet.pull_sample(timeout=PULL_TIMEOUT_S)
                    now = pylsl.local_clock()
                    if now - watched_at > WATCH_PERIOD_S:
                        watched_at = now
                        self._choose(watcher.results(), pred)  # non-blocking: what the resolver has seen
                    if sample is None:
                        if not silent and now - last_sample > silence_s:
                            silent = True
                            self._post(self._on_event, "silent", f"no sample for {silence_s:g} s")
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
                stop.wait(RESOLVE_CHUNK_S)
            finally:
                if inlet is not None:
                    try:
                        inlet.close_stream()
                    except Exception:  # noqa: BLE001
                        pass
                    del inlet

    @staticmethod
    def _pin_of(info: Any) -> tuple[str, str]:
        """What identifies the stream first opened: its source_id and host (an outlet restarted with the same
        source_id is the same source); without a source_id only that very outlet (its uid) is."""
        sid = info.source_id()
        return (sid, info.hostname()) if sid else ("uid:" + info.uid(), info.hostname())

    def _choose(self, infos: list[Any], pred: str) -> list[Any]:
        """The one stream to open, or []. Before the first connection, several different matching outlets are
        refused (reported once): OpenViBE's Acquisition Server and its LSL Export box are both
        `openvibeMarkers` by default, and following the experiment's cue stimulations instead of the
        classifier must never happen silently. After it, only the pinned source (`_pin_of`) is ever opened:
        another outlet with the same name (a second decoder, a spoof, a restart without source_id) is refused
        and reported once as a "refused" event, also while the pinned one is gone; its samples are never
        read, so they are no commands (the assistant flies)."""
        ident = {(i.source_id(), i.hostname(), i.uid()): i for i in infos}
        if self._pinned is not None:
            same = [i for i in ident.values() if self._pin_of(i) == self._pinned]
            for ident_key, i in ident.items():
                if self._pin_of(i) != self._pinned and ident_key not in self._refused:
                    self._refused.add(ident_key)
                    sid, host = self._pinned
                    pinned = f"source_id={sid!r}" if not sid.startswith("uid:") else "an outlet without source_id"
                    self._post(
                        self._on_event,
                        "refused",
                        f"LSL stream name={i.name()!r} source_id={i.source_id()!r} host={i.hostname()!r} also "
                        f"matches {pred} but is not the source pinned at start ({pinned}, host={host!r}): "
                        "ignored, its samples are no commands",
                    )
            return same[:1]
        if len(ident) == 1:
            self._ambiguous_reported = None
            return [infos[0]]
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


class LoopPull:
    """pull=loop: an inlet read on the event loop, with no thread hop per sample.

    `poll()` runs inside the loop's wait (`gcs.core.clock.add_poller`, every wake-up of the loop and at least
    every poll period): it asks liblsl how many samples are buffered (`samples_available`, non-blocking) and
    schedules `drain` when there are some, or every PULL_TIMEOUT_S anyway, so a lost inlet (which reports
    nothing available) is noticed. `drain` pulls them all with `pull_chunk(timeout=0.0)` and hands each to
    `on_sample(sample, stamp, correction)`; silence and loss go to `on_event` / `on_lost`, after which it
    stops and sets `released` (the reader's thread then closes the inlet and resolves again).
    """

    MAX_CHUNK = 64

    def __init__(
        self,
        inlet: Any,
        released: threading.Event,
        loop: asyncio.AbstractEventLoop,
        reader: InletReader,
        *,
        on_sample: Callable[[list[Any], float, float], None],
        on_event: Callable[[str, str], None],
        on_lost: Callable[[str], None],
        silence_s: float,
    ) -> None:
        import pylsl

        self._pylsl = pylsl
        self.inlet = inlet
        self.released = released
        self.loop = loop
        self.reader = reader
        self.on_sample, self.on_event, self.on_lost = on_sample, on_event, on_lost
        self.silence_s = silence_s
        self.remove_poller: Callable[[], None] | None = None
        self._scheduled = False
        self._last_pull = self._last_sample = pylsl.local_clock()
        self._silent = False
        self.polls = 0
        self.drains = 0

    def poll(self) -> None:
        if self._scheduled or self.released.is_set():
            return
        self.polls += 1
        now = self._pylsl.local_clock()
        try:
            ready = self.inlet.samples_available() > 0
        except Exception:  # noqa: BLE001 - drain (below) reports the failure
            ready = True
        if ready or now - self._last_pull >= PULL_TIMEOUT_S:
            self._scheduled = True
            self.loop.call_soon(self.drain)

    def drain(self) -> None:
        from pylsl.util import LostError

        self._scheduled = False
        if self.released.is_set():
            return
        self.drains += 1
        now = self._last_pull = self._pylsl.local_clock()
        try:
            samples, stamps = self.inlet.pull_chunk(timeout=0.0, max_samples=self.MAX_CHUNK)
        except LostError:
            return self.stop("inlet lost (outlet gone)")
        except Exception as exc:  # noqa: BLE001 - any pylsl failure = stream loss
            return self.stop(f"{type(exc).__name__}: {exc}")
        if not samples:
            if not self._silent and now - self._last_sample > self.silence_s:
                self._silent = True
                self.on_event("silent", f"no sample for {self.silence_s:g} s")
            return
        if self._silent:
            self._silent = False
            self.on_event("resumed", "samples again")
        self._last_sample = now
        correction = float(self.reader.correction)
        for sample, stamp in zip(samples, stamps, strict=True):
            self.on_sample(list(sample), float(stamp), correction)
        if len(samples) == self.MAX_CHUNK:  # more may be waiting
            self._scheduled = True
            self.loop.call_soon(self.drain)

    def stop(self, lost: str | None = None) -> None:
        """Stop pulling (idempotent); with `lost`, report the loss first."""
        if self.remove_poller is not None:
            self.remove_poller()
            self.remove_poller = None
        if lost is not None and not self.released.is_set():
            self.on_lost(lost)
        self.released.set()
