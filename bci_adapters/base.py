"""The adapter contract: every BCI source is an async context manager yielding `BciCommand`s.

An adapter class registered in the entry-point group `brainpilot.bci_adapters` under its spec name
provides:

    class MyAdapter:
        name = "mine"
        @classmethod
        def from_spec(cls, args: str, context: AdapterContext) -> "MyAdapter": ...
            # parse "k=v,k2=v2" (the part after "mine:"); raise gcs.core.errors.UserError on bad input
        async def __aenter__(self) -> "MyAdapter": ...   # open devices/streams here, never in __init__
        async def __aexit__(self, *exc) -> None: ...
        def commands(self) -> AsyncIterator[BciCommand]: ...  # ends when the source ends

Commands carry `t_s` on the session clock (`loop.time()`). Adapters never block the event loop:
blocking libraries run in one thread that hands data in with `loop.call_soon_threadsafe`.

Optional, for latency (`bci_adapters.lsl` has it): `deliver_to(receiver)` — from then on call
`receiver(cmd)` on the loop with each command, in the callback that made it, instead of queueing it for
`commands()` (hand over what is queued first, in order; `None` goes back to the queue). `commands()` must
still end when the source ends. The flight's BCI pump uses it when present.
"""

from __future__ import annotations

import asyncio
from collections.abc import AsyncIterator, Callable
from dataclasses import dataclass, field
from typing import Any, Protocol, Self

from gcs.core.types import BciCommand, VehicleState

from .hygiene import DROPPED, CommandLog


@dataclass
class AdapterContext:
    """What the session offers adapters. Most adapters ignore it; the simulated operator watches."""

    state: Callable[[], VehicleState | None] = lambda: None  # latest vehicle state
    track: Any = None  # controllers.trajectory track, if flying one
    cruise_speed_m_s: float = 3.0
    altitude_m: float = 5.0
    extra: dict[str, Any] = field(default_factory=dict)


class BciAdapter(Protocol):
    name: str

    @classmethod
    def from_spec(cls, args: str, context: AdapterContext) -> Self: ...

    async def __aenter__(self) -> Self: ...

    async def __aexit__(self, *exc: object) -> None: ...

    def commands(self) -> AsyncIterator[BciCommand]: ...


async def drain(queue: asyncio.Queue[BciCommand | None]) -> AsyncIterator[BciCommand]:
    """Yield commands a thread-edge adapter put on `queue` until it puts None (the source ended)."""
    while True:
        cmd = await queue.get()
        if cmd is None:
            return
        yield cmd


def put_dropping_oldest(
    queue: asyncio.Queue[BciCommand | None], cmd: BciCommand, log: CommandLog, now_s: float
) -> bool:
    """Put `cmd` on a thread-edge adapter's bounded `queue`; when it is full, drop the oldest first and `log` it
    (dropped, queue_overflow, with `cmd`'s source and label). True if one was dropped."""
    full = queue.full()
    if full:
        queue.get_nowait()
        log.record(now_s, DROPPED, "queue_overflow", source=cmd.source, label=cmd.label)
    queue.put_nowait(cmd)
    return full


def parse_kv(
    args: str, spec_name: str, allowed: dict[str, Callable[[str], Any]], flags: frozenset[str] = frozenset()
) -> dict[str, Any]:
    """Parse "k=v,k2=v2,flag" against `allowed` converters; one-line UserError naming the bad field."""
    from gcs.core.errors import UserError

    out: dict[str, Any] = {}
    if not args:
        return out
    for part in args.split(","):
        part = part.strip()
        if not part:
            continue
        if "=" not in part:
            if part in flags:
                out[part] = True
                continue
            raise UserError(f"--bci {spec_name}: expected key=value, got {part!r}")
        key, value = part.split("=", 1)
        key = key.strip()
        if key not in allowed:
            known = ", ".join(sorted([*allowed, *flags]))
            raise UserError(f"--bci {spec_name}: unknown field {key!r} (known: {known})")
        try:
            out[key] = allowed[key](value.strip())
        except (ValueError, TypeError) as exc:
            raise UserError(f"--bci {spec_name}: bad value for {key}: {value!r} ({exc})") from None
    return out
