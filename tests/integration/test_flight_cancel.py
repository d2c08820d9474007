"""The control loop stops when cancelled, even when a new sample arrives in the same loop pass.

Python 3.11's asyncio.wait_for swallows a cancellation that lands together with the awaited result; with it
the control loop went on streaming the track for 44 s after the operator's keyboard 'q' asked to land
(seen under machine load). The control task now waits with asyncio.wait and also stops by flag.
"""

from __future__ import annotations

import asyncio

from gcs.core.loopback import loopback_pair
from gcs.flight.build import build_flight
from gcs.flight.flight import FlightConfig
from sitl_mock.runner import MockVehicle
from tests.support.harness import run_debug


def test_cancel_together_with_a_fresh_sample_stops_the_control_loop():
    obs: dict = {}

    async def main():
        a, b = loopback_pair()
        async with MockVehicle("px4", [b], seed=1) as vehicle:  # noqa: F841

            async def race(feed):
                while not (flight.phase == "track" and flight.metrics.duration_s >= 3.0):
                    await asyncio.sleep(0.05)
                task = flight.control_task
                flight.session.position_fresh.set()  # a sample is ready in this very pass ...
                task.cancel()  # ... and the loop is cancelled
                await asyncio.sleep(0.5)
                obs["stopped"] = task.done()
                obs["cancelled"] = task.cancelled()
                flight.abort.request("test over")
                await asyncio.Event().wait()

            flight = build_flight(FlightConfig(connect=a, track="line", speed_m_s=3.0), tasks=[race])
            return await flight.run()

    result = run_debug(main)
    assert obs == {"stopped": True, "cancelled": True}
    assert not result.completed and result.exit_reason  # the supervisor saw the loop stop / the abort
