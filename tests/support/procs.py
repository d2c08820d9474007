"""Processes a test starts are always ended: terminated (SIGTERM), killed if they linger, reaped, pipes closed.

```python
with spawned([sys.executable, "-m", "gcs", "bci-publish", ...], stdout=PIPE, stderr=PIPE, text=True) as proc:
    ...                                   # ended and reaped on exit, also when the test fails
out, err = finish(proc)                   # or: wait for it to exit by itself (killed after `timeout`)

def test_x(processes):                    # the fixture (tests/conftest.py): ends everything at teardown
    proc = processes.popen([...], stdout=PIPE)
    sim = processes.sim("--autopilot", "px4", "--mavlink", f"udpout:127.0.0.1:{port}")   # a started SimProcess
```
`sitl_mock.runner.SimProcess` is itself a context manager that ends its process; `processes.sim(...)` is for
when a `with` block does not fit (a process started half-way through a test, or several at once).
"""
from __future__ import annotations

import subprocess
from collections.abc import Iterator, Sequence
from contextlib import contextmanager
from typing import Any

TERM_TIMEOUT_S = 5.0


def end(proc: subprocess.Popen, timeout_s: float = TERM_TIMEOUT_S) -> int | None:
    """End `proc` if it still runs (SIGTERM, then SIGKILL after `timeout_s`), reap it, close its pipes;
    returns its exit code. Safe to call more than once."""
    try:
        if proc.poll() is None:
            proc.terminate()
            try:
                proc.wait(timeout_s)
            except subprocess.TimeoutExpired:
                proc.kill()
                proc.wait(timeout_s)
    finally:
        for pipe in (proc.stdin, proc.stdout, proc.stderr):
            if pipe is not None:
                try:
                    pipe.close()
                except OSError:
                    pass
    return proc.returncode


def finish(proc: subprocess.Popen, timeout: float = 20.0, input: Any = None) -> tuple[Any, Any]:
    """`proc.communicate(input, timeout)`: its (stdout, stderr) once it exits by itself; killed and reaped
    if it has not exited within `timeout` wall seconds (the TimeoutExpired then propagates)."""
    try:
        return proc.communicate(input, timeout=timeout)
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.wait(TERM_TIMEOUT_S)


@contextmanager
def spawned(args: Sequence[str], **popen_kwargs: Any) -> Iterator[subprocess.Popen]:
    """`subprocess.Popen(args, **popen_kwargs)` for the duration of a `with` block, ended on exit (`end`)."""
    proc = subprocess.Popen(list(args), **popen_kwargs)
    try:
        yield proc
    finally:
        end(proc)


class Processes:
    """Every process started through it is ended at `close()` (the `processes` fixture's teardown)."""

    def __init__(self) -> None:
        self._popens: list[subprocess.Popen] = []
        self._sims: list[Any] = []

    def popen(self, args: Sequence[str], **popen_kwargs: Any) -> subprocess.Popen:
        return self.adopt(subprocess.Popen(list(args), **popen_kwargs))

    def adopt(self, proc: subprocess.Popen) -> subprocess.Popen:
        """Take a process started elsewhere into care."""
        self._popens.append(proc)
        return proc

    def sim(self, *args: str, **kwargs: Any):  # type: ignore[no-untyped-def]
        """A started `SimProcess(*args, **kwargs)` (waits for its startup line)."""
        from sitl_mock.runner import SimProcess

        sim = SimProcess(*args, **kwargs).__enter__()
        self._sims.append(sim)
        return sim

    def close(self) -> None:
        errors: list[BaseException] = []
        for sim in reversed(self._sims):
            try:
                sim.terminate()
            except Exception as exc:     # keep ending the others
                errors.append(exc)
        for proc in reversed(self._popens):
            try:
                end(proc)
            except Exception as exc:
                errors.append(exc)
        self._sims.clear()
        self._popens.clear()
        if errors:
            raise errors[0]
