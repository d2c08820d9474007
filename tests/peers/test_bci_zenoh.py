"""Zenoh adapter against publishers in other processes over a loopback tcp endpoint (no multicast)."""

from __future__ import annotations

import asyncio
import itertools
import json
import socket
import subprocess
import sys
import uuid
from pathlib import Path

import pytest

from bci_adapters.registry import open_adapter
from bci_adapters.replay import load
from bci_adapters.zenoh_adapter import ZenohAdapter, decode_payload, encode
from gcs.core.errors import UserError
from gcs.core.types import Intent
from tests.support.io import collect
from tests.support.ports import free_port
from tests.support.procs import finish, spawned

pytestmark = pytest.mark.needs("zenoh")

ROOT = Path(__file__).resolve().parents[2]
RAW_PUB = ROOT / "tests" / "data" / "bci" / "zenoh_raw_pub.py"
DEMO = ROOT / "docs" / "examples" / "replay_demo.jsonl"


def key() -> str:
    return f"brainpilot/test/{uuid.uuid4().hex[:10]}/bci"


def bci_publish(*args: str, **popen_kwargs):
    """`brainpilot bci-publish ARGS` in a child process (ended on leaving the `with` block)."""
    return spawned(
        [sys.executable, "-m", "gcs", "bci-publish", *args],
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        text=True,
        cwd=ROOT,
        **popen_kwargs,
    )


async def test_bci_publish_cli_from_replay_reaches_adapter():
    port, k = free_port(socket.SOCK_STREAM), key()
    endpoint = f"tcp/127.0.0.1:{port}"
    expected = [e.intent for e in load(DEMO).entries]
    with bci_publish(k, "--listen", endpoint, "--from-replay", str(DEMO), "--speed", "20", "--wait", "15") as proc:
        async with open_adapter(f"zenoh:{k},connect={endpoint}") as zen:
            cmds = await collect(zen, len(expected), 15.0)
            loop = asyncio.get_running_loop()
            now = loop.time()
        _out, err = finish(proc)
    assert proc.returncode == 0, err
    assert f"sent {len(expected)} command(s)" in err
    assert [c.intent for c in cmds] == expected
    assert all(c.source == "zenoh" and c.probabilities and now - 15 < c.t_s <= now for c in cmds)
    assert all(b.raw_timestamp >= a.raw_timestamp for a, b in itertools.pairwise(cmds))
    assert zen.malformed == 0


async def test_malformed_payloads_dropped_and_counted():
    port, k = free_port(socket.SOCK_STREAM), key()
    endpoint = f"tcp/127.0.0.1:{port}"
    payloads = [
        json.dumps({"label": "left", "confidence": 0.8}).encode(),
        b"\xff\xfe\x00junk",
        b"{not json",
        json.dumps({"label": "jump", "confidence": 0.5}).encode(),  # unknown label
        json.dumps({"label": "left", "confidence": 1.7}).encode(),  # out of range
        json.dumps([1, 2, 3]).encode(),
        json.dumps({"label": "up", "confidence": 0.9, "version": 2}).encode(),
        json.dumps({"label": "right", "probabilities": {"right": 0.9, "left": 0.5}}).encode(),
        encode("forward", 0.9, {"forward": 0.9, "hover": 0.1}),
    ]
    with spawned(
        [sys.executable, str(RAW_PUB), endpoint, k, *[p.hex() for p in payloads]],
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        text=True,
        cwd=ROOT,
    ) as proc:
        async with ZenohAdapter(k, connect=(endpoint,)) as zen:
            cmds = await collect(zen, 2, 15.0)
            for _ in range(20):  # the bad ones arrived in between; let counters settle
                if zen.received >= len(payloads):
                    break
                await asyncio.sleep(0.05)
        out, err = finish(proc)
    assert out.strip() == "matched", err
    assert [(c.intent, c.confidence) for c in cmds] == [(Intent.LEFT, 0.8), (Intent.FORWARD, 0.9)]
    assert zen.received == len(payloads)
    assert zen.malformed == 6 and zen.unknown == 1
    assert zen.log.count("dropped", "malformed") == 6 and zen.log.count("dropped", "unknown_label") == 1


async def test_bci_publish_sends_stdin_lines_and_skips_bad_ones():
    port, k = free_port(socket.SOCK_STREAM), key()
    endpoint = f"tcp/127.0.0.1:{port}"
    with bci_publish(k, "--listen", endpoint, "--wait", "15", stdin=subprocess.PIPE) as proc:
        async with open_adapter(f"zenoh:{k},connect={endpoint}") as zen:
            lines = (
                "hover 0.75\n# a comment\njump 0.5\nleft\n"
                '{"label": "up", "confidence": 0.6, "probabilities": {"up": 0.6, "down": 0.4}}\n'
            )
            _out, err = await asyncio.to_thread(finish, proc, 30, lines)
            cmds = await collect(zen, 3, 15.0)
    assert proc.returncode == 0, err
    assert "stdin:3: skipped" in err and "sent 3 command(s)" in err
    assert [(c.intent, c.confidence) for c in cmds] == [(Intent.HOVER, 0.75), (Intent.LEFT, 1.0), (Intent.UP, 0.6)]
    assert cmds[2].probabilities == (("up", 0.6), ("down", 0.4))


@pytest.mark.parametrize(
    "argv, msg",
    [
        (["bci-publish", "a//b", "--label", "left"], "key expression"),
        (["bci-publish", "k", "--connect", "127.0.0.1:7447", "--label", "left"], "--connect"),
        (["bci-publish", "k", "--label", "jump"], "--label"),
        (["bci-publish", "k", "--label", "left", "--confidence", "3"], "--confidence"),
        (["bci-publish", "k", "--from-replay", "tests/data/replay_bad/nan_confidence.csv"], "nan_confidence.csv:3"),
    ],
)
def test_bci_publish_bad_input_exits_2(argv, msg):
    proc = subprocess.run([sys.executable, "-m", "gcs", *argv], capture_output=True, text=True, cwd=ROOT, timeout=30)
    assert proc.returncode == 2
    assert msg in proc.stderr and "Traceback" not in proc.stderr
    assert len(proc.stderr.strip().splitlines()) == 1


@pytest.mark.parametrize(
    "spec, msg",
    [
        ("zenoh:", "KEYEXPR"),
        ("zenoh:a//b", "key expression"),
        ("zenoh:k,connect=localhost", "PROTO/HOST:PORT"),
        ("zenoh:k,connect=tcp/127.0.0.1:99999", "PROTO/HOST:PORT"),
        ("zenoh:k,mode=client", "mode"),
    ],
)
def test_bad_zenoh_specs_are_user_errors_naming_the_field(spec, msg):
    with pytest.raises(UserError, match=msg):
        open_adapter(spec)


def test_zenoh_spec_connects_to_the_local_router_or_the_context_endpoint_by_default():
    from bci_adapters.base import AdapterContext

    assert open_adapter("zenoh:brainpilot/bci").connect == ("tcp/127.0.0.1:7447",)
    ctx = AdapterContext(extra={"zenoh_endpoint": "tcp/10.0.0.2:7000"})
    assert open_adapter("zenoh:brainpilot/bci", ctx).connect == ("tcp/10.0.0.2:7000",)
    z = open_adapter("zenoh:brainpilot/bci,listen=tcp/127.0.0.1:7001+tcp/127.0.0.1:7002")
    assert z.listen == ("tcp/127.0.0.1:7001", "tcp/127.0.0.1:7002") and z.connect == ()


def test_payload_schema_round_trip():
    d = decode_payload(encode("left", 0.6, {"left": 0.6, "right": 0.4}, t_s=12.5))
    e = d["entry"]
    assert (e.intent, e.confidence, e.probabilities, d["raw_t"]) == (
        Intent.LEFT,
        0.6,
        (("left", 0.6), ("right", 0.4)),
        12.5,
    )
