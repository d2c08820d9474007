"""The session trims the vehicle's downlink to what the GCS reads (per link), and still gets its telemetry."""

import asyncio

from pymavlink.dialects.v20 import ardupilotmega as mavlink

from gcs.core import clock
from gcs.vehicle.session import SessionConfig
from tests.support.mock import session_on_mock

UNUSED = (mavlink.MAVLINK_MSG_ID_ATTITUDE_QUATERNION, mavlink.MAVLINK_MSG_ID_GLOBAL_POSITION_INT)


async def _count_after_connect(config: SessionConfig):
    counts: dict[str, int] = {}
    async with session_on_mock("px4", seed=1, boot_to_armable_s=0.2, config=config) as rig:
        await rig.session.wait_heartbeat(5.0)
        await asyncio.sleep(3.0)  # requests sent and answered
        rig.link.add_handler(lambda m: counts.__setitem__(m.get_type(), counts.get(m.get_type(), 0) + 1))
        await asyncio.sleep(5.0)
    return counts


def test_unused_streams_are_switched_off_and_used_ones_flow():
    counts = clock.run(_count_after_connect(SessionConfig()), float("inf"))
    assert counts.get("ATTITUDE_QUATERNION", 0) == 0 and counts.get("GLOBAL_POSITION_INT", 0) == 0
    assert 90 <= counts.get("LOCAL_POSITION_NED", 0) <= 110  # 20 Hz as requested, for 5 s
    assert counts.get("ATTITUDE", 0) >= 90


def test_with_trimming_off_px4_keeps_sending_its_default_streams():
    counts = clock.run(_count_after_connect(SessionConfig(unused_streams=())), float("inf"))
    assert counts.get("ATTITUDE_QUATERNION", 0) > 100  # PX4's ONBOARD default, 50 Hz
