"""LSL adapter against real pylsl outlets in other processes: markers, probabilities, codes, loss, recovery."""

from __future__ import annotations

import asyncio
import itertools
import math
import subprocess
import sys
import uuid
from pathlib import Path

import pytest

from bci_adapters.hygiene import CommandFilter, CommandLog
from bci_adapters.lsl import LslAdapter
from bci_adapters.registry import open_adapter
from gcs.core.errors import FlightError, UserError
from gcs.core.types import Intent
from tests.support.procs import end

pytestmark = pytest.mark.needs("lsl")

OUTLET = Path(__file__).resolve().parents[1] / "data" / "bci" / "lsl_outlet.py"


async def start_outlet(kind: str, name: str, source_id: str, labels: str, period: float = 0.05) -> subprocess.Popen:
    """An outlet process that has said "ready" (stop it with `stop`; ended here if it never does)."""
    proc = subprocess.Popen(
        [sys.executable, str(OUTLET), kind, name, source_id, labels, str(period)],
        stdout=subprocess.PIPE,
        stderr=subprocess.DEVNULL,
        text=True,
    )
    try:
        line = await asyncio.wait_for(asyncio.to_thread(proc.stdout.readline), 10)
        assert line.strip() == "ready"
    except BaseException:
        stop(proc)
        raise
    return proc


def stop(proc: subprocess.Popen) -> None:
    """The outlet vanishes at once (SIGKILL: the stream is lost, not closed), reaped, its pipe closed."""
    end(proc, kill=True)


def unique() -> tuple[str, str]:
    tag = uuid.uuid4().hex[:10]
    return f"bp-test-{tag}", f"bp-sid-{tag}"


async def take(adapter, n: int, timeout: float = 5.0):
    out = []

    async def run():
        async for cmd in adapter.commands():
            out.append(cmd)
            if len(out) >= n:
                return

    await asyncio.wait_for(run(), timeout)
    return out


PULLS = pytest.mark.parametrize("pull", ["thread", "loop"])


@PULLS
async def test_string_markers_yield_intents_on_session_clock(pull):
    name, sid = unique()
    proc = await start_outlet("markers", name, sid, "forward,left,jump,right:0.6")
    try:
        shared = CommandLog()
        adapter = open_adapter(f"lsl:name={name},timeout=5,pull={pull}")
        assert adapter.pull == pull
        adapter.log = shared
        async with adapter:
            cmds = await take(adapter, 6)
            loop = asyncio.get_running_loop()
            now = loop.time()
        assert {c.intent for c in cmds} == {Intent.FORWARD, Intent.LEFT, Intent.RIGHT}
        rights = [c for c in cmds if c.intent is Intent.RIGHT]
        assert rights and all(c.confidence == pytest.approx(0.6) for c in rights)
        assert all(c.confidence == 1.0 for c in cmds if c.intent is not Intent.RIGHT)
        for c in cmds:
            assert c.source == "lsl" and c.raw_timestamp is not None and math.isfinite(c.clock_offset_s)
            assert abs(c.clock_offset_s) < 0.1  # same machine: tiny correction
            assert now - 2.0 < c.t_s <= now
        assert all(b.t_s >= a.t_s - 0.01 for a, b in itertools.pairwise(cmds))
        assert adapter.unknown >= 1 and shared.count("dropped", "unknown_label") == adapter.unknown
        assert adapter.connections == 1 and "kind=strings" in adapter.events[0].detail
    finally:
        stop(proc)


async def test_probability_stream_uses_channel_labels_argmax():
    name, sid = unique()
    proc = await start_outlet("probs", name, sid, "right,bad,right,nan,hover")
    try:
        async with open_adapter(f"lsl:name={name},type=Signal,timeout=5") as adapter:
            cmds = await take(adapter, 6)
        assert adapter.malformed >= 2 and adapter.log.count("dropped", "malformed") == adapter.malformed
        assert {c.intent for c in cmds} == {Intent.RIGHT, Intent.HOVER}
        for c in cmds:
            assert c.confidence == pytest.approx(0.7, abs=1e-5)
            assert [k for k, _ in c.probabilities] == ["forward", "left", "right", "hover"]
            assert sum(p for _, p in c.probabilities) == pytest.approx(1.0)
            assert c.label == c.intent.value
    finally:
        stop(proc)


async def test_probability_stream_with_class_mapping_from_spec():
    name, sid = unique()
    proc = await start_outlet("probs", name, sid, "left")
    try:
        # rename the four channels: the argmax channel (index 1) becomes 'rest' -> hover
        async with open_adapter(f"lsl:source_id={sid},classes=up+rest+down+forward,timeout=5") as adapter:
            cmds = await take(adapter, 3)
        assert all(c.intent is Intent.HOVER and c.label == "rest" for c in cmds)
    finally:
        stop(proc)


async def test_integer_codes_mapped_by_table():
    name, sid = unique()
    proc = await start_outlet("codes", name, sid, "769,770,99,1")
    try:
        # two inlets on one outlet: the default table, and a replacement table from the spec
        async with (
            open_adapter(f"lsl:name={name},timeout=5") as default,
            open_adapter(f"lsl:name={name},map=99:up+1:down,timeout=5") as custom,
        ):
            cmds, mapped = await asyncio.gather(take(default, 6), take(custom, 4))
        assert {c.intent for c in cmds} == {Intent.LEFT, Intent.RIGHT, Intent.FORWARD}
        assert default.unknown >= 1  # 99 is not in the default table
        assert {c.intent for c in mapped} == {Intent.UP, Intent.DOWN}
        assert custom.unknown >= 2  # 769/770 are not in the replacement table
    finally:
        stop(proc)


@PULLS
async def test_stream_loss_detected_and_recovered(pull):
    name, sid = unique()
    proc = await start_outlet("markers", name, sid, "forward")
    loop = asyncio.get_running_loop()
    filt = CommandFilter(max_age_s=0.5)
    try:
        async with open_adapter(f"lsl:name={name},source_id={sid},timeout=5,pull={pull}") as adapter:

            async def pump():
                async for cmd in adapter.commands():
                    filt.push(cmd, loop.time())

            task = asyncio.create_task(pump())
            try:
                await asyncio.sleep(0.5)
                assert filt.current(loop.time()) is not None
                stop(proc)
                for _ in range(50):
                    if adapter.losses:
                        break
                    await asyncio.sleep(0.1)
                assert adapter.losses == 1 and not adapter.connected
                assert any(e.kind == "lost" for e in adapter.events)
                assert adapter.log.count("stream", "lost") == 1
                await asyncio.sleep(0.6)
                assert filt.current(loop.time()) is None  # stale: no command
                proc = await start_outlet("markers", name, sid, "left")
                for _ in range(100):
                    cur = filt.current(loop.time())
                    if cur is not None and cur.intent is Intent.LEFT:
                        break
                    await asyncio.sleep(0.1)
                assert cur is not None and cur.intent is Intent.LEFT
                assert adapter.connections == 2 and adapter.connected
            finally:
                task.cancel()
    finally:
        stop(proc)


async def test_no_stream_fails_within_timeout():
    name, _ = unique()
    adapter = open_adapter(f"lsl:name={name},timeout=0.5")
    with pytest.raises(FlightError, match="no LSL stream"):
        async with adapter:
            pass
    assert adapter._thread is None


@pytest.mark.parametrize(
    "spec, field",
    [
        ("lsl:", "at least one of"),
        ("lsl:name=x,timeout=-1", "timeout"),
        ("lsl:name=x,classes=left+jump", "classes"),
        ("lsl:name=x,map=abc:left", "map"),
        ("lsl:name=x,colour=red", "colour"),
        ("lsl:name=x,pull=fast", "pull"),
        ("lsl:name=it's", "name"),
    ],
)
def test_bad_lsl_specs_are_user_errors_naming_the_field(spec, field):
    with pytest.raises(UserError, match=field):
        open_adapter(spec)


def test_lsl_spec_opens_an_lsl_adapter():
    assert isinstance(open_adapter("lsl:name=x"), LslAdapter)


async def test_nowait_opens_at_once_and_picks_the_stream_up_later():
    name, sid = unique()
    async with open_adapter(f"lsl:name={name},nowait") as adapter:
        assert not adapter.connected
        proc = await start_outlet("markers", name, sid, "up")
        try:
            cmds = await take(adapter, 2)
        finally:
            stop(proc)
    assert [c.intent for c in cmds] == [Intent.UP, Intent.UP] and adapter.connections == 1


async def test_two_outlets_with_one_name_are_refused_not_picked_at_random():
    """OpenViBE's Acquisition Server and its LSL Export box are both 'openvibeMarkers' by default: following
    the experiment's cue stimulations instead of the classifier must not happen silently."""
    name, sid = unique()
    first = await start_outlet("markers", name, sid + "-a", "left")
    second = await start_outlet("markers", name, sid + "-b", "right")
    try:
        adapter = open_adapter(f"lsl:name={name},timeout=3")
        with pytest.raises(FlightError, match=r"2 LSL streams match .*source_id") as exc:
            async with adapter:
                pass
        assert sid + "-a" in str(exc.value) and sid + "-b" in str(exc.value)
        # naming the source picks one
        adapter = open_adapter(f"lsl:name={name},source_id={sid}-b,timeout=5")
        async with adapter:
            cmds = await take(adapter, 3)
        assert {c.intent for c in cmds} == {Intent.RIGHT}
    finally:
        stop(first)
        stop(second)


async def test_stamps_off_lsls_clock_are_timed_by_arrival_and_reported():
    """Timeflux pushes epoch nanoseconds as LSL stamps: clamping that age would make every command look
    fresh (or, with scenario seconds, every one stale). The adapter says so once and times by arrival."""
    name, sid = unique()
    proc = await start_outlet("epoch-markers", name, sid, "forward")
    try:
        adapter = open_adapter(f"lsl:name={name},timeout=5")
        async with adapter:
            cmds = await take(adapter, 4)
            now = asyncio.get_running_loop().time()
        assert all(now - 1.0 < c.t_s <= now for c in cmds)  # arrival time, not 1.7e18 s of "age"
        assert [e.kind for e in adapter.events].count("clock") == 1
        assert "off LSL's clock" in next(e.detail for e in adapter.events if e.kind == "clock")
    finally:
        stop(proc)


@PULLS
async def test_a_spoofed_outlet_with_the_same_name_mid_flight_is_refused_and_moves_nothing(pull):
    """The source opened first is pinned: a second outlet named alike, started while the first is read, is
    reported and never read; when the first vanishes the newcomer is still not followed (no commands: the
    assistant flies); the pinned source restarted (same source_id) is followed again."""
    name, sid = unique()
    real = await start_outlet("markers", name, sid, "left")
    spoof = None
    loop = asyncio.get_running_loop()
    try:
        async with open_adapter(f"lsl:name={name},timeout=5,pull={pull}") as adapter:
            got: list = []

            async def pump():
                async for cmd in adapter.commands():
                    got.append((loop.time(), cmd.intent))

            task = asyncio.create_task(pump())
            try:
                await asyncio.sleep(0.5)
                assert got and {i for _, i in got} == {Intent.LEFT}
                spoof = await start_outlet("markers", name, sid + "-spoof", "right")
                for _ in range(60):  # reported while the real one is read
                    if adapter.refused_streams:
                        break
                    await asyncio.sleep(0.1)
                assert adapter.refused_streams == 1, adapter.events
                refused = [e for e in adapter.events if e.kind == "refused"]
                assert sid + "-spoof" in refused[0].detail and "no commands" in refused[0].detail
                stop(real)
                for _ in range(50):
                    if adapter.losses:
                        break
                    await asyncio.sleep(0.1)
                assert adapter.losses == 1
                t_lost = loop.time()
                await asyncio.sleep(2.5)  # the spoof alone: never followed
                assert not [i for t, i in got if t > t_lost], got[-5:]
                assert Intent.RIGHT not in {i for _, i in got}
                assert adapter.connections == 1 and not adapter.connected
                assert adapter.refused_streams == 1  # reported once, not every resolve round
                real = await start_outlet("markers", name, sid, "forward")  # the pinned source is back
                for _ in range(100):
                    if got and got[-1][1] is Intent.FORWARD:
                        break
                    await asyncio.sleep(0.1)
                assert got[-1][1] is Intent.FORWARD and adapter.connections == 2
                assert Intent.RIGHT not in {i for _, i in got}
            finally:
                task.cancel()
    finally:
        stop(real)
        if spoof is not None:
            stop(spoof)


async def test_lsl_list_shows_an_outlet_and_a_wrong_names_error_lists_it(capsys):
    from gcs.app.cli import main

    name, sid = unique()
    proc = await start_outlet("markers", name, sid, "left")
    try:
        code = await asyncio.to_thread(main, ["lsl", "list", "--wait", "2"])
        out = capsys.readouterr().out
        assert code == 0
        row = next(line for line in out.splitlines() if line.startswith(name))
        assert sid in row and "string" in row and f"--bci lsl:name={name},source_id={sid}" in row, row
        assert out.splitlines()[0].split()[:4] == ["NAME", "TYPE", "SOURCE_ID", "HOST"]
        code = await asyncio.to_thread(main, ["lsl", "list", "--wait", "2", "--json"])
        listed = {s["name"]: s for s in __import__("json").loads(capsys.readouterr().out)}
        assert code == 0 and listed[name]["source_id"] == sid and listed[name]["channel_count"] == 1
        assert listed[name]["spec"] == f"lsl:name={name},source_id={sid}"
        # a wrong name: the error says what it can see and the spec that picks it
        with pytest.raises(FlightError) as exc:
            async with open_adapter(f"lsl:name={name}-typo,timeout=1"):
                pass
        msg = str(exc.value)
        assert f"no LSL stream matching name='{name}-typo'" in msg and "visible:" in msg, msg
        assert f"--bci lsl:name={name},source_id={sid}" in msg and "\n" not in msg, msg
    finally:
        stop(proc)


def test_pull_loop_on_the_flights_own_loop_takes_samples_in_through_its_poller():
    """`brainpilot fly`'s loop (ScaledTimeLoop): pull=loop registers a poller there (not a timer), the samples
    arrive through it, and the adapter takes it away again when it closes."""
    from gcs.core import clock

    name, sid = unique()

    async def main():
        proc = await start_outlet("markers", name, sid, "up,down", period=0.02)
        try:
            loop = asyncio.get_running_loop()
            assert isinstance(loop, clock.ScaledTimeLoop)
            async with open_adapter(f"lsl:name={name},timeout=5,pull=loop") as adapter:
                cmds = await take(adapter, 5)
                puller = adapter._puller
                registered = len(loop._pollers)
            return cmds, puller, registered, len(loop._pollers)
        finally:
            stop(proc)

    cmds, puller, registered, after = clock.run(main(), 1.0)
    assert {c.intent for c in cmds} == {Intent.UP, Intent.DOWN}
    assert puller is not None and registered == 1 and after == 0
    assert puller.drains >= 1 and puller.polls >= puller.drains  # pulled when a poll found samples
    assert puller.released.is_set()
