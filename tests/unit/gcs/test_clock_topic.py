"""The session clocks (scaled, virtual) and the Topic fan-out."""

import asyncio
import time

import pytest

from gcs.core import clock
from gcs.core.topic import Topic


def test_virtual_time_runs_a_minute_of_timers_instantly():
    async def main():
        loop = asyncio.get_running_loop()
        t0 = loop.time()
        ticks = []

        async def ticker(period):
            for _ in range(round(60 / period)):
                await asyncio.sleep(period)
                ticks.append(period)

        async with asyncio.TaskGroup() as tg:
            tg.create_task(ticker(0.004))
            tg.create_task(ticker(0.05))
        return loop.time() - t0, len(ticks)

    wall = time.perf_counter()
    elapsed, n = clock.run(main(), float("inf"))
    assert elapsed == pytest.approx(60.0, abs=1e-6)
    assert n == 15000 + 1200
    assert time.perf_counter() - wall < 20.0  # generous: the point is that it does not take 60 s


def test_scaled_loop_scales_sleep_and_clock():
    async def main():
        loop = asyncio.get_running_loop()
        w0, t0 = time.monotonic(), loop.time()
        await asyncio.sleep(2.0)
        return loop.time() - t0, time.monotonic() - w0

    session, wall = clock.run(main(), 20.0)
    assert session == pytest.approx(2.0, abs=0.05)
    assert wall < 1.0
    loop = clock.make_loop(20.0)
    try:
        assert clock.speedup_of(loop) == 20.0
    finally:
        loop.close()


@pytest.mark.parametrize("speedup", [1.0, 10.0])
def test_scaled_loop_timers_never_fire_early_and_io_still_wakes_it(speedup):
    """The loop waits on epoll for all but the last millisecond and sleeps the rest: timers must still never
    fire before their time, and a datagram arriving during a long wait must wake the loop at once."""
    import socket
    import threading

    async def main():
        loop = asyncio.get_running_loop()
        early = []
        for i in range(40):
            wait = 0.0005 + 0.0073 * (i % 5)  # below and above epoll's 2 ms threshold
            due = loop.time() + wait
            await asyncio.sleep(wait)
            early.append(due - loop.time())
        rx, tx = socket.socketpair(socket.AF_UNIX, socket.SOCK_DGRAM)
        try:
            rx.setblocking(False)
            got = asyncio.Event()
            loop.add_reader(rx.fileno(), lambda: (rx.recv(16), got.set()))
            threading.Timer(0.05, tx.send, args=(b"x",)).start()  # a peer writes 50 ms (wall) from now
            w0 = time.monotonic()
            await asyncio.wait_for(got.wait(), timeout=30.0 * speedup)
            woke_after_wall = time.monotonic() - w0
            loop.remove_reader(rx.fileno())
        finally:
            rx.close()
            tx.close()
        return max(early), woke_after_wall

    worst_early_s, woke_after_wall = clock.run(main(), speedup)
    assert worst_early_s <= 1e-9  # never before its time
    assert woke_after_wall < 5.0  # woken by the datagram, not by the 30 s timeout


def test_scaled_loop_rejects_bad_speedup():
    with pytest.raises(ValueError):
        clock.ScaledTimeLoop(0)


async def test_topic_fans_out_and_drops_oldest_for_slow_readers():
    topic: Topic[int] = Topic("x")
    fast, slow = [], []

    async def reader(out, maxsize, delay):
        async for v in topic.subscribe(maxsize=maxsize):
            out.append(v)
            await asyncio.sleep(delay)

    async with asyncio.TaskGroup() as tg:
        tg.create_task(reader(fast, 100, 0))
        tg.create_task(reader(slow, 1, 0.05))
        await asyncio.sleep(0)
        for i in range(10):
            topic.publish(i)
            await asyncio.sleep(0.001)
        await asyncio.sleep(0.2)
        topic.close()
    assert fast == list(range(10))
    assert slow[0] == 0 and slow[-1] == 9 and len(slow) < 10  # the slow reader skipped values
    assert topic.latest() == 9 and topic.dropped > 0
