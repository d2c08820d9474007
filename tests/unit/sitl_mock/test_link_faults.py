"""The mock's link faults for the chaos soak (sitl_mock.transports.LinkFaults): jitter, reordered and duplicated
frames, loss bursts, each counted; none drawn when off. On a loopback pair, virtual time."""

from __future__ import annotations

import asyncio
import itertools

import numpy as np

from gcs.core import clock
from gcs.core.loopback import loopback_pair
from sitl_mock.transports import LinkFaults, VehicleLoopbackTransport


def _send_frames(faults: LinkFaults, n: int = 400, gap_s: float = 0.01, seed: int = 3):
    """`n` numbered frames sent by the vehicle side every `gap_s`; returns (arrival order, fault counts, rng)."""

    async def main():
        gcs_end, vehicle_end = loopback_pair()
        rng = np.random.default_rng(seed)
        t = VehicleLoopbackTransport(vehicle_end, faults=faults, rng=rng)
        await t.start()
        got: list[int] = []
        gcs_end.set_receiver(lambda data: got.append(int.from_bytes(data, "big")))
        for i in range(n):
            t.send(i.to_bytes(4, "big"))
            await asyncio.sleep(gap_s)
        await asyncio.sleep(1.0)
        t.close()
        return got, dict(t.fault_counts), rng.random()

    return clock.run(main(), float("inf"))


def test_no_soak_fault_set_delivers_in_order_and_draws_nothing_extra():
    got, counts, draw = _send_frames(LinkFaults())
    assert got == list(range(400)) and counts == {}
    assert draw == np.random.default_rng(3).random()  # no random number was used


def test_duplicates_are_delivered_twice_and_counted():
    got, counts, _ = _send_frames(LinkFaults(duplicate=0.2))
    assert sorted(set(got)) == list(range(400))
    assert len(got) - 400 == counts["tx.duplicated"] > 40


def test_reordered_frames_arrive_after_later_ones():
    got, counts, _ = _send_frames(LinkFaults(reorder=0.1, reorder_delay_s=0.05))
    assert sorted(got) == list(range(400)) and counts["tx.reordered"] > 20
    inversions = sum(1 for a, b in itertools.pairwise(got) if b < a)
    assert inversions >= counts["tx.reordered"] // 2


def test_jitter_delays_within_its_bound_and_reorders_close_frames():
    got, _counts, _ = _send_frames(LinkFaults(jitter_s=0.05), gap_s=0.005)
    assert sorted(got) == list(range(400)) and got != list(range(400))
    assert all(abs(i - k) <= 0.05 / 0.005 + 1 for k, i in enumerate(got))  # never further than the bound


def test_a_loss_burst_drops_a_run_of_consecutive_frames():
    got, counts, _ = _send_frames(LinkFaults(burst=0.01, burst_frames=15))
    lost = sorted(set(range(400)) - set(got))
    assert len(lost) == counts["tx.burst_lost"] > 0
    runs, run = [], 1
    for a, b in itertools.pairwise(lost):
        if b == a + 1:
            run += 1
        else:
            runs.append(run)
            run = 1
    runs.append(run)
    assert max(runs) >= 15
