"""The in-process mock flight, set up and torn down in one line: a loopback pair, a `MockVehicle` on one end,
and (optionally) our `MavlinkLink` + `VehicleSession` with their tasks, or a whole flight, on the other.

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

result, flight, vehicle = await fly_on_mock(dict(track="line", speed_m_s=4.0), "ardupilot", seed=1)  # a flight
```
Everything is stopped in reverse order on exit, also when the test fails: the mock first, then every task the
rig started (`rig.spawn(coro)`), then the session and the link. Run these on `gcs.core.clock.run(...,
float("inf"))` (or `tests.support.harness.run_debug`) so simulated seconds cost no wall time.

`seed` defaults to 0, `MockVehicle`'s own default; the other keywords go to `MockVehicle` unchanged.
"""

from __future__ import annotations

import asyncio
from collections.abc import AsyncIterator, Awaitable, Callable, Coroutine, Mapping, Sequence
from contextlib import AsyncExitStack, asynccontextmanager
from dataclasses import dataclass, field
from typing import Any

from gcs.core.loopback import LoopbackEnd, loopback_pair
from gcs.flight.build import BciSpec, SharedControlSpec, build_flight
from gcs.flight.control import FlightController
from gcs.flight.flight import FeedTask, Flight, FlightConfig
from gcs.flight.metrics import FlightResult
from gcs.link.mavlink_link import MavlinkLink
from gcs.vehicle.session import SessionConfig, VehicleSession
from sitl_mock.runner import MockVehicle
from tests.support import AUTOPILOTS  # noqa: F401  (re-exported)


@asynccontextmanager
async def mock_link(
    autopilot: str = "px4", seed: int = 0, *, vehicle_end: LoopbackEnd | None = None, **mock_kwargs: Any
) -> AsyncIterator[tuple[LoopbackEnd, MockVehicle]]:
    """A running `MockVehicle(autopilot, seed=seed, **mock_kwargs)` on one end of a fresh loopback pair;
    yields `(gcs_end, vehicle)`. Talk MAVLink on `gcs_end`; the vehicle's own end is `gcs_end.peer`.
    `vehicle_end`: run it on that end of an existing pair instead (`gcs_end.peer` of an earlier `mock_link`:
    the autopilot after a reboot, once the first one has stopped); `gcs_end` is then `vehicle_end.peer`."""
    if vehicle_end is None:
        gcs_end, vehicle_end = loopback_pair()
    elif vehicle_end.peer is None:
        raise ValueError("vehicle_end must be one end of a loopback pair")
    else:
        gcs_end = vehicle_end.peer
    async with MockVehicle(autopilot, [vehicle_end], seed=seed, **mock_kwargs) as vehicle:
        yield gcs_end, vehicle


async def fly_on_mock(
    config_kwargs: Mapping[str, Any] | None = None,
    autopilot: str = "px4",
    seed: int = 0,
    *,
    control: SharedControlSpec | FlightController | None = None,
    bci: BciSpec | None = None,
    tasks: Sequence[FeedTask] = (),
    during: Callable[[Flight, MockVehicle], Awaitable[None]] | None = None,
    params: Mapping[str, float] | None = None,
    **mock_kwargs: Any,
) -> tuple[FlightResult, Flight, MockVehicle]:
    """One whole flight against the mock: `build_flight(FlightConfig(connect=gcs_end, **config_kwargs),
    control, bci=bci, tasks=tasks)` run to its end on `mock_link(autopilot, seed, **mock_kwargs)`; returns
    `(result, flight, vehicle)` (the mock stopped by then, its state as the flight left it).

    `params`: set on the mock (`vehicle.params.set`) before the flight is built. `during(flight, vehicle)`: one
    more flight task after `tasks`, for a test that acts on the flight or the vehicle while it flies; once it
    returns, its task waits until the flight cancels its tasks at the end."""
    async with mock_link(autopilot, seed, **mock_kwargs) as (gcs_end, vehicle):
        for name, value in (params or {}).items():
            vehicle.params.set(name, value)
        flight_tasks = list(tasks)
        if during is not None:
            act = during

            async def during_task(feed: Any) -> None:
                await act(flight, vehicle)
                await asyncio.Event().wait()  # until the flight cancels its tasks

            flight_tasks.append(during_task)
        config = FlightConfig(connect=gcs_end, **dict(config_kwargs or {}))
        flight = build_flight(config, control, bci=bci, tasks=flight_tasks)
        return await flight.run(), flight, vehicle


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


def bare_feed(info: Any) -> Any:
    """A `FlightFeed` with fresh topics and no flight behind it: a test publishes on it as a flight would, and
    a sink under test reads it."""
    from gcs.core.topic import Topic
    from gcs.flight.topics import FlightFeed

    names = ("vehicle", "events", "phase", "reference", "tracking", "control", "authority", "setpoint", "bci")
    return FlightFeed(info, **{name: Topic(name) for name in names})
