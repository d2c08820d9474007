"""Processes a test starts are always ended: terminated (SIGTERM), killed if they linger, reaped, pipes closed.

```python
with spawned([sys.executable, "-m", "gcs", "bci-publish", ...], stdout=PIPE, stderr=PIPE, text=True) as proc:
    ...                                   # ended and reaped on exit, also when the test fails
out, err = finish(proc)                   # or: wait for it to exit by itself (killed after `timeout`)

def test_x(processes):                    # the fixture (tests/conftest.py): ends everything at teardown
    proc = processes.popen([...], stdout=PIPE)
    sim = processes.sim("--autopilot", "px4", "--mavlink", f"udpout:127.0.0.1:{port}")   # a started SimProcess
```
`SimProcess` (`sitl_mock.runner.SimProcess`) is a context manager that ends its process and closes its pipe
(an unclosed pipe is a ResourceWarning, so an error, in whichever test the collector runs); `processes.sim(...)`
is for when a `with` block does not fit (a process started half-way through a test, or several at once).
"""

from __future__ import annotations

import os
import subprocess
from collections.abc import Iterator, Sequence
from contextlib import ExitStack, contextmanager
from typing import Any

from sitl_mock import runner

TERM_TIMEOUT_S = 5.0
MAX_LOAD_FACTOR = 8.0


def load_factor() -> float:
    """How oversubscribed the machine is now: the 1-minute load average per CPU, at least 1, at most
    MAX_LOAD_FACTOR (1 where there is no load average)."""
    try:
        per_cpu = os.getloadavg()[0] / (os.cpu_count() or 1)
    except OSError:  # no load average on this platform
        per_cpu = 1.0
    return min(MAX_LOAD_FACTOR, max(1.0, per_cpu))


def load_scaled(timeout_s: float) -> float:
    """`timeout_s` (a hang guard for a child that runs against the wall clock, sized for an idle machine)
    stretched by `load_factor()`. Beside CPU burners a 10 s sped-up flight has taken minutes; a limit like this
    only catches a hang, it never judges speed."""
    return timeout_s * load_factor()


def end(proc: subprocess.Popen, timeout_s: float = TERM_TIMEOUT_S, kill: bool = False) -> int | None:
    """End `proc` if it still runs (SIGTERM, then SIGKILL after `timeout_s`; `kill=True`: SIGKILL at once,
    a process that dies without a word), reap it, close its pipes; returns its exit code. Safe to call more
    than once."""
    try:
        if proc.poll() is None:
            if kill:
                proc.kill()
            else:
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
            end(proc, kill=True)


@contextmanager
def spawned(args: Sequence[str], **popen_kwargs: Any) -> Iterator[subprocess.Popen]:
    """`subprocess.Popen(args, **popen_kwargs)` for the duration of a `with` block, ended on exit (`end`)."""
    proc = subprocess.Popen(list(args), **popen_kwargs)
    try:
        yield proc
    finally:
        end(proc)


class SimProcess(runner.SimProcess):
    """`python -m sitl_mock ARGS`, ended (and its pipe closed) on leaving `with`; its startup limit (a hang guard:
    15 s for an idle machine) stretched by `load_factor()`, as a loaded machine has taken longer to start one."""

    def __init__(self, *args: str, startup_timeout_s: float = 15.0, env: dict | None = None) -> None:
        super().__init__(*args, startup_timeout_s=load_scaled(startup_timeout_s), env=env)


class Processes:
    """Every process started through it is ended at `close()` (the `processes` fixture's teardown), the last
    started first; one failing to end does not keep the others running."""

    def __init__(self) -> None:
        self._stack = ExitStack()

    def popen(self, args: Sequence[str], **popen_kwargs: Any) -> subprocess.Popen:
        return self.adopt(subprocess.Popen(list(args), **popen_kwargs))

    def adopt(self, proc: subprocess.Popen) -> subprocess.Popen:
        """Take a process started elsewhere into care."""
        self._stack.callback(end, proc)
        return proc

    def sim(self, *args: str, **kwargs: Any) -> SimProcess:
        """A started `SimProcess(*args, **kwargs)` (waits for its startup line)."""
        return self._stack.enter_context(SimProcess(*args, **kwargs))

    def close(self) -> None:
        self._stack.close()
