"""Optional dependencies a test may need: `@pytest.mark.needs("lsl")` (or `pytestmark = pytest.mark.needs(...)`).

A marked test is skipped only when the dependency's module is not installed, with the reason naming the pip
extra that brings it (`pip install 'brainpilot[lsl]'`); when it is installed the test runs, and a broken
install fails it. Import the optional package inside the test (or a fixture), not at module level, so the
module still collects without it. Never use this (or `pytest.importorskip`) for brainpilot's own modules: a
missing module of ours is a bug to see, not a test to skip.
"""

from __future__ import annotations

import importlib.util
from dataclasses import dataclass


@dataclass(frozen=True)
class Optional:
    module: str  # the top-level module a test imports
    extra: str  # the pip extra of brainpilot that installs it

    @property
    def install(self) -> str:
        return f"pip install 'brainpilot[{self.extra}]'"


OPTIONAL: dict[str, Optional] = {
    "lsl": Optional("pylsl", "lsl"),
    "xdf": Optional("pyxdf", "xdf"),
    "zenoh": Optional("zenoh", "bus"),
    "rerun": Optional("rerun", "viz"),
    "matplotlib": Optional("matplotlib", "viz"),
    "rich": Optional("rich", "tui"),
    "mavsdk": Optional("mavsdk", "test"),
    "skfuzzy": Optional("skfuzzy", "test"),
    "mne": Optional("mne", "examples"),
    "sklearn": Optional("sklearn", "examples"),
    "scipy": Optional("scipy", "study"),
    "pyarrow": Optional("pyarrow", "study"),
    "tqdm": Optional("tqdm", "study"),
    "dask": Optional("distributed", "study"),
    "optuna": Optional("optuna", "study"),
}


def missing(names: tuple[str, ...]) -> str | None:
    """The skip reason if any of the named optional dependencies is absent, else None.
    An unknown name is an error (a typo must not skip a test)."""
    for name in names:
        try:
            dep = OPTIONAL[name]
        except KeyError:
            raise ValueError(
                f"@pytest.mark.needs({name!r}): unknown; one of {', '.join(OPTIONAL)} (tests/support/extras.py)"
            ) from None
        if importlib.util.find_spec(dep.module) is None:
            return f"needs {dep.module} (not installed): {dep.install}"
    return None
