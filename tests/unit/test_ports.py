"""The suite's free ports: per-worker slices below the ephemeral range, never handed out twice."""

from __future__ import annotations

import itertools
import socket

from tests.support import ports
from tests.support.ports import free_port, worker_slice


def test_worker_slices_are_disjoint_and_cover_the_range() -> None:
    slices = [worker_slice(f"gw{i}", "3", 20_000, 32_000) for i in range(3)]
    assert [len(s) for s in slices] == [4_000] * 3
    assert set(slices[0]).isdisjoint(slices[1]) and set(slices[1]).isdisjoint(slices[2])
    assert slices[0].start == 20_000 and slices[2].stop == 32_000


def test_a_serial_run_owns_the_whole_range() -> None:
    assert worker_slice(None, None, 20_000, 32_000) == range(20_000, 32_000)
    assert worker_slice("master", "x", 20_000, 32_000) == range(20_000, 32_000)


def test_ports_are_distinct_below_the_ephemeral_range_and_bindable() -> None:
    got = [free_port() for _ in range(50)] + [free_port(socket.SOCK_STREAM) for _ in range(50)]
    assert len(set(got)) == len(got)
    assert all(ports.LOWEST <= p < ports._ephemeral_low() for p in got)
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:
        s.bind(("127.0.0.1", got[0]))


def test_a_port_held_elsewhere_is_skipped(monkeypatch) -> None:
    held = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    held.bind(("127.0.0.1", 0))
    try:
        taken = held.getsockname()[1]
        monkeypatch.setattr(ports, "_next", itertools.chain([taken, taken], ports._candidates()))
        assert free_port() != taken
    finally:
        held.close()
