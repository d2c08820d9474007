"""`--bci sim:accuracy=P,period=S,latency=S,seed=N`: the simulated operator (`bci_adapters.sim_operator`) as
an adapter. Every `period` seconds on the loop clock it looks at `context.state()` and `context.track`, picks
what a skilled pilot would, passes it through the decoder model, and emits the decoded command `latency`
seconds later, stamped with `loop.time()`. Deterministic for a seed and a flight. Waits only with the event
loop's timers (works on real, scaled and virtual time); never blocks.
"""

from __future__ import annotations

import asyncio
import contextlib
from collections.abc import AsyncIterator
from typing import Self

from bci_adapters.base import AdapterContext, parse_kv
from bci_adapters.sim_operator import Decision, OperatorConfig, SimOperator
from gcs.core.types import BciCommand


class SimOperatorAdapter:
    name = "sim"

    def __init__(self, config: OperatorConfig, context: AdapterContext) -> None:
        self.config = config
        self.context = context
        self.operator = SimOperator(config)
        self.decisions: list[Decision] = []  # every decision made (for statistics and tests)
        self._queue: asyncio.Queue[BciCommand] | None = None
        self._task: asyncio.Task | None = None
        self._handles: list[asyncio.TimerHandle] = []

    @classmethod
    def from_spec(cls, args: str, context: AdapterContext) -> Self:
        from gcs.core.errors import UserError

        kv = parse_kv(
            args, "sim", {"accuracy": float, "period": float, "latency": float, "seed": int, "lookahead": float}
        )
        fields = {
            "accuracy": "accuracy",
            "period": "period_s",
            "latency": "latency_s",
            "seed": "seed",
            "lookahead": "lookahead_m",
        }
        try:
            config = OperatorConfig(**{fields[k]: v for k, v in kv.items()})
        except ValueError as exc:
            raise UserError(f"--bci sim: {exc}") from None
        if config.latency_s > 10 * config.period_s:
            raise UserError(f"--bci sim: latency {config.latency_s} s is more than 10 periods")
        return cls(config, context)

    @property
    def itr_bits_per_min(self) -> float:
        """Wolpaw ITR of the configured decoder (N classes, accuracy, decisions per minute)."""
        return self.config.itr_bits_per_min

    @property
    def observed_accuracy(self) -> float:
        if not self.decisions:
            return float("nan")
        return sum(d.correct for d in self.decisions) / len(self.decisions)

    async def __aenter__(self) -> Self:
        self._queue = asyncio.Queue()
        return self

    async def __aexit__(self, *exc: object) -> None:
        if self._task is not None:
            self._task.cancel()
            with contextlib.suppress(asyncio.CancelledError):
                await self._task
            self._task = None
        for h in self._handles:
            h.cancel()
        self._handles.clear()

    async def _decide_forever(self) -> None:
        loop = asyncio.get_running_loop()
        assert self._queue is not None
        cfg = self.config
        t0 = loop.time()
        k = 0
        hint: float | None = None
        while True:
            due = t0 + (k + 1) * cfg.period_s
            delay = due - loop.time()
            if delay > 0:
                await asyncio.sleep(delay)
            state = self.context.state()
            if state is not None:
                d = self.operator.decide(
                    k, state.pos_ned_m, state.vel_ned_m_s, state.yaw_rad, self.context.track, hint_s_m=hint
                )
                hint = d.s_m
                self.decisions.append(d)
                self._handles = [h for h in self._handles if not h.cancelled()][-64:]
                self._handles.append(loop.call_at(due + cfg.latency_s, self._emit, d))
            k += 1

    def _emit(self, d: Decision) -> None:
        assert self._queue is not None
        t = asyncio.get_running_loop().time()
        self._queue.put_nowait(
            BciCommand(
                t_s=t,
                intent=d.decoded,
                confidence=d.confidence,
                source=self.name,
                label=d.decoded.value,
                probabilities=d.probabilities,
            )
        )

    async def commands(self) -> AsyncIterator[BciCommand]:
        if self._queue is None:
            raise RuntimeError("use SimOperatorAdapter inside 'async with'")
        if self._task is None:
            self._task = asyncio.get_running_loop().create_task(self._decide_forever(), name="sim-operator")
        while True:
            get = asyncio.ensure_future(self._queue.get())
            done, _ = await asyncio.wait({get, self._task}, return_when=asyncio.FIRST_COMPLETED)
            if get in done:
                yield get.result()
                continue
            get.cancel()
            self._task.result()  # the decision task ended: re-raise its error
            return
