"""With 30 % packet loss each way, every command of a flight gets through by retrying (deterministic: the
in-process mock and the GCS on virtual time, seeded loss)."""

from gcs.core import clock
from gcs.flight.metrics import FlightResult
from tests.support.mock import fly_on_mock


async def _fly(autopilot: str, seed: int) -> tuple[FlightResult, bool]:
    result, _, vehicle = await fly_on_mock(
        dict(track="hover", duration_s=5.0, heartbeat_timeout_s=10.0),
        autopilot,
        seed,
        loss=0.3,
        boot_to_armable_s=0.5,
    )
    return result, vehicle.autopilot.armed


def test_every_command_survives_30_percent_loss_through_retries(autopilot):
    results = [clock.run(_fly(autopilot, seed), float("inf")) for seed in (1, 2)]
    for result, still_armed in results:
        assert result.completed, result.exit_reason  # mode, arm, takeoff, land all acknowledged
        assert not still_armed
        assert 0.15 < result.link_loss_fraction < 0.45
    assert sum(r.commands_retried for r, _ in results) > 0  # ... and it took retries to get there
