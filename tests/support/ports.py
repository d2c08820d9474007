"""Free loopback ports for tests.

Owns: handing each test a port on 127.0.0.1 that nothing holds and that no other test of this run was given.
Must not: bind anything beyond the check, or use the kernel's ephemeral range.

A port bound to 0 and released can be handed out again: to the other xdist worker's next `bind(0)`, or to an
outgoing connection (liblsl's, a MAVSDK client's) before the process the test starts binds it. So ports come
from below the ephemeral range (`/proc/sys/net/ipv4/ip_local_port_range`), from a slice of it that belongs to
this xdist worker alone, each one at most once per run, and only after a bind on it succeeds. The slice starts
at a random offset, so runs of the suite in other checkouts at the same time rarely walk the same ports.
"""

from __future__ import annotations

import os
import random
import socket
from collections.abc import Iterator
from pathlib import Path

LOWEST = 20_000  # above liblsl's service ports (16572-16604) and the usual well-known ones


def _ephemeral_low() -> int:
    try:
        return int(Path("/proc/sys/net/ipv4/ip_local_port_range").read_text().split()[0])
    except (OSError, ValueError, IndexError):
        return 32_768  # IANA's dynamic range starts at 49152; Linux's default at 32768


def worker_slice(worker: str | None, count: str | None, low: int, high: int) -> range:
    """The ports of one xdist worker (`gw3` of 4): one of `count` equal slices of `[low, high)`."""
    n = max(1, int(count)) if count and count.isdigit() else 1
    i = int(worker[2:]) if worker and worker.startswith("gw") and worker[2:].isdigit() else 0
    size = (high - low) // n
    return range(low + (i % n) * size, low + (i % n + 1) * size)


def _candidates() -> Iterator[int]:
    ports = worker_slice(
        os.environ.get("PYTEST_XDIST_WORKER"),
        os.environ.get("PYTEST_XDIST_WORKER_COUNT"),
        LOWEST,
        max(LOWEST + 1_000, min(_ephemeral_low(), 32_768)),
    )
    start = random.randrange(len(ports))
    while True:  # each port once, then round again (a long run): the bind check still guards
        yield from ports[start:]
        yield from ports[:start]
        start = 0


_next = _candidates()


def free_port(kind: int = socket.SOCK_DGRAM) -> int:
    """A port on 127.0.0.1 that binds now, for `kind`, and that no other test of this run was given."""
    for _ in range(2_000):
        port = next(_next)
        with socket.socket(socket.AF_INET, kind) as s:
            try:
                s.bind(("127.0.0.1", port))
            except OSError:
                continue
            return port
    raise RuntimeError("no free loopback port below the ephemeral range")
