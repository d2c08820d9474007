"""A third-party adapter: `myplugin:n=N,label=L` yields N commands of one label, one per 0.1 s."""

from __future__ import annotations

import asyncio

from bci_adapters.base import AdapterContext, parse_kv
from bci_adapters.labels import map_label
from gcs.core.errors import UserError
from gcs.core.types import BciCommand


class CountdownAdapter:
    name = "myplugin"

    def __init__(self, n: int, label: str) -> None:
        self.n, self.label = n, label

    @classmethod
    def from_spec(cls, args: str, context: AdapterContext) -> CountdownAdapter:
        opts = parse_kv(args, "myplugin", {"n": int, "label": str})
        label = opts.get("label", "hover")
        if map_label(label) is None:
            raise UserError(f"--bci myplugin: unknown label {label!r}")
        return cls(opts.get("n", 3), label)

    async def __aenter__(self) -> CountdownAdapter:
        return self

    async def __aexit__(self, *exc: object) -> None:
        return None

    async def commands(self):
        loop = asyncio.get_running_loop()
        for _ in range(self.n):
            await asyncio.sleep(0.1)
            yield BciCommand(
                t_s=loop.time(), intent=map_label(self.label), confidence=1.0, source=self.name, label=self.label
            )
