"""tests.support.procs.load_scaled: a subprocess test's hang guard stretches with the machine's load, capped."""

from __future__ import annotations

import os

import pytest

from tests.support import procs


@pytest.mark.parametrize(
    "load,cpus,expected",
    [(0.3, 2, 30.0), (2.0, 2, 30.0), (5.0, 2, 75.0), (17.0, 2, 240.0), (40.0, 2, 240.0), (12.0, 8, 45.0)],
)
def test_the_limit_stretches_with_load_per_cpu_at_least_1x_at_most_8x(monkeypatch, load, cpus, expected):
    monkeypatch.setattr(os, "getloadavg", lambda: (load, load, load))
    monkeypatch.setattr(os, "cpu_count", lambda: cpus)
    assert procs.load_scaled(30.0) == pytest.approx(expected)


def test_without_a_load_average_the_limit_is_as_given(monkeypatch):
    def unavailable() -> tuple[float, float, float]:
        raise OSError("no load average")

    monkeypatch.setattr(os, "getloadavg", unavailable)
    assert procs.load_scaled(30.0) == 30.0
