"""The mock's MAVLink frames carry a per-link sequence number that advances by one per frame (mod 256)."""

from __future__ import annotations

import asyncio
import itertools

from pymavlink.dialects.v20 import ardupilotmega as mavlink

from gcs.core.clock import run
from tests.support.mock import mock_link

VIRTUAL = float("inf")


def _frames(personality: str, seconds: float) -> list:
    """Every frame the vehicle sent on one loopback link in `seconds` of virtual time, in order."""
    frames: list = []

    async def scenario():
        parser = mavlink.MAVLink(None)
        parser.robust_parsing = True

        def feed(data: bytes) -> None:
            for m in parser.parse_buffer(data) or []:
                if m.get_type() != "BAD_DATA":
                    frames.append(m)

        gcs = mavlink.MAVLink(None, srcSystem=245, srcComponent=190)
        async with mock_link(personality, seed=2) as (a, _vehicle):
            a.set_receiver(feed)
            for _ in range(int(seconds)):
                a.send(
                    mavlink.MAVLink_heartbeat_message(
                        mavlink.MAV_TYPE_GCS, mavlink.MAV_AUTOPILOT_INVALID, 0, 0, 4, 3
                    ).pack(gcs)
                )
                await asyncio.sleep(1.0)

    run(scenario(), speedup=VIRTUAL)
    return frames


def test_consecutive_frames_have_increasing_sequence_numbers(autopilot):
    frames = _frames(autopilot, 4.0)
    assert len(frames) > 300 if autopilot == "px4" else len(frames) >= 3, (autopilot, len(frames))
    seqs = [m.get_seq() for m in frames]
    assert all((b - a) % 256 == 1 for a, b in itertools.pairwise(seqs)), (autopilot, seqs[:20])
    assert len(set(seqs)) == min(256, len(seqs))  # not all 0: wraps through every value
