"""The in-process mock flight, set up and torn down in one line: a loopback pair, a `MockVehicle` on one end,
and (optionally) our `MavlinkLink` + `VehicleSession` with their tasks on the other.

```python
async with mock_link("ardupilot", seed=2) as (gcs_end, vehicle):       # the mock alone
    peer = GcsPeer.on_loopback(gcs_end)                                  # (tests.support.peer)
    ...

async with session_on_mock("px4", seed=7, boot_to_armable_s=0.2) as rig:  # the mock + our session
    await rig.session.wait_heartbeat(5.0)
    rig.vehicle.outage(3.0)
    events = rig.events()                                                # (kind, t_s, text), collected

async with session_on(fake_end) as rig:                                  # our session on any transport
    ...
```
Everything is stopped in reverse order on exit, also when the test fails: the mock first, then every task the
rig started (`rig.spawn(coro)`), then the session and the link. Run these on `gcs.core.clock.run(...,
float("inf"))` (or `tests.support.harness.run_debug`) so simulated seconds cost no wall time.

`seed` defaults to 0, `MockVehicle`'s own default; the other keywords go to `MockVehicle` unchanged.
"""

from __future__ import annotations

import asyncio
from collections.abc import AsyncIterator, Coroutine
from contextlib import AsyncExitStack, asynccontextmanager
from dataclasses import dataclass, field
from typing import Any

from gcs.core.loopback import LoopbackEnd, loopback_pair
from gcs.link.mavlink_link import MavlinkLink
from gcs.vehicle.session import SessionConfig, VehicleSession
from sitl_mock.runner import MockVehicle
from tests.support import AUTOPILOTS  # noqa: F401  (re-exported)


@asynccontextmanager
async def mock_link(
    autopilot: str = "px4", seed: int = 0, **mock_kwargs: Any
) -> AsyncIterator[tuple[LoopbackEnd, MockVehicle]]:
    """A running `MockVehicle(autopilot, seed=seed, **mock_kwargs)` on one end of a fresh loopback pair;
    yields `(gcs_end, vehicle)`. Talk MAVLink on `gcs_end`; the vehicle's own end is `gcs_end.peer`."""
    gcs_end, vehicle_end = loopback_pair()
    async with MockVehicle(autopilot, [vehicle_end], seed=seed, **mock_kwargs) as vehicle:
        yield gcs_end, vehicle


@dataclass
class SessionRig:
    """Our link + session on one end of a link (and the mock on the other, for `session_on_mock`)."""

    link: MavlinkLink
    session: VehicleSession
    gcs_end: LoopbackEnd | None = None
    vehicle_end: LoopbackEnd | None = None
    vehicle: MockVehicle | None = None
    autopilot: str | None = None
    mock_kwargs: dict[str, Any] = field(default_factory=dict)
    tasks: list[asyncio.Task] = field(default_factory=list)

    def spawn(self, coro: Coroutine[Any, Any, Any]) -> asyncio.Task:
        """A task that lives until the rig closes (cancelled before the session and the link close)."""
        task = asyncio.create_task(coro)
        self.tasks.append(task)
        return task

    def events(self, maxsize: int = 64) -> list[tuple[str, float, str]]:
        """A list that collects every session event as `(kind, t_s, text)` from now on."""
        out: list[tuple[str, float, str]] = []

        async def watch() -> None:
            async for ev in self.session.events.subscribe(maxsize=maxsize):
                out.append((ev.kind, ev.t_s, ev.text))

        self.spawn(watch())
        return out

    def mock(self, **overrides: Any) -> MockVehicle:
        """A new, not yet started `MockVehicle` on the vehicle end (the rig's autopilot, seed and keywords,
        updated by `overrides`): `async with rig.mock(seed=4) as vehicle:`, e.g. an autopilot that reboots."""
        if self.vehicle_end is None:
            raise RuntimeError("this rig has no vehicle end (made by session_on, not session_on_mock)")
        kwargs = {**self.mock_kwargs, **overrides}
        autopilot = kwargs.pop("autopilot", self.autopilot)
        return MockVehicle(autopilot, [self.vehicle_end], **kwargs)


@asynccontextmanager
async def session_on(
    transport: Any, config: SessionConfig | None = None, **link_kwargs: Any
) -> AsyncIterator[SessionRig]:
    """`MavlinkLink(transport, **link_kwargs)` opened, a `VehicleSession(link, config)` on it, both run as tasks;
    yields a `SessionRig`. `transport` is anything `MavlinkLink` takes: a URL, a `LoopbackEnd`, a Transport."""
    link = MavlinkLink(transport, **link_kwargs)
    session = VehicleSession(link, config)
    await link.open()
    rig = SessionRig(link, session, gcs_end=transport if isinstance(transport, LoopbackEnd) else None)
    rig.spawn(link.run())
    rig.spawn(session.run())
    try:
        yield rig
    finally:
        for t in rig.tasks:
            t.cancel()
        await asyncio.gather(*rig.tasks, return_exceptions=True)
        session.close()
        link.close()


@asynccontextmanager
async def session_on_mock(
    autopilot: str = "px4",
    seed: int = 0,
    *,
    config: SessionConfig | None = None,
    start_mock: bool = True,
    link_kwargs: dict[str, Any] | None = None,
    **mock_kwargs: Any,
) -> AsyncIterator[SessionRig]:
    """A loopback pair; our session on the GCS end (`session_on`), then a running `MockVehicle(autopilot,
    seed=seed, **mock_kwargs)` on the other: `rig.vehicle`. With `start_mock=False` no mock runs yet (start
    one with `async with rig.mock() as vehicle:`), for tests that put something on the link before the
    autopilot boots. The session has not necessarily heard a heartbeat yet: `await
    rig.session.wait_heartbeat(5.0)`."""
    gcs_end, vehicle_end = loopback_pair()
    async with session_on(gcs_end, config, **(link_kwargs or {})) as rig, AsyncExitStack() as stack:
        rig.vehicle_end = vehicle_end
        rig.autopilot = autopilot
        rig.mock_kwargs = dict(seed=seed, **mock_kwargs)
        if start_mock:
            rig.vehicle = await stack.enter_async_context(rig.mock())
        yield rig
