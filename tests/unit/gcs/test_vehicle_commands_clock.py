"""`gcs.vehicle.commands.Commands`: a try's timeout is the vehicle's time.

A fake vehicle on virtual time: its clock runs at `pace` of ours (a SITL a loaded machine slows down), it
reports `time_boot_ms` at 20 Hz of its own time, and it acknowledges a command after `answer_s` of its own time.
"""

from __future__ import annotations

import asyncio
import itertools
from types import SimpleNamespace

import pytest
from pymavlink.dialects.v20 import ardupilotmega as mavlink

from gcs.core import clock
from gcs.link.codec import Autopilot
from gcs.vehicle.commands import MAX_STRETCH, CommandError, Commands
from gcs.vehicle.config import SessionConfig
from gcs.vehicle.vclock import VehicleClock

CMD = mavlink.MAV_CMD_NAV_TAKEOFF


class _Link:
    sysid = 245

    def __init__(self) -> None:
        self.mav = mavlink.MAVLink(None, srcSystem=245, srcComponent=190)
        self.sent: list[float] = []  # our time of every COMMAND_LONG

    def send(self, msg) -> None:
        self.sent.append(asyncio.get_running_loop().time())


def _commands(vclock: VehicleClock | None) -> tuple[Commands, _Link]:
    link = _Link()
    watch = SimpleNamespace(autopilot=Autopilot.PX4, target_system=1, target_component=1, link_ok=True)
    texts = SimpleNamespace(reason_since=lambda t0: "")
    return Commands(link, SessionConfig(), watch, texts, vclock), link  # type: ignore[arg-type]


async def _vehicle(cmds: Commands, link: _Link, vclock: VehicleClock, pace: float, answer_s: float, silent: bool):
    """Report the vehicle's clock at 20 Hz of vehicle time; ACK the first command `answer_s` vehicle seconds
    after it was sent."""
    loop = asyncio.get_running_loop()
    boot_s, t0 = 50.0, loop.time()
    answered = False
    while True:
        await asyncio.sleep(0.05 / pace)
        vehicle_s = boot_s + (loop.time() - t0) * pace
        if not silent:
            vclock.add(round(vehicle_s * 1000), loop.time())
        if link.sent and not answered and (loop.time() - link.sent[0]) * pace >= answer_s:
            answered = True
            cmds.on_ack(SimpleNamespace(command=CMD, result=mavlink.MAV_RESULT_ACCEPTED, target_system=245), 0.0)


def _fly(pace: float, answer_s: float, use_clock: bool = True, silent: bool = False):
    async def main():
        vclock = VehicleClock()
        cmds, link = _commands(vclock if use_clock else None)
        feeder = asyncio.create_task(_vehicle(cmds, link, vclock, pace, answer_s, silent))
        await asyncio.sleep(1.0)  # the vehicle is heard before we command it
        loop = asyncio.get_running_loop()
        t0 = loop.time()
        try:
            ack = await cmds.command(CMD, what="takeoff")
            error = None
        except CommandError as exc:
            ack, error = None, exc
        feeder.cancel()
        return ack, error, cmds, [t - t0 for t in link.sent], loop.time() - t0

    return clock.run(main(), float("inf"))


def test_a_vehicle_at_our_pace_is_retried_after_the_timeout_of_our_time():
    ack, error, cmds, sent, _ = _fly(pace=1.0, answer_s=0.7)  # answers the first copy 0.7 s after it
    assert ack is not None and error is None
    assert len(sent) == 2 and sent[1] == pytest.approx(0.5, abs=0.01)  # one re-send at 0.5 s: no stretch
    assert cmds.stretched == 0 and cmds.retried == 1


def test_a_vehicle_at_a_fifth_of_our_pace_gets_the_timeout_of_its_own_time():
    # it answers 0.3 s of its time later = 1.5 s of ours; 0.5 s of its time is 2.5 s of ours
    ack, error, cmds, sent, took = _fly(pace=0.2, answer_s=0.3)
    assert ack is not None and error is None
    assert len(sent) == 1 and cmds.retried == 0 and cmds.stretched >= 1  # no re-send: the try waited for it
    assert took == pytest.approx(1.5, abs=0.3)


def test_without_the_vehicle_clock_the_same_slow_vehicle_is_re_sent_to():
    ack, _error, cmds, sent, _ = _fly(pace=0.2, answer_s=0.3, use_clock=False)
    assert ack is not None
    assert len(sent) >= 3 and cmds.stretched == 0  # re-sent every 0.5 s of ours until the first copy's ACK


def test_a_silent_vehicle_is_not_waited_for_beyond_our_timeout():
    # heard before the command (the clock is known), then silent: the link watch rules, tries go at our pace
    async def main():
        vclock = VehicleClock()
        cmds, _link = _commands(vclock)
        for i in range(60):
            vclock.add(50_000 + i * 50, i * 0.05)
        await asyncio.sleep(3.0)
        loop = asyncio.get_running_loop()
        t0 = loop.time()
        with pytest.raises(CommandError, match="failed after 9 tries"):
            await cmds.command(CMD, what="takeoff")
        return cmds, loop.time() - t0

    cmds, took = clock.run(main(), float("inf"))
    assert cmds.stretched == 0 and took == pytest.approx(9 * 0.5, abs=0.01)


def test_a_stretch_is_capped_at_max_stretch_times_the_timeout():
    # a vehicle heard at 1/100 of our pace that never answers: each try ends at MAX_STRETCH x 0.5 s of ours
    ack, error, _cmds, sent, _ = _fly(pace=0.01, answer_s=1e9)
    assert error is not None and ack is None
    gaps = [b - a for a, b in itertools.pairwise(sent)]
    assert gaps and max(gaps) <= MAX_STRETCH * 0.5 + 1e-6 and min(gaps) >= 0.5


def test_an_ack_in_the_same_loop_pass_as_the_timeout_is_taken_not_re_sent():
    # a busy GCS reads the ACK in the pass where the try's timeout expires: the ACK wins, no re-send
    async def main():
        cmds, link = _commands(None)
        loop = asyncio.get_running_loop()
        ack = SimpleNamespace(command=CMD, result=mavlink.MAV_RESULT_ACCEPTED, target_system=245)
        loop.call_at(loop.time() + 0.5, cmds.on_ack, ack, 0.0)  # due with the timeout, before it in the heap
        got = await cmds.command(CMD, what="takeoff")
        return got, len(link.sent), cmds.retried

    got, sent, retried = clock.run(main(), float("inf"))
    assert got is not None and got.result == mavlink.MAV_RESULT_ACCEPTED
    assert sent == 1 and retried == 0
