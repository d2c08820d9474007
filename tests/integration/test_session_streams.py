"""The session trims the vehicle's downlink to what the GCS reads (per link), and still gets its telemetry."""
import asyncio

from pymavlink.dialects.v20 import ardupilotmega as mavlink

from gcs.core import clock
from gcs.link.mavlink_link import MavlinkLink
from gcs.vehicle.session import SessionConfig, VehicleSession
from gcs.core.loopback import loopback_pair
from sitl_mock.runner import MockVehicle

UNUSED = (mavlink.MAVLINK_MSG_ID_ATTITUDE_QUATERNION, mavlink.MAVLINK_MSG_ID_GLOBAL_POSITION_INT)


async def _count_after_connect(config: SessionConfig):
    gcs_end, vehicle_end = loopback_pair()
    async with MockVehicle("px4", [vehicle_end], seed=1, boot_to_armable_s=0.2):
        link = MavlinkLink(gcs_end)
        session = VehicleSession(link, config)
        counts: dict[str, int] = {}
        await link.open()
        tasks = [asyncio.create_task(link.run()), asyncio.create_task(session.run())]
        try:
            await session.wait_heartbeat(5.0)
            await asyncio.sleep(3.0)                          # requests sent and answered
            link.add_handler(lambda m: counts.__setitem__(m.get_type(), counts.get(m.get_type(), 0) + 1))
            await asyncio.sleep(5.0)
        finally:
            for t in tasks:
                t.cancel()
            session.close()
            link.close()
    return counts


def test_unused_streams_are_switched_off_and_used_ones_flow():
    counts = clock.run(_count_after_connect(SessionConfig()), float("inf"))
    assert counts.get("ATTITUDE_QUATERNION", 0) == 0 and counts.get("GLOBAL_POSITION_INT", 0) == 0
    assert 90 <= counts.get("LOCAL_POSITION_NED", 0) <= 110      # 20 Hz as requested, for 5 s
    assert counts.get("ATTITUDE", 0) >= 90


def test_trimming_can_be_turned_off():
    counts = clock.run(_count_after_connect(SessionConfig(unused_streams=())), float("inf"))
    assert counts.get("ATTITUDE_QUATERNION", 0) > 100                 # PX4's ONBOARD default, 50 Hz
