"""The control loop stops when cancelled, even when a new sample arrives in the same loop pass.

Python 3.11's asyncio.wait_for swallows a cancellation that lands together with the awaited result; with it
the control loop went on streaming the track for 44 s after the operator's keyboard 'q' asked to land
(seen under machine load). The control task now waits with asyncio.wait and also stops by flag.
"""

from __future__ import annotations

import asyncio

from tests.support.harness import run_debug
from tests.support.mock import fly_on_mock


def test_cancel_together_with_a_fresh_sample_stops_the_control_loop():
    obs: dict = {}

    async def race(flight, vehicle):
        while not (flight.phase == "track" and flight.metrics.duration_s >= 3.0):
            await asyncio.sleep(0.05)
        task = flight.control_task
        flight.session.position_fresh.set()  # a sample is ready in this very pass ...
        task.cancel()  # ... and the loop is cancelled
        await asyncio.sleep(0.5)
        obs["stopped"] = task.done()
        obs["cancelled"] = task.cancelled()
        flight.abort.request("test over")

    result, _, _ = run_debug(lambda: fly_on_mock(dict(track="line", speed_m_s=3.0), "px4", seed=1, during=race))
    assert obs == {"stopped": True, "cancelled": True}
    assert not result.completed and result.exit_reason  # the supervisor saw the loop stop / the abort
