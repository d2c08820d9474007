"""The stream-rate watch on a lossy link: loss is not another GCS.

Frames lost on the link thin every stream; the watch (gcs.vehicle.streams) allows for the measured loss and
its chance dips (`rate_shortfall`), so a 20 % lossy link is not nagged with re-requests, while a rate another
GCS really lowered is still restored, the warning naming the loss it could not explain."""

from __future__ import annotations

import asyncio
import logging

from pymavlink.dialects.v20 import ardupilotmega as mavlink

from gcs.core import clock
from gcs.core.loopback import LoopbackEnd
from gcs.vehicle.streams import rate_message, rate_shortfall
from tests.support.mock import session_on_mock

LPN = mavlink.MAVLINK_MSG_ID_LOCAL_POSITION_NED


class _Sink:
    def __init__(self, end: LoopbackEnd) -> None:
        self.end = end

    def write(self, buf: bytes) -> None:
        self.end.send(bytes(buf))


def test_loss_and_its_chance_dips_are_no_shortfall():
    # a 2 Hz stream over 5 s at 20 % loss: 8 frames expected, 4 happens (a binomial dip), 2 hardly ever
    assert not rate_shortfall(4, 2.0, 5.0, 0.7, 0.2)
    assert rate_shortfall(2, 2.0, 5.0, 0.7, 0.2)
    # without loss, the floor is as before: rate_floor x the asked count (+1 for the window edge)
    assert not rate_shortfall(27, 20.0, 2.0, 0.7, 0.0) and rate_shortfall(26, 20.0, 2.0, 0.7, 0.0)
    # another GCS lowered 20 Hz to 4 Hz on a 20 % lossy link: 6-7 frames in 2 s is still a shortfall
    assert rate_shortfall(7, 20.0, 2.0, 0.7, 0.2)


def test_the_warning_names_the_loss_when_there_is_some():
    assert rate_message("ATTITUDE", 3.2, 20.0, 0.0).endswith("(another GCS?): asking again")
    lossy = rate_message("ATTITUDE", 3.2, 20.0, 0.2)
    assert "20% frame loss" in lossy and "another GCS" in lossy


def _flight_of_telemetry(loss: float, lower: bool, caplog) -> tuple[int, list[str]]:
    """80 s of telemetry on a link losing `loss` of the frames both ways; with `lower`, another GCS lowers
    LOCAL_POSITION_NED to 4 Hz at 60 s. Seed 2: the session's first request asks for every stream (today a
    stream already flowing when the session first asks for the missing ones is not rate-watched)."""

    async def main():
        async with session_on_mock("px4", seed=2, loss=loss, boot_to_armable_s=0.2) as rig:
            await rig.session.wait_heartbeat(5.0)
            await asyncio.sleep(60.0)
            if lower:  # a second GCS asks the vehicle for LOCAL_POSITION_NED at 4 Hz (thrice: the link is lossy)
                other = mavlink.MAVLink(_Sink(rig.gcs_end), srcSystem=255, srcComponent=190)
                for _ in range(3):
                    other.send(
                        other.command_long_encode(
                            1, 1, mavlink.MAV_CMD_SET_MESSAGE_INTERVAL, 0, LPN, 250_000, 0, 0, 0, 0, 0
                        )
                    )
                    await asyncio.sleep(0.1)
            await asyncio.sleep(20.0)
            return rig.session.rate_rerequests

    with caplog.at_level(logging.WARNING, logger="gcs.vehicle.streams"):
        rerequests = clock.run(main(), float("inf"))
    return rerequests, [r.getMessage() for r in caplog.records if r.name == "gcs.vehicle.streams"]


def test_a_lossy_link_alone_is_not_nagged(caplog):
    rerequests, warnings = _flight_of_telemetry(0.2, lower=False, caplog=caplog)
    assert rerequests == 0 and warnings == []


def test_a_rate_lowered_on_a_lossy_link_is_restored_naming_the_loss(caplog):
    rerequests, warnings = _flight_of_telemetry(0.2, lower=True, caplog=caplog)
    assert 1 <= rerequests <= 3
    assert warnings and all("frame loss" in w for w in warnings), warnings
    assert any(w.startswith("LOCAL_POSITION_NED arrives at") for w in warnings), warnings
