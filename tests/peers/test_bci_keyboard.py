"""Keyboard surrogate through a pty: keys → intents, terminal restored, noisy mode seeded."""

from __future__ import annotations

import asyncio
import os
import termios

import pytest

from bci_adapters.keyboard import KeyboardAdapter, split_keys
from bci_adapters.registry import open_adapter
from gcs.core.clock import run
from gcs.core.errors import UserError
from gcs.core.types import Intent
from tests.support.io import collect


@pytest.fixture
def pty():
    master, slave = os.openpty()
    try:
        yield master, slave
    finally:
        for fd in (master, slave):
            try:
                os.close(fd)
            except OSError:
                pass


async def test_keys_map_to_intents_and_terminal_is_restored(pty):
    master, slave = pty
    before = termios.tcgetattr(slave)
    assert before[3] & termios.ICANON and before[3] & termios.ECHO
    async with KeyboardAdapter(fd=slave) as kb:
        during = termios.tcgetattr(slave)
        assert not during[3] & termios.ICANON and not during[3] & termios.ECHO
        assert during[3] & termios.ISIG  # Ctrl-C still interrupts
        os.write(master, b"\x1b[A\x1b[D\x1b[C\x1b[B")  # arrows
        os.write(master, b"WaSd ?q")  # WASD (any case), space, an unmapped key, q
        os.write(master, b"\x1b[5~\x1b[6~zx")  # PgUp/PgDn, yaw
        cmds = await collect(kb, 14, 3.0)
    assert [c.intent for c in cmds] == [
        Intent.FORWARD,
        Intent.LEFT,
        Intent.RIGHT,
        Intent.HOVER,
        Intent.FORWARD,
        Intent.LEFT,
        Intent.HOVER,
        Intent.RIGHT,
        Intent.HOVER,
        Intent.LAND,
        Intent.UP,
        Intent.DOWN,
        Intent.YAW_LEFT,
        Intent.YAW_RIGHT,
    ]
    assert all(c.confidence == 1.0 and c.source == "keyboard" for c in cmds)
    assert kb.keys_ignored == 1
    assert termios.tcgetattr(slave) == before


async def test_escape_sequence_split_across_reads(pty):
    master, slave = pty
    async with KeyboardAdapter(fd=slave) as kb:
        os.write(master, b"\x1b")
        await asyncio.sleep(0.05)
        os.write(master, b"[")
        await asyncio.sleep(0.05)
        os.write(master, b"Cw")
        cmds = await collect(kb, 2, 3.0)
    assert [c.intent for c in cmds] == [Intent.RIGHT, Intent.FORWARD]


async def test_terminal_restored_after_exception(pty):
    _master, slave = pty
    before = termios.tcgetattr(slave)
    with pytest.raises(RuntimeError, match="boom"):
        async with KeyboardAdapter(fd=slave):
            assert termios.tcgetattr(slave) != before
            raise RuntimeError("boom")
    assert termios.tcgetattr(slave) == before


async def test_stream_ends_when_tty_closes(pty):
    master, slave = pty
    async with KeyboardAdapter(fd=slave) as kb:
        os.write(master, b"w")
        it = kb.commands()
        first = await asyncio.wait_for(anext(it), 3)
        os.close(master)
        rest = await asyncio.wait_for(_drain(it), 3)  # ends (EOF/EIO) instead of hanging
    assert first.intent is Intent.FORWARD and rest == []


async def _drain(it):
    return [c async for c in it]


async def test_latch_repeats_last_key(pty):
    master, slave = pty
    loop = asyncio.get_running_loop()
    async with KeyboardAdapter(fd=slave, latch=True, repeat_s=0.05) as kb:
        os.write(master, b"a")
        cmds = await collect(kb, 5, 3.0)
    assert all(c.intent is Intent.LEFT for c in cmds)
    assert cmds[-1].t_s - cmds[0].t_s >= 0.15 and cmds[-1].t_s <= loop.time()


def test_noisy_corrupts_like_a_decoder_and_is_seeded():
    def decode(seed):
        kb = KeyboardAdapter(noisy=0.3, seed=seed)
        return [kb._decode(i, 0.0) for i in [Intent.FORWARD, Intent.LEFT, Intent.RIGHT, Intent.LAND] * 300]

    a, b, c = decode(7), decode(7), decode(8)
    assert [(x.intent, x.confidence) for x in a] == [(x.intent, x.confidence) for x in b]
    assert [x.intent for x in a] != [x.intent for x in c]
    moves = [x for k, x in enumerate(a) if k % 4 != 3]
    wrong = sum(
        1 for k, x in enumerate(a) if k % 4 != 3 and x.intent != [Intent.FORWARD, Intent.LEFT, Intent.RIGHT][k % 4]
    )
    assert 0.22 < wrong / len(moves) < 0.38
    assert all(x.intent is Intent.LAND and x.confidence == 1.0 for k, x in enumerate(a) if k % 4 == 3)
    assert all(
        x.intent in (Intent.FORWARD, Intent.LEFT, Intent.RIGHT, Intent.UP, Intent.DOWN, Intent.HOVER) for x in moves
    )
    assert all(0.0 < x.confidence < 1.0 for x in moves)
    # the simulated operator's decoder model: class probabilities over the default vocabulary, argmax = decoded
    for x in moves:
        assert sum(p for _, p in x.probabilities) == pytest.approx(1.0)
        assert dict(x.probabilities)[x.intent.value] == pytest.approx(x.confidence)


def test_noisy_keys_through_pty_on_virtual_time(pty):
    master, slave = pty

    async def main():
        async with open_adapter(f"keyboard:noisy=1,seed=3,tty={os.ttyname(slave)}") as kb:
            os.write(master, b"w" * 20 + b"q")
            # no asyncio timeout here: on virtual time it would fire at once while the pty is still
            # delivering; with no timer pending the loop blocks on real I/O (pytest-timeout guards the test)
            out = []
            async for cmd in kb.commands():
                out.append(cmd)
                if len(out) == 21:
                    return out

    cmds = run(main(), float("inf"))
    assert all(c.intent is not Intent.FORWARD for c in cmds[:20])
    assert cmds[-1].intent is Intent.LAND


def test_split_keys_keeps_incomplete_tail():
    assert split_keys(b"a\x1b[") == ([b"a"], b"\x1b[")
    assert split_keys(b"\x1b[A\x1bOBz") == ([b"\x1b[A", b"\x1bOB", b"z"], b"")
    assert split_keys(b"\x1bx") == ([b"x"], b"")


@pytest.mark.parametrize(
    "spec, msg",
    [("keyboard:noisy=2", "noisy"), ("keyboard:tty=/nonexistent/tty", "tty"), ("keyboard:speed=3", "speed")],
)
def test_bad_keyboard_specs_are_user_errors_naming_the_option(spec, msg):
    with pytest.raises(UserError, match=msg):
        open_adapter(spec)


def test_keyboard_without_a_terminal_is_a_user_error(monkeypatch):
    import io

    monkeypatch.setattr("sys.stdin", io.StringIO("w\n"))
    with pytest.raises(UserError, match="not a terminal"):
        open_adapter("keyboard")
