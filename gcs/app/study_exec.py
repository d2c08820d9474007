"""Where a study's flights fly: `--executor local` (worker processes, `--jobs N`) or `--executor
dask:tcp://SCHEDULER:8786` (a dask.distributed cluster).

Owns: `FlightTask` (a flight's id and its `RunSpec`: what one task of either executor gets), `run_flight` (the
task: one flight on a fresh virtual-time loop, `gcs.app.experiment.run_spec`, turned into its result row; a
flight that raises is a row with its `error`, so the study goes on), and the executors, each an iterator of
rows in the order the flights finish. A flight is deterministic for its spec, so both executors give the
same rows. On Ctrl-C the flights not started are cancelled (the worker processes ignore SIGINT: the study's
own process decides), and the ones done are already in the results file.
Must not: write files (gcs.app.study_store does), or import dask unless asked to.
"""

from __future__ import annotations

import os
import signal
import threading
import time
from collections.abc import Generator
from concurrent.futures import Future, ProcessPoolExecutor, as_completed
from dataclasses import dataclass
from typing import Any

from gcs.app.experiment import RunSpec
from gcs.core.errors import UserError
from gcs.core.extras import require

DASK_PREFIX = "dask:"


@dataclass(frozen=True)
class FlightTask:
    flight_id: str
    spec: RunSpec


def run_flight(task: FlightTask) -> dict[str, Any]:
    """One flight (picklable: a worker process's or a dask worker's task): its row's result columns."""
    from gcs.app.experiment import run_spec
    from gcs.app.study_store import RESULT_TYPES, result_fields

    try:
        record = run_spec(task.spec)
    except Exception as exc:  # noqa: BLE001 - one flight's bug must not end a study of thousands; its row says it
        row = dict.fromkeys(RESULT_TYPES)
        row["error"] = f"{type(exc).__name__}: {exc}".splitlines()[0]
        return {"flight_id": task.flight_id, **row}
    return {"flight_id": task.flight_id, **result_fields(record), "error": None}


def parse_executor(text: str) -> str:
    """`local` or `dask:ADDRESS` (tcp://HOST:PORT, tls://…, or any address a dask Client takes)."""
    if text == "local":
        return text
    if text.startswith(DASK_PREFIX) and len(text) > len(DASK_PREFIX):
        return text
    raise UserError(f"--executor {text}: expected local or dask:tcp://SCHEDULER:8786")


def check_executor(executor: str) -> None:
    """The executor's packages, before anything flies."""
    if executor.startswith(DASK_PREFIX):
        require("distributed", f"--executor {executor}")


def execute(tasks: list[FlightTask], executor: str, jobs: int) -> Generator[dict[str, Any], None, None]:
    """The rows of `tasks` as the flights finish."""
    if executor.startswith(DASK_PREFIX):
        return _dask(tasks, executor[len(DASK_PREFIX) :])
    return _local(tasks, jobs)


def _worker_init() -> None:
    """A worker process ignores Ctrl-C (the study's process decides) and ends when that process is gone
    (killed: its queued flights would otherwise still fly, for no one)."""
    signal.signal(signal.SIGINT, signal.SIG_IGN)
    parent = os.getppid()

    def watch() -> None:
        while os.getppid() == parent:
            time.sleep(1.0)  # a thread of its own, not an event loop
        os._exit(1)

    threading.Thread(target=watch, name="parent-watch", daemon=True).start()


def _local(tasks: list[FlightTask], jobs: int) -> Generator[dict[str, Any], None, None]:
    if jobs <= 1 or len(tasks) <= 1:
        for task in tasks:
            yield run_flight(task)
        return
    pool = ProcessPoolExecutor(max_workers=min(jobs, len(tasks)), initializer=_worker_init)
    futures: list[Future] = []
    try:
        futures = [pool.submit(run_flight, t) for t in tasks]
        for fut in as_completed(futures):
            yield fut.result()
    finally:
        for fut in futures:
            fut.cancel()
        pool.shutdown(wait=True, cancel_futures=True)


def _dask(tasks: list[FlightTask], address: str) -> Generator[dict[str, Any], None, None]:
    from distributed import Client

    try:  # connected now, before the first flight: an unreachable scheduler is a one-line error
        client = Client(address, timeout="10s", set_as_default=False)
    except (OSError, TimeoutError, ValueError) as exc:
        raise UserError(f"--executor dask:{address}: cannot reach the scheduler ({exc})") from None
    return _dask_rows(client, tasks)


def _dask_rows(client: Any, tasks: list[FlightTask]) -> Generator[dict[str, Any], None, None]:
    from distributed import as_completed

    futures: list[Any] = []
    try:
        if not tasks:
            return
        # one task per flight, named by its id (the dashboard shows which flight is where)
        futures = client.map(run_flight, tasks, key=[f"brainpilot-flight-{t.flight_id}" for t in tasks], pure=False)
        with client.as_current():  # as_completed finds its client there (this one is not the process's default)
            for _, row in as_completed(futures, with_results=True):
                yield row
    finally:
        if futures:
            client.cancel(futures)
        client.close()
