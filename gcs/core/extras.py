"""Optional packages: which pip extra of brainpilot brings each one, and the one check every feature calls.

Owns: the table of optional packages (`OPTIONAL`: top-level module → distribution and extra) and `require`,
which a feature calls before anything starts (before a link opens, a thread starts or a flight flies): it
raises `UserError` with one line naming the feature and the install command, so the user sees
`--bci lsl: needs pylsl, which is not installed; pip install 'brainpilot[lsl]'` and exit code 2, never a
traceback from a worker thread halfway through a flight. The check uses `importlib.util.find_spec` and does
not import the package (importing rerun or zenoh costs a second; the feature imports it when it runs).

rerun-sdk and matplotlib are core dependencies (`brainpilot demo` needs them), listed here too so that a
broken install still gets the one line; the `viz` extra names them as well, so the hint installs them.
Must not: import any optional package, or anything above `gcs.core`.
"""

from __future__ import annotations

import importlib.util
from dataclasses import dataclass

from gcs.core.errors import UserError


@dataclass(frozen=True)
class OptionalPackage:
    module: str  # the top-level module the code imports
    distribution: str  # the name on the package index
    extra: str  # the pip extra of brainpilot that installs it

    @property
    def install(self) -> str:
        return f"pip install 'brainpilot[{self.extra}]'"


# module -> package; the extras are declared in pyproject.toml ([project.optional-dependencies])
OPTIONAL: dict[str, OptionalPackage] = {
    p.module: p
    for p in (
        OptionalPackage("pylsl", "pylsl", "lsl"),
        OptionalPackage("pyxdf", "pyxdf", "xdf"),
        OptionalPackage("zenoh", "eclipse-zenoh", "bus"),
        OptionalPackage("rich", "rich", "tui"),
        OptionalPackage("rerun", "rerun-sdk", "viz"),
        OptionalPackage("matplotlib", "matplotlib", "viz"),
        OptionalPackage("scipy", "scipy", "study"),
        OptionalPackage("pyarrow", "pyarrow", "study"),
        OptionalPackage("tqdm", "tqdm", "study"),
        OptionalPackage("distributed", "dask", "study"),  # dask.distributed: `dask[distributed]` in the extra
        OptionalPackage("optuna", "optuna", "study"),
    )
}


def available(module: str) -> bool:
    """Whether the optional `module` can be imported (found on the path; not imported)."""
    try:
        return importlib.util.find_spec(module) is not None
    except (ImportError, ValueError):  # a parent package missing, or a module without a spec in sys.modules
        return False


def hint(module: str, feature: str) -> str:
    """The one line for `feature` when `module` is missing."""
    package = OPTIONAL[module]
    return f"{feature}: needs {package.distribution}, which is not installed; {package.install}"


def require(module: str, feature: str) -> None:
    """UserError (one line, exit 2) naming `feature` and the extra to install when `module` is missing.
    `module` must be one of `OPTIONAL` (a typo is a bug: KeyError)."""
    package = OPTIONAL[module]
    if not available(package.module):
        raise UserError(hint(module, feature))
