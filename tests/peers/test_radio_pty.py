"""HIL-style: `brainpilot sim --radio sik:...` in its own process on one end of a pty pair (a null-modem cable
between two serial ports, `tests.support.io.PtyCable`), brainpilot's flight on the other, at
57 600 baud with ECC on: a shared-control lap completes, the setpoint rate adapts to the radio's buffer (the
summary shows it) and the radio's buffer never overflows (the sim's own count, printed when it stops); the same
lap with the adaptation off (`radio_adaptive=False`, what `fly --radio-adapt off` sets) overflows it."""

from __future__ import annotations

import re

import pytest

from bci_adapters import registry
from gcs.core import clock
from gcs.flight.build import BciSpec, SharedControlSpec, build_flight
from gcs.flight.flight import FlightConfig
from gcs.vehicle.config import SessionConfig
from tests.support.io import PtyCable
from tests.support.procs import SimProcess

SPEEDUP = 4.0  # the radio's UARTs and air run in sim time: 8x slips on a loaded 2-core machine


@pytest.mark.parametrize("adaptive", [True, False], ids=["adapted", "not-adapted"])
def test_shared_control_lap_over_a_sik_radio_on_a_pty_pair(adaptive):
    cable = PtyCable()
    try:
        vehicle_port, gcs_port = cable.paths
        with SimProcess(
            "--mavlink",
            f"{vehicle_port},57600",
            "--radio",
            "sik:air=32,ecc=on,baud=57600",
            "--boot-time",
            "0.5",
            "--speedup",
            str(SPEEDUP),
        ) as sim:
            bci = BciSpec(adapter=lambda ctx: registry.open_adapter("sim:accuracy=0.8,period=1.0,seed=0", ctx))
            config = FlightConfig(
                connect=f"{gcs_port},57600",
                track="runway",
                track_dims=dict(straight_m=20.0, radius_m=10.0),
                control="shared",
                heartbeat_timeout_s=30.0,
                session=SessionConfig(radio_adaptive=adaptive),
            )

            async def main():
                return await build_flight(config, SharedControlSpec("shared"), bci=bci).run()

            # `--speedup auto`: the GCS follows the sim's measured clock, so a sim slipping behind 4x on a loaded
            # machine does not get setpoints faster (in its time) than the radio carries (1 overflow in a CI run
            # beside a CPU burner at a fixed 4x)
            result = clock.run(main(), clock.AUTO)
            sim.terminate()
            ground = sim.wait_for_line(r"radio ground: overflows", 5.0)
    finally:
        cable.close()
    r = result.radio
    assert ground is not None, sim.output()[-2000:]
    if adaptive:
        assert result.completed, result.exit_reason
        assert r is not None and r["adaptive"] and r["reports"] >= 20
        assert r["setpoint_rate_min_hz"] < 15.0 and r["overflows"] == 0
        assert re.search(r"overflows 0 \(0 B\)", ground), ground
    else:  # 20 Hz of setpoints do not fit the radio: it drops them (the sim's count) and says so (RADIO_STATUS)
        assert r is not None and not r["adaptive"] and r["setpoint_rate_min_hz"] == 20.0
        dropped = re.search(r"overflows (\d+) \(", ground)
        assert dropped is not None and int(dropped.group(1)) > 20, ground
        assert r["overflows"] > 0
