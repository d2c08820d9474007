"""Commands over eclipse-zenoh: a subscriber adapter and the `brainpilot bci-publish` publisher.

Spec: `zenoh:KEYEXPR[,connect=ENDPOINT][,listen=ENDPOINT][,tls_ca=FILE[,tls_cert=FILE,tls_key=FILE]]` (several
endpoints joined with '+'; `tls_*`: zenoh's own (mutual) TLS on `tls/` endpoints, see `ZenohTls`), e.g.
`zenoh:brainpilot/bci,connect=tcp/192.168.1.20:7447`. Multicast scouting is always off: peers meet only
through the explicit endpoints (default `connect=tcp/127.0.0.1:7447`, or `--zenoh ENDPOINT` passed in as
`AdapterContext.extra["zenoh_endpoint"]`).

Payload: one UTF-8 JSON object per sample, the replay record schema (see `bci_adapters.replay_format`):
`{"label": "left", "confidence": 0.8, "probabilities": {...}, "t_s": <publisher clock, s>, "source": "...",
"version": 1}`; only `label` is required (confidence defaults to 1). The command's `t_s` is the arrival time
on the session clock; the publisher's `t_s` is kept as `raw_timestamp` (the two clocks are unrelated).
Zenoh callbacks run on zenoh's threads and only hand bytes to the loop with `loop.call_soon_threadsafe`;
malformed payloads and unknown labels are dropped and counted.
"""

from __future__ import annotations

import argparse
import asyncio
import json
import logging
import math
import re
import sys
import time
from collections.abc import AsyncIterator, Iterable
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Self

from gcs.core.errors import UserError
from gcs.core.extras import require
from gcs.core.types import BciCommand

from .base import AdapterContext, drain, parse_kv, put_dropping_oldest
from .hygiene import CommandLog

log = logging.getLogger(__name__)

DEFAULT_ENDPOINT = "tcp/127.0.0.1:7447"
SCHEMA_VERSION = 1
QUEUE_MAX = 1000
_ENDPOINT = re.compile(r"^(tcp|udp|tls|quic|ws|unixsock-stream)/(.+)$")


def check_endpoint(text: str) -> str:
    """'tcp/127.0.0.1:7447' → itself; ValueError with the expected shape otherwise."""
    text = text.strip()
    m = _ENDPOINT.match(text)
    if not m:
        raise ValueError(f"expected PROTO/HOST:PORT like {DEFAULT_ENDPOINT}, got {text!r}")
    if m.group(1) in ("tcp", "udp", "tls", "quic"):
        host, sep, port = m.group(2).rpartition(":")
        if not sep or not host or not port.isdigit() or not 0 < int(port) < 65536:
            raise ValueError(f"expected PROTO/HOST:PORT like {DEFAULT_ENDPOINT}, got {text!r}")
    return text


def _endpoints(text: str) -> tuple[str, ...]:
    return tuple(check_endpoint(p) for p in re.split(r"[+;|]", text) if p.strip())


def check_keyexpr(text: str) -> str:
    import zenoh

    try:
        zenoh.KeyExpr(text)
    except Exception as exc:  # noqa: BLE001 - zenoh.ZError, or whatever else the native bindings raise
        reason = str(exc).split(" at /")[0]
        if text:  # zenoh quotes the expression raw: shown escaped, the reason on one line
            reason = reason.replace(text, repr(text))
        raise ValueError(" ".join(reason.split())) from None
    return text


@dataclass(frozen=True, slots=True)
class ZenohTls:
    """zenoh's own TLS for `tls/` endpoints (`transport/link/tls` in its config). `ca`: the certificate
    authority both sides trust. With `cert` + `key` the session presents that certificate and, when it listens,
    requires one from every peer (mutual TLS: `enable_mtls`): a publisher without a certificate signed by `ca`
    is refused in the TLS handshake, so nothing it publishes ever arrives."""

    ca: str
    cert: str | None = None
    key: str | None = None

    @classmethod
    def from_files(
        cls, ca: str | None, cert: str | None, key: str | None, endpoints: Iterable[str], where: str
    ) -> ZenohTls | None:
        """Validated (files exist, cert and key together, tls/ endpoints only); None without any of them.
        UserError naming `where`'s option otherwise."""
        endpoints = tuple(endpoints)
        plain = [e for e in endpoints if not e.startswith("tls/")]
        if ca is None and cert is None and key is None:
            tls = [e for e in endpoints if e.startswith("tls/")]
            if tls:
                raise UserError(f"{where}: {tls[0]} needs tls_ca=FILE (and tls_cert=, tls_key= for mutual TLS)")
            return None
        if ca is None:
            raise UserError(f"{where}: tls_cert/tls_key need tls_ca=FILE (the CA that signed the peers' certificates)")
        if (cert is None) != (key is None):
            raise UserError(f"{where}: tls_cert= and tls_key= go together")
        for name, path in (("tls_ca", ca), ("tls_cert", cert), ("tls_key", key)):
            if path is not None and not Path(path).is_file():
                raise UserError(f"{where}: {name}={path}: no such file")
        if plain:
            raise UserError(f"{where}: with TLS every endpoint must be tls/HOST:PORT, got {plain[0]}")
        return cls(str(ca), None if cert is None else str(cert), None if key is None else str(key))


def make_config(connect: Iterable[str] = (), listen: Iterable[str] = (), tls: ZenohTls | None = None) -> Any:
    """A peer-mode zenoh Config with explicit endpoints and multicast scouting disabled (and `tls`)."""
    import zenoh

    config = zenoh.Config()
    config.insert_json5("mode", '"peer"')
    config.insert_json5("scouting/multicast/enabled", "false")
    if tls is not None:
        config.insert_json5("transport/link/tls/root_ca_certificate", json.dumps(tls.ca))
        if tls.cert is not None and tls.key is not None:
            for side in ("listen", "connect"):
                config.insert_json5(f"transport/link/tls/{side}_certificate", json.dumps(tls.cert))
                config.insert_json5(f"transport/link/tls/{side}_private_key", json.dumps(tls.key))
            config.insert_json5("transport/link/tls/enable_mtls", "true")
    connect, listen = list(connect), list(listen)
    if connect:
        config.insert_json5("connect/endpoints", json.dumps(connect))
    if listen:
        config.insert_json5("listen/endpoints", json.dumps(listen))
    else:
        config.insert_json5("listen/endpoints", "[]")  # do not open zenoh's default listener
    return config


def decode_payload(data: bytes) -> dict[str, Any]:
    """Bytes → a validated record dict; ValueError(field, message) style RecordError on bad input."""
    from .replay_format import RecordError, parse_record

    try:
        obj = json.loads(data.decode("utf-8"))
    except (UnicodeDecodeError, json.JSONDecodeError) as exc:
        raise RecordError("json", f"expected a UTF-8 JSON object, got {type(exc).__name__}") from None
    if not isinstance(obj, dict):
        raise RecordError("record", "expected a JSON object")
    version = obj.get("version", SCHEMA_VERSION)
    if isinstance(version, bool) or version != SCHEMA_VERSION:
        raise RecordError("version", f"expected {SCHEMA_VERSION}, got {version!r}")
    raw_t = obj.get("t_s")
    rec = {k: v for k, v in obj.items() if k not in ("version",)}
    rec.setdefault("t_s", 0.0)
    rec.setdefault("confidence", 1.0)
    entry = parse_record(rec)
    return {"entry": entry, "raw_t": entry.t_s if raw_t is not None else None}


class ZenohAdapter:
    """Subscribes to KEYEXPR and yields the commands other processes publish there."""

    name = "zenoh"

    def __init__(
        self,
        keyexpr: str,
        *,
        connect: tuple[str, ...] = (),
        listen: tuple[str, ...] = (),
        log: CommandLog | None = None,
        tls: ZenohTls | None = None,
    ) -> None:
        self.keyexpr = keyexpr
        self.connect = connect if (connect or listen) else (DEFAULT_ENDPOINT,)
        self.listen = listen
        self.tls = tls
        self.log = log if log is not None else CommandLog()
        self.received = 0
        self.malformed = 0
        self.unknown = 0
        self.overflow = 0
        self._loop: asyncio.AbstractEventLoop | None = None
        self._queue: asyncio.Queue[BciCommand | None] | None = None
        self._session: Any = None
        self._subscriber: Any = None

    @classmethod
    def from_spec(cls, args: str, context: AdapterContext | None = None) -> Self:
        context = context or AdapterContext()
        parts = [p.strip() for p in args.split(",")] if args else []
        keyexpr = parts[0] if parts and "=" not in parts[0] else None
        rest = ",".join(parts[1:] if keyexpr is not None else parts)
        opts = parse_kv(
            rest,
            "zenoh",
            {
                "connect": _endpoints,
                "listen": _endpoints,
                "key": str,
                "tls_ca": str,
                "tls_cert": str,
                "tls_key": str,
            },
        )
        keyexpr = opts.get("key", keyexpr)
        if not keyexpr:
            raise UserError("--bci zenoh: expected zenoh:KEYEXPR[,connect=ENDPOINT][,listen=ENDPOINT]")
        require("zenoh", "--bci zenoh")
        try:
            check_keyexpr(keyexpr)
        except ValueError as exc:
            raise UserError(f"--bci zenoh: bad key expression {keyexpr!r}: {exc}") from None
        connect = opts.get("connect", ())
        listen = opts.get("listen", ())
        if not connect and not listen and context.extra.get("zenoh_endpoint"):
            try:
                connect = _endpoints(str(context.extra["zenoh_endpoint"]))
            except ValueError as exc:
                raise UserError(f"--zenoh: {exc}") from None
        tls = ZenohTls.from_files(
            opts.get("tls_ca"), opts.get("tls_cert"), opts.get("tls_key"), (*connect, *listen), "--bci zenoh"
        )
        return cls(keyexpr, connect=connect, listen=listen, log=context.extra.get("command_log"), tls=tls)

    async def __aenter__(self) -> Self:
        import zenoh

        self._loop = asyncio.get_running_loop()
        self._queue = asyncio.Queue(maxsize=QUEUE_MAX)
        config = make_config(self.connect, self.listen, self.tls)
        try:
            self._session = await self._loop.run_in_executor(None, zenoh.open, config)
        except Exception as exc:  # noqa: BLE001 - zenoh.ZError: e.g. listen port in use
            raise UserError(
                f"--bci zenoh: cannot open a zenoh session "
                f"(connect={list(self.connect)}, listen={list(self.listen)}): "
                f"{str(exc).split(' at /')[0]}"
            ) from None
        self._subscriber = await self._loop.run_in_executor(
            None, lambda: self._session.declare_subscriber(self.keyexpr, self._on_sample_thread)
        )
        log.info("zenoh: subscribed to %s (connect=%s listen=%s)", self.keyexpr, self.connect, self.listen)
        return self

    async def __aexit__(self, *exc: object) -> None:
        loop = asyncio.get_running_loop()
        sub, session = self._subscriber, self._session
        self._subscriber = self._session = None

        def close() -> None:
            try:
                if sub is not None:
                    sub.undeclare()
            finally:
                if session is not None:
                    session.close()

        await loop.run_in_executor(None, close)
        if self._queue is not None:
            if self._queue.full():
                self._queue.get_nowait()
            self._queue.put_nowait(None)

    def _on_sample_thread(self, sample: Any) -> None:
        """Runs on a zenoh thread: copy the bytes and hand them to the loop, nothing else."""
        loop = self._loop
        if loop is None or loop.is_closed():
            return
        try:
            loop.call_soon_threadsafe(self._on_payload, sample.payload.to_bytes())
        except RuntimeError:  # loop closed meanwhile
            pass

    def _on_payload(self, data: bytes) -> None:
        from .replay_format import RecordError

        assert self._loop is not None and self._queue is not None
        now = self._loop.time()
        self.received += 1
        shown = data[:40].decode("utf-8", "replace")
        try:
            decoded = decode_payload(data)
        except RecordError as exc:
            reason = "unknown_label" if exc.field == "label" and "known label" in str(exc) else "malformed"
            if reason == "unknown_label":
                self.unknown += 1
            else:
                self.malformed += 1
            self.log.drop_sample(now, reason, source=self.name, label=shown, detail=f"{exc.field}: {exc}")
            return
        e = decoded["entry"]
        cmd = BciCommand(
            t_s=now,
            intent=e.intent,
            confidence=e.confidence,
            source=self.name,
            label=e.label,
            probabilities=e.probabilities,
            raw_timestamp=decoded["raw_t"],
        )
        if put_dropping_oldest(self._queue, cmd, self.log, now):
            self.overflow += 1

    async def commands(self) -> AsyncIterator[BciCommand]:
        assert self._queue is not None, "use 'async with adapter' first"
        async for cmd in drain(self._queue):
            yield cmd


# -- publisher (a standalone tool: it may block; it never runs inside the GCS event loop) ---------------
def encode(
    label: str,
    confidence: float = 1.0,
    probabilities: dict[str, float] | None = None,
    t_s: float | None = None,
    source: str | None = None,
) -> bytes:
    """Validate and serialise one command in the payload schema (RecordError on bad input)."""
    from .replay_format import parse_record

    rec: dict[str, Any] = {"label": label, "confidence": confidence, "t_s": 0.0 if t_s is None else t_s}
    if probabilities:
        rec["probabilities"] = dict(probabilities)
    if source:
        rec["source"] = source
    parse_record(rec)
    out: dict[str, Any] = {"version": SCHEMA_VERSION, "label": label, "confidence": float(confidence)}
    if t_s is not None:
        out["t_s"] = float(t_s)
    if probabilities:
        out["probabilities"] = {k: float(v) for k, v in probabilities.items()}
    if source:
        out["source"] = source
    return json.dumps(out).encode("utf-8")


class CommandPublisher:
    """Publishes commands on KEYEXPR. `with CommandPublisher(key, listen=[...]) as pub: pub.publish("left", 0.8)`."""

    def __init__(
        self,
        keyexpr: str,
        *,
        connect: Iterable[str] = (),
        listen: Iterable[str] = (),
        source: str = "bci-publish",
        tls: ZenohTls | None = None,
    ) -> None:
        self.keyexpr = check_keyexpr(keyexpr)
        self.tls = tls
        self.connect = tuple(check_endpoint(e) for e in connect)
        self.listen = tuple(check_endpoint(e) for e in listen)
        if not self.connect and not self.listen:
            self.connect = (DEFAULT_ENDPOINT,)
        self.source = source
        self.sent = 0
        self._session: Any = None
        self._publisher: Any = None
        self._t0 = time.monotonic()

    def __enter__(self) -> Self:
        import zenoh

        try:
            self._session = zenoh.open(make_config(self.connect, self.listen, self.tls))
        except Exception as exc:  # noqa: BLE001 - zenoh.ZError
            raise UserError(f"bci-publish: cannot open a zenoh session: {str(exc).split(' at /')[0]}") from None
        self._publisher = self._session.declare_publisher(self.keyexpr)
        return self

    def __exit__(self, *exc: object) -> None:
        if self._publisher is not None:
            self._publisher.undeclare()
        if self._session is not None:
            self._session.close()
        self._publisher = self._session = None

    def wait_for_subscriber(self, timeout_s: float) -> bool:
        """Block until some subscriber matches KEYEXPR (True) or `timeout_s` passes (False)."""
        deadline = time.monotonic() + timeout_s
        while True:
            if self._publisher.matching_status.matching:
                return True
            if time.monotonic() >= deadline:
                return False
            time.sleep(0.02)

    def publish(
        self,
        label: str,
        confidence: float = 1.0,
        probabilities: dict[str, float] | None = None,
        t_s: float | None = None,
    ) -> None:
        stamp = time.monotonic() - self._t0 if t_s is None else t_s
        self.publish_raw(encode(label, confidence, probabilities, stamp, self.source))

    def publish_raw(self, payload: bytes) -> None:
        """Send bytes as they are (no validation) — for tests of the subscriber's hygiene."""
        self._publisher.put(payload)
        self.sent += 1


def publish_commands(
    keyexpr: str,
    commands: Iterable[Any],
    *,
    connect: Iterable[str] = (),
    listen: Iterable[str] = (),
    pace: bool = True,
    speed: float = 1.0,
    wait_s: float = 5.0,
    linger_s: float = 0.5,
    tls: ZenohTls | None = None,
) -> int:
    """Publish commands (ReplayEntry, BciCommand or dicts with label/confidence/[probabilities]/[t_s]).

    With `pace`, items with `t_s` are sent at their recorded times / `speed` after the first subscriber
    matched (or `wait_s` passed). Returns how many were sent.
    """
    with CommandPublisher(keyexpr, connect=connect, listen=listen, tls=tls) as pub:
        if wait_s > 0 and not pub.wait_for_subscriber(wait_s):
            log.warning("bci-publish: no subscriber on %s after %.1f s; publishing anyway", keyexpr, wait_s)
        start = time.monotonic()
        for item in commands:
            if isinstance(item, dict):
                label, conf = item["label"], item.get("confidence", 1.0)
                probs, t = item.get("probabilities"), item.get("t_s")
            else:
                label = getattr(item, "label", "") or item.intent.value
                conf, t = item.confidence, getattr(item, "t_s", None)
                probs = dict(item.probabilities) if item.probabilities else None
            if pace and t is not None:
                delay = start + float(t) / speed - time.monotonic()
                if delay > 0:
                    time.sleep(delay)
            pub.publish(label, conf, probs)
        time.sleep(linger_s)  # let the last samples leave before closing
        return pub.sent


# -- `brainpilot bci-publish` -----------------------------------------------------------------------------
def configure(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("keyexpr", metavar="KEYEXPR", help="zenoh key expression, e.g. brainpilot/bci")
    parser.add_argument(
        "--connect",
        action="append",
        default=[],
        metavar="ENDPOINT",
        help=f"endpoint to connect to, e.g. {DEFAULT_ENDPOINT} (repeatable)",
    )
    parser.add_argument(
        "--listen",
        action="append",
        default=[],
        metavar="ENDPOINT",
        help="endpoint to listen on, e.g. tcp/0.0.0.0:7447 (repeatable)",
    )
    parser.add_argument("--tls-ca", metavar="FILE", help="with tls/ endpoints: the CA certificate peers are signed by")
    parser.add_argument("--tls-cert", metavar="FILE", help="this publisher's certificate (mutual TLS; with --tls-key)")
    parser.add_argument("--tls-key", metavar="FILE", help="the private key of --tls-cert")
    src = parser.add_mutually_exclusive_group()
    src.add_argument("--label", help="publish this label (see --repeat/--period)")
    src.add_argument("--from-replay", metavar="FILE", help="publish a replay file, paced by its t_s")
    parser.add_argument("--confidence", type=float, default=1.0, help="confidence for --label (default 1)")
    parser.add_argument("--repeat", type=int, default=1, help="how many times to send --label (default 1)")
    parser.add_argument("--period", type=float, default=0.5, help="seconds between --label repeats (default 0.5)")
    parser.add_argument("--speed", type=float, default=1.0, help="replay speed factor for --from-replay")
    parser.add_argument(
        "--wait", type=float, default=5.0, help="seconds to wait for a subscriber before publishing (0 = don't wait)"
    )
    parser.epilog = (
        "Without --label or --from-replay, reads stdin: one command per line, 'LABEL [CONFIDENCE]' "
        'or a JSON object {"label": ..., "confidence": ..., "probabilities": {...}}.'
    )


def _stdin_commands(stream: Any) -> Iterable[dict[str, Any]]:
    from .replay_format import RecordError

    for lineno, line in enumerate(stream, 1):
        line = line.strip()
        if not line or line.startswith("#"):
            continue
        try:
            if line.startswith("{"):
                obj = json.loads(line)
                if not isinstance(obj, dict) or "label" not in obj:
                    raise ValueError("expected a JSON object with a label")
                obj.pop("t_s", None)  # stdin lines are sent as they arrive
            else:
                parts = line.split()
                if len(parts) > 2:
                    raise ValueError("expected 'LABEL [CONFIDENCE]'")
                obj = {"label": parts[0], "confidence": float(parts[1]) if len(parts) > 1 else 1.0}
            encode(obj["label"], obj.get("confidence", 1.0), obj.get("probabilities"))
        except (ValueError, RecordError) as exc:
            print(f"bci-publish: stdin:{lineno}: skipped ({exc})", file=sys.stderr)
            continue
        yield obj


def run(args: argparse.Namespace) -> int:
    from .replay_format import RecordError, load

    require("zenoh", "bci-publish")  # before anything imports zenoh
    try:
        check_keyexpr(args.keyexpr)
    except ValueError as exc:
        raise UserError(f"bad key expression {args.keyexpr!r}: {exc}") from None
    for flag, values in (("--connect", args.connect), ("--listen", args.listen)):
        for value in values:
            try:
                check_endpoint(value)
            except ValueError as exc:
                raise UserError(f"{flag}: {exc}") from None
    tls = ZenohTls.from_files(args.tls_ca, args.tls_cert, args.tls_key, (*args.connect, *args.listen), "bci-publish")
    if not (math.isfinite(args.speed) and args.speed > 0):
        raise UserError(f"--speed: expected a number > 0, got {args.speed}")
    if args.repeat < 1 or not (math.isfinite(args.period) and args.period >= 0):
        raise UserError("--repeat must be >= 1 and --period >= 0")
    items: Iterable[Any]
    pace = True
    if args.label is not None:
        try:
            encode(args.label, args.confidence)
        except RecordError as exc:
            raise UserError(f"--{'label' if exc.field == 'label' else 'confidence'}: {exc}") from None
        items = [
            {"label": args.label, "confidence": args.confidence, "t_s": k * args.period} for k in range(args.repeat)
        ]
    elif args.from_replay is not None:
        items = load(args.from_replay).entries
    else:
        items, pace = _stdin_commands(sys.stdin), False
    sent = publish_commands(
        args.keyexpr,
        items,
        connect=args.connect,
        listen=args.listen,
        pace=pace,
        speed=args.speed,
        wait_s=args.wait,
        tls=tls,
    )
    print(f"bci-publish: sent {sent} command(s) on {args.keyexpr}", file=sys.stderr)
    return 0
