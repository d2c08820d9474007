"""Keyboard surrogate operator: keys in a plain terminal → commands. No root, no display, no global hooks.

Spec: `keyboard[:noisy=P][,seed=N][,latch][,repeat=S][,tty=PATH]`.

Keys (case-insensitive):  ↑ / w forward · ← / a left · → / d right · ↓ / s / space hover ·
r / PgUp up · f / PgDn down · z / , yaw left · x / . yaw right · q land.
Stop buttons (outside the key map, so no BCI key ever collides with them; they are not commands, they go to
the flight's stop handler, the AdapterContext's `extra["stop_button"]`): e e-stop (brake to a hover, then
land) · k twice within 1 s kill (force disarm: the vehicle falls). A single k only warns. With `stop_only`
the adapter reads only the stop keys and yields no command (the live status panel's stop buttons, when the
BCI is not this keyboard).

Owns the terminal while open: cbreak mode (no echo, no line buffering, Ctrl-C still interrupts) on the
tty, read without blocking through `loop.add_reader` (no thread), and the saved attributes restored on exit,
also after an exception (plus an atexit fallback). Each key press is one command with confidence 1; with
`latch` the last command is repeated every `repeat` s (default 0.25) so it never goes stale.
`noisy=P` passes movement keys through the simulated operator's decoder model
(`bci_adapters.sim_operator.SimOperator.decode` with accuracy 1 - P, seeded by `seed`): wrong classes,
overlapping confidences and class probabilities as a real decoder gives; hover, land and keys outside the
default vocabulary are never corrupted.
"""

from __future__ import annotations

import asyncio
import atexit
import logging
import math
import os
import random
import sys
import termios
import tty
from collections.abc import AsyncIterator, Callable
from typing import TYPE_CHECKING, Literal, Self

from gcs.core.errors import UserError
from gcs.core.types import DEFAULT_VOCABULARY, BciCommand, Intent

from .base import AdapterContext, parse_kv

if TYPE_CHECKING:
    from .sim_operator import SimOperator

log = logging.getLogger(__name__)

KEYMAP: dict[bytes, Intent] = {
    b"\x1b[A": Intent.FORWARD,
    b"\x1bOA": Intent.FORWARD,
    b"w": Intent.FORWARD,
    b"\x1b[D": Intent.LEFT,
    b"\x1bOD": Intent.LEFT,
    b"a": Intent.LEFT,
    b"\x1b[C": Intent.RIGHT,
    b"\x1bOC": Intent.RIGHT,
    b"d": Intent.RIGHT,
    b"\x1b[B": Intent.HOVER,
    b"\x1bOB": Intent.HOVER,
    b"s": Intent.HOVER,
    b" ": Intent.HOVER,
    b"r": Intent.UP,
    b"\x1b[5~": Intent.UP,
    b"f": Intent.DOWN,
    b"\x1b[6~": Intent.DOWN,
    b"z": Intent.YAW_LEFT,
    b",": Intent.YAW_LEFT,
    b"x": Intent.YAW_RIGHT,
    b".": Intent.YAW_RIGHT,
    b"q": Intent.LAND,
}
NEVER_CORRUPTED = frozenset({Intent.HOVER, Intent.LAND})
ESTOP_KEY = b"e"  # e-stop: one press (brake to a hover, then land)
KILL_KEY = b"k"  # kill: two presses within KILL_DOUBLE_PRESS_S
KILL_DOUBLE_PRESS_S = 1.0
STOP_KEYS = {ESTOP_KEY: "estop", KILL_KEY: "kill"}


def split_keys(buf: bytes) -> tuple[list[bytes], bytes]:
    """Split terminal input into key tokens; returns (tokens, incomplete tail to keep for the next read)."""
    keys: list[bytes] = []
    i = 0
    while i < len(buf):
        b = buf[i : i + 1]
        if b != b"\x1b":
            keys.append(b.lower())
            i += 1
            continue
        if i + 1 >= len(buf):
            return keys, buf[i:]  # lone ESC so far: wait for the rest
        intro = buf[i + 1 : i + 2]
        if intro not in (b"[", b"O"):
            i += 1  # bare ESC key: ignore it
            continue
        j = i + 2
        while j < len(buf) and not (0x40 <= buf[j] <= 0x7E):
            j += 1
        if j >= len(buf):
            return keys, buf[i:]  # incomplete escape sequence
        keys.append(buf[i : j + 1])
        i = j + 1
    return keys, b""


class KeyboardAdapter:
    """Commands from key presses on a terminal (see module docstring)."""

    name = "keyboard"

    def __init__(
        self,
        fd: int | None = None,
        *,
        noisy: float = 0.0,
        seed: int = 0,
        latch: bool = False,
        repeat_s: float = 0.25,
        tty_path: str | None = None,
        stop_button: Callable[[str, str], None] | None = None,
        stop_only: bool = False,
        source: str | None = None,
    ) -> None:
        self._fd_arg = fd
        self.stop_button = stop_button  # (button "estop" | "kill", source): the flight's `Abort.press`
        self.stop_only = stop_only  # only the stop keys (the live status panel's): no commands at all
        self.source = source or self.name  # who pressed, as the flight logs it
        self._kill_armed_at: float | None = None
        self.tty_path = tty_path
        self.noisy = float(noisy)
        self.seed = int(seed)
        self.rng = random.Random(seed)
        self._presses = 0
        self._sim: SimOperator | Literal[False] | None = None  # False: sim_operator unavailable
        self.latch = latch
        self.repeat_s = float(repeat_s)
        self.keys_pressed = 0
        self.keys_ignored = 0
        self.corrupted = 0
        self.fd: int | None = None
        self._owned_fd = False
        self._saved: list | None = None
        self._queue: asyncio.Queue[BciCommand | None] | None = None
        self._tail = b""
        self._loop: asyncio.AbstractEventLoop | None = None

    @classmethod
    def from_spec(cls, args: str, context: AdapterContext | None = None) -> Self:
        def prob(text: str) -> float:
            x = float(text)
            if not (math.isfinite(x) and 0.0 <= x <= 1.0):
                raise ValueError("expected a probability in [0, 1]")
            return x

        def positive(text: str) -> float:
            x = float(text)
            if not (math.isfinite(x) and x > 0):
                raise ValueError("expected a number > 0")
            return x

        opts = parse_kv(
            args, "keyboard", {"noisy": prob, "seed": int, "repeat": positive, "tty": str}, flags=frozenset({"latch"})
        )
        path = opts.get("tty")
        if path is None and not (sys.stdin is not None and sys.stdin.isatty()):
            raise UserError("--bci keyboard: stdin is not a terminal (run in a terminal, or give tty=PATH)")
        if path is not None and not os.path.exists(path):
            raise UserError(f"--bci keyboard: tty {path!r} does not exist")
        return cls(
            noisy=opts.get("noisy", 0.0),
            seed=opts.get("seed", 0),
            latch=opts.get("latch", False),
            repeat_s=opts.get("repeat", 0.25),
            tty_path=path,
            stop_button=context.extra.get("stop_button") if context is not None else None,
        )

    # -- terminal ----------------------------------------------------------------------------------
    async def __aenter__(self) -> Self:
        self._loop = asyncio.get_running_loop()
        if self._fd_arg is not None:
            self.fd = self._fd_arg
        elif self.tty_path is not None:
            self.fd = os.open(self.tty_path, os.O_RDWR | os.O_NOCTTY)
            self._owned_fd = True
        else:
            self.fd = sys.stdin.fileno()
        if not os.isatty(self.fd):
            self._close_fd()
            raise UserError("--bci keyboard: input is not a terminal")
        self._saved = termios.tcgetattr(self.fd)
        atexit.register(self._restore)
        try:
            tty.setcbreak(self.fd, termios.TCSANOW)
            self._queue = asyncio.Queue()
            self._loop.add_reader(self.fd, self._on_readable)
        except BaseException:
            self._restore()
            raise
        return self

    async def __aexit__(self, *exc: object) -> None:
        self._restore()
        if self._queue is not None:
            self._queue.put_nowait(None)

    def _restore(self) -> None:
        """Give the terminal back exactly as it was (idempotent)."""
        fd = self.fd
        if fd is None:
            return
        if self._loop is not None and not self._loop.is_closed():
            try:
                self._loop.remove_reader(fd)
            except (ValueError, OSError):
                pass
        if self._saved is not None:
            try:
                termios.tcsetattr(fd, termios.TCSADRAIN, self._saved)
            except termios.error:
                pass
            self._saved = None
        atexit.unregister(self._restore)
        self._close_fd()

    def _close_fd(self) -> None:
        if self._owned_fd and self.fd is not None:
            os.close(self.fd)
        self._owned_fd = False
        self.fd = None

    def _on_readable(self) -> None:
        assert self.fd is not None and self._queue is not None and self._loop is not None
        try:
            data = os.read(self.fd, 1024)
        except BlockingIOError:
            return
        except OSError:
            data = b""  # EIO: the pty master closed; anything else: tty gone
        if not data:
            self._loop.remove_reader(self.fd)
            self._queue.put_nowait(None)
            return
        keys, self._tail = split_keys(self._tail + data)
        now = self._loop.time()
        for key in keys:
            if key in STOP_KEYS and self.stop_button is not None:
                self._on_stop_key(key, now)
                continue
            intent = None if self.stop_only else KEYMAP.get(key)
            if intent is None:
                self.keys_ignored += 1
                continue
            self.keys_pressed += 1
            self._queue.put_nowait(self._decode(intent, now))

    def _on_stop_key(self, key: bytes, now: float) -> None:
        assert self.stop_button is not None
        if key == ESTOP_KEY:
            self.stop_button("estop", self.source)
        elif self._kill_armed_at is not None and now - self._kill_armed_at <= KILL_DOUBLE_PRESS_S:
            self._kill_armed_at = None
            self.stop_button("kill", self.source)
        else:
            self._kill_armed_at = now
            log.warning("kill: press K again within %g s to force-disarm (the vehicle falls)", KILL_DOUBLE_PRESS_S)

    def _decode(self, intent: Intent, now: float) -> BciCommand:
        """The command a key produces, passed through the decoder model when noisy."""
        confidence, probs = 1.0, None
        if self.noisy > 0 and intent not in NEVER_CORRUPTED and intent in DEFAULT_VOCABULARY:
            self._presses += 1
            decoder = self._decoder()
            if decoder is not None:
                decoded, correct, confidence, probs = decoder.decode(self._presses, intent)
            else:  # sim_operator unavailable: uniform confusion, same shape
                correct = self.rng.random() >= self.noisy
                decoded = intent if correct else self.rng.choice([i for i in DEFAULT_VOCABULARY if i != intent])
                confidence = self.rng.uniform(0.6, 0.95) if correct else self.rng.uniform(0.35, 0.7)
            if decoded != intent:
                self.corrupted += 1
            intent = decoded
        return BciCommand(
            t_s=now, intent=intent, confidence=confidence, source=self.name, label=intent.value, probabilities=probs
        )

    def _decoder(self) -> SimOperator | None:
        if self._sim is None:
            try:
                from .sim_operator import OperatorConfig, SimOperator
            except ImportError:
                self._sim = False
            else:
                self._sim = SimOperator(
                    OperatorConfig(accuracy=1.0 - self.noisy, seed=self.seed, vocabulary=DEFAULT_VOCABULARY)
                )
        return self._sim or None

    async def commands(self) -> AsyncIterator[BciCommand]:
        assert self._queue is not None and self._loop is not None, "use 'async with adapter' first"
        last: BciCommand | None = None
        while True:
            if self.latch and last is not None and last.intent is not Intent.LAND:
                try:
                    async with asyncio.timeout(self.repeat_s):
                        cmd = await self._queue.get()
                except TimeoutError:
                    last = BciCommand(
                        t_s=self._loop.time(),
                        intent=last.intent,
                        confidence=last.confidence,
                        source=self.name,
                        label=last.label,
                    )
                    yield last
                    continue
            else:
                cmd = await self._queue.get()
            if cmd is None:
                return
            last = cmd
            yield cmd
