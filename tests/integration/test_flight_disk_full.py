"""A flight whose tlog is on a full disk flies on: one warning, the flight completes and lands."""

from __future__ import annotations

import logging
import os

import pytest

from tests.support.harness import run_debug
from tests.support.mock import fly_on_mock

pytestmark = pytest.mark.skipif(not os.path.exists("/dev/full"), reason="needs /dev/full (Linux)")


def test_a_full_disk_under_the_tlog_is_one_warning_and_the_flight_completes(caplog):
    with caplog.at_level(logging.WARNING):
        result, flight, vehicle = run_debug(
            lambda: fly_on_mock(dict(track="hover", duration_s=5.0, tlog="/dev/full"), "px4", seed=1)
        )
    assert result.completed and result.landing == "land_command", result.exit_reason
    assert not vehicle.autopilot.armed
    assert flight.link.tlog is not None and flight.link.tlog.failed is not None
    assert sum("tlog /dev/full: write failed" in r.getMessage() for r in caplog.records) == 1
