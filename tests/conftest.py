"""Shared fixtures. Tests talk only to loopback, on free ports, and end every process they start.

Fixtures
- `udp_port`, `tcp_port`: a free 127.0.0.1 port (tests.support.ports.free_port).
- `autopilot`: "px4" then "ardupilot" — a test that takes it runs once on each mock personality
  (`test_x[px4]`, `test_x[ardupilot]`). An explicit `@pytest.mark.parametrize("autopilot", [...])` overrides it.
- `processes`: a `tests.support.procs.Processes`; every process started through it (`.popen(args, ...)`,
  `.sim(*sim_args)` for a started `SimProcess`, `.adopt(proc)`) is terminated, killed if need be, and reaped
  at teardown. For a `with` block: `tests.support.procs.spawned(args, ...)`.

In-process mock flights are context managers rather than fixtures (they run inside the test's event loop,
usually a virtual-time one): `tests.support.mock.mock_link`, `session_on_mock`, `session_on`, and
`tests.support.fakes.fake_link` for the scripted FakeVehicle; a plain MAVLink client for the mock is
`tests.support.peer.GcsPeer`. See tests/support/__init__.py.

Parallel runs: `make test` runs on two pytest-xdist workers (`-n 2 --dist loadgroup`), so a test may share the
machine with any other and must not share state with it: free ports, unique LSL stream names and zenoh keys,
tmp dirs. A module whose tests share a module-scoped fixture (one flight, one build) marks itself
`pytestmark = pytest.mark.xdist_group("NAME")`: one worker runs all of it, and the fixture runs once. Every other
test under tests/peers/ (flights against `brainpilot sim` and the CLI in other processes, paced by the wall clock)
is in the group "peers" (`pytest_collection_modifyitems` below): one worker flies them one after another, as a
serial run does, while the other runs the in-process (virtual-time) tests; xdist schedules the largest group first.

Markers
- `@pytest.mark.slow`: long closed-loop flights.
- `@pytest.mark.needs("lsl" | "zenoh" | "rerun" | "matplotlib" | "rich" | "mavsdk" | "skfuzzy", ...)`: skipped
  only when that optional dependency is not installed, the reason naming its pip extra
  (tests/support/extras.py). Use it instead of a module-level `pytest.importorskip`.
"""

from __future__ import annotations

import socket
from collections.abc import Iterator
from pathlib import Path
from typing import TYPE_CHECKING

import pytest

from tests.support import AUTOPILOTS
from tests.support.extras import missing
from tests.support.ports import free_port

if TYPE_CHECKING:
    from tests.support.procs import Processes


PEERS = Path(__file__).resolve().parent / "peers"


def pytest_collection_modifyitems(config: pytest.Config, items: list[pytest.Item]) -> None:
    for item in items:
        if item.path.is_relative_to(PEERS) and item.get_closest_marker("xdist_group") is None:
            item.add_marker(pytest.mark.xdist_group("peers"))  # wall-clock flights: never two at once (xdist)
        names = tuple(name for mark in item.iter_markers("needs") for name in mark.args)
        if not names:
            continue
        try:
            reason = missing(names)
        except ValueError as exc:
            raise pytest.UsageError(f"{item.nodeid}: {exc}") from None
        if reason is not None:
            item.add_marker(pytest.mark.skip(reason=reason))


@pytest.fixture
def udp_port() -> int:
    return free_port(socket.SOCK_DGRAM)


@pytest.fixture
def tcp_port() -> int:
    return free_port(socket.SOCK_STREAM)


@pytest.fixture(params=AUTOPILOTS)
def autopilot(request: pytest.FixtureRequest) -> str:
    """The mock personality, "px4" or "ardupilot": the test runs on both."""
    return request.param


@pytest.fixture
def processes() -> Iterator[Processes]:
    # imported here: collecting the tests must not need sitl_mock
    from tests.support.procs import Processes

    procs = Processes()
    try:
        yield procs
    finally:
        procs.close()
