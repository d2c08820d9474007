"""The suite's bounded fuzz run: every target on a fixed number of hypothesis cases (derandomized, so the same
cases every run) plus its seeds and every regression input in `tests/data/fuzz/<target>/` (each one a crash a
fuzz run found, fixed since). `make fuzz` (`python -m tests.fuzz`) is the long run."""

from __future__ import annotations

from collections.abc import Iterator
from pathlib import Path

import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from tests.fuzz import targets

# cases per target: a few hundred to a thousand; ~16 s of CPU in all (under a minute on the loaded 2-core machine)
BOUNDED_CASES = {
    "gcs_mavlink": 800,
    "envelope": 1000,
    "control_law": 400,
    "mock_mavlink": 400,
    "replay": 800,
    "config_toml": 600,
    "bci_spec": 400,
    "connect_url": 800,
    "zenoh_payload": 800,
    "lsl_sample": 800,
}
NEEDS = {"bci_spec": ("zenoh",), "lsl_sample": ("lsl",)}


def _param(name: str, *values: object) -> object:
    marks = [pytest.mark.needs(*NEEDS[name])] if name in NEEDS else []
    return pytest.param(*values, marks=marks, id=str(values[-1]) if len(values) > 1 else name)


@pytest.fixture(autouse=True)
def fresh_rigs() -> Iterator[None]:
    targets.reset()
    yield
    targets.reset()


def test_every_target_has_a_bounded_run() -> None:
    assert set(BOUNDED_CASES) == set(targets.TARGETS)


@pytest.mark.parametrize("name", [_param(n, n) for n in targets.TARGETS])
def test_bounded(name: str) -> None:
    target = targets.TARGETS[name]
    for seed in targets.seeds(name):
        targets.run_target(target, seed)

    @settings(
        max_examples=BOUNDED_CASES[name],
        derandomize=True,
        deadline=None,
        database=None,
        suppress_health_check=[HealthCheck.too_slow, HealthCheck.data_too_large],
    )
    @given(st.binary(max_size=target.max_len))
    def fuzz(data: bytes) -> None:
        targets.run_target(target, data)

    fuzz()


REGRESSION_CASES = [_param(p.parent.name, p.parent.name, p) for n in targets.TARGETS for p in targets.regressions(n)]


@pytest.mark.parametrize(("name", "path"), REGRESSION_CASES)
def test_regression(name: str, path: Path) -> None:
    """A crash once found, replayed on a fresh rig: it must pass now."""
    targets.run_target(targets.TARGETS[name], path.read_bytes())


def test_regressions_exist_for_the_bugs_found() -> None:
    assert {p.parent.name for n in targets.TARGETS for p in targets.regressions(n)} >= {
        "gcs_mavlink",
        "envelope",
        "bci_spec",
    }


def test_the_mavlink_target_catches_a_nan_position() -> None:
    """The invariant is live: a NaN LOCAL_POSITION_NED reaching the state fails the target."""
    from gcs.core.types import VehicleState

    bad = VehicleState(t_s=0.0, pos_ned_m=(float("nan"), 0.0, 0.0))
    with pytest.raises(AssertionError, match="non-finite position"):
        targets.check_vehicle_state(bad)
