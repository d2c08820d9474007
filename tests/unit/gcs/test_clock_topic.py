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


def test_virtual_time_still_sees_real_io_while_callbacks_keep_it_busy():
    """The loop skips most zero-timeout polls; a socket (or a thread's wake-up) is still read within a few turns,
    and before time moves."""
    import socket

    async def main():
        loop = asyncio.get_running_loop()
        r, w = socket.socketpair()
        r.setblocking(False)
        got: list[tuple[bytes, float]] = []
        loop.add_reader(r, lambda: got.append((r.recv(16), loop.time())))
        try:
            w.send(b"busy")
            turns = 0
            while not got and turns < 1000:
                await asyncio.sleep(0)  # always a ready callback: time stands still
                turns += 1
            assert got == [(b"busy", 0.0)] and turns <= 2 * (clock._VIRTUAL_POLL_EVERY + 1)
            w.send(b"idle")
            await asyncio.sleep(5.0)  # time moves: the poll before the jump sees it
            assert got[1] == (b"idle", 0.0)
            from_thread: list[float] = []
            loop.call_soon_threadsafe(lambda: from_thread.append(loop.time()))
            await asyncio.sleep(1.0)
            assert from_thread == [5.0]
        finally:
            loop.remove_reader(r)
            r.close()
            w.close()

    clock.run(main(), float("inf"))


def _bracketed(loop):
    """(wall before, loop time, wall after): the loop's clock read between two wall-clock reads."""
    w_before = time.monotonic()
    t = loop.time()
    return w_before, t, time.monotonic()


def test_scaled_loop_scales_sleep_and_clock():
    """What holds on any machine, however loaded: a sleep never ends early in loop time, and loop time is 20x
    the wall time between the same two instants (each loop-clock read bracketed by wall-clock reads, so
    preemption between the reads widens the bounds instead of breaking them). Lateness has no bound."""

    async def main():
        loop = asyncio.get_running_loop()
        start = _bracketed(loop)
        await asyncio.sleep(2.0)
        return start, _bracketed(loop)

    (w0a, t0, w0b), (w1a, t1, w1b) = clock.run(main(), 20.0)
    assert t1 - t0 >= 2.0  # never early
    assert 20.0 * (w1a - w0b) * (1 - 1e-9) <= t1 - t0 <= 20.0 * (w1b - w0a) * (1 + 1e-9)
    loop = clock.make_loop(20.0)
    try:
        assert clock.speedup_of(loop) == 20.0
        assert not clock.follows_vehicle(loop)
    finally:
        loop.close()


def test_set_speedup_keeps_loop_time_continuous_and_changes_its_rate():
    """`--speedup auto` retunes the factor while the loop runs: loop time neither jumps nor goes back at the
    change, runs at the new factor after it, timers keep their loop-time deadlines, and the slow-callback
    limit keeps its wall-time length."""

    async def main():
        loop = asyncio.get_running_loop()
        assert clock.follows_vehicle(loop) and clock.speedup_of(loop) == 1.0
        loop.slow_callback_duration = 0.05
        await asyncio.sleep(0.02)
        due = loop.time() + 0.5
        before = loop.time()
        loop.set_speedup(10.0)
        after = loop.time()
        start = _bracketed(loop)
        await asyncio.sleep(0.5)  # 50 ms of wall at 10x
        end = _bracketed(loop)
        return before, after, due, start, end, loop.slow_callback_duration, clock.speedup_of(loop)

    before, after, due, (w0a, t0, w0b), (w1a, t1, w1b), slow_cb, speedup = clock.run(main(), clock.AUTO)
    assert before <= after < before + 0.01  # continuous, monotonic
    assert t1 >= due  # the deadline set before the change is kept in loop time
    assert 10.0 * (w1a - w0b) * (1 - 1e-9) <= t1 - t0 <= 10.0 * (w1b - w0a) * (1 + 1e-9)
    assert speedup == 10.0 and slow_cb == pytest.approx(0.5)
    loop = clock.ScaledTimeLoop(2.0)
    try:
        for bad in (0.0, -1.0, float("inf"), float("nan")):
            with pytest.raises(ValueError):
                loop.set_speedup(bad)
        with pytest.raises(ValueError):
            clock.make_loop("fast")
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


def test_scaled_loop_io_wakes_it_in_the_precise_last_part_of_a_wait(monkeypatch):
    """The last part of a wait (below epoll's millisecond) waits on the loop's descriptors, not blind: a
    datagram arriving then is read at once, not when the timer is due. The precise part is widened to 0.8 s
    here so that the thread's write falls inside it whatever the machine's load."""
    import socket
    import threading

    monkeypatch.setattr(clock, "_EPOLL_RESOLUTION_S", 10.0)  # every wait below 10 s: only the precise part
    monkeypatch.setattr(clock, "_EPOLL_SLACK_S", 10.0)

    async def main():
        loop = asyncio.get_running_loop()
        rx, tx = socket.socketpair(socket.AF_UNIX, socket.SOCK_DGRAM)
        try:
            rx.setblocking(False)
            read_at: list[float] = []
            loop.add_reader(rx.fileno(), lambda: (rx.recv(16), read_at.append(loop.time())))
            due = loop.time() + 0.8
            threading.Timer(0.05, tx.send, args=(b"x",)).start()
            await asyncio.sleep(0.8)  # the timer the loop waits for
            loop.remove_reader(rx.fileno())
        finally:
            rx.close()
            tx.close()
        return read_at, due

    read_at, due = clock.run(main(), 1.0)
    assert len(read_at) == 1 and read_at[0] < due - 0.3  # read when it came, long before the timer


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


def test_a_poller_runs_on_every_wake_up_and_bounds_the_wait_until_removed():
    """`add_poller`: a source without a file descriptor (an LSL inlet, pull=loop) is looked at after every wait
    of the loop, and the loop never waits longer than the poller's period while it is registered."""

    async def main():
        loop = asyncio.get_running_loop()
        calls: list[int] = []
        remove = clock.add_poller(lambda: calls.append(1), 0.001)
        await asyncio.sleep(0)  # one loop pass
        after_one_pass = len(calls)
        timer_fired = asyncio.Event()
        loop.call_later(0.2, timer_fired.set)  # the only timer is 200 ms away ...
        while len(calls) < after_one_pass + 5:  # ... yet the poller runs again and again before it
            await asyncio.sleep(0)  # (this pass) then wait: only the poller's period ends the wait
            if timer_fired.is_set():
                break
        polled_before_timer = not timer_fired.is_set()
        remove()
        n = len(calls)
        await asyncio.sleep(0.01)
        return after_one_pass, polled_before_timer, len(calls) - n

    after_one_pass, polled_before_timer, after_removal = clock.run(main(), 1.0)
    assert after_one_pass >= 1  # already within the first pass
    assert polled_before_timer
    assert after_removal <= 1  # at most the wait that was under way


def test_add_poller_on_another_loop_is_a_repeating_timer():
    async def main():
        calls: list[float] = []
        loop = asyncio.get_running_loop()
        remove = clock.add_poller(lambda: calls.append(loop.time()), 0.5)
        await asyncio.sleep(2.2)
        remove()
        await asyncio.sleep(2.0)
        return calls

    loop = clock.VirtualTimeLoop()
    try:
        calls = loop.run_until_complete(main())
    finally:
        loop.close()
    assert calls == pytest.approx([0.5, 1.0, 1.5, 2.0])
