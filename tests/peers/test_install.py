"""A plain `pip install` works: the built wheel (not an editable install) in a fresh venv, with no extras.

`brainpilot --help` and `brainpilot demo` (three flights, a Rerun recording, plots, the table) run with no
traceback; each feature that lives in an extra (`--bci lsl:…`, `--bci zenoh:…`, `--zenoh`, `--status panel`,
`bci-publish`, the zenoh viewer) gives the one-line hint naming its extra and exits 2 before connecting.

Speed (~1 min warm): the wheel's dependencies are downloaded once (`pip download`, ~30 s) into a wheel cache
under pytest's cache dir (`.pytest_cache/d/brainpilot-wheels`; a session tmp dir with `-p no:cacheprovider`)
and installed from it with `--no-index`; the cache is refilled from the index only when it no longer
satisfies the wheel (a new dependency or pin). The venv is made `--without-pip`: this interpreter's pip
installs into it (`pip --python`). Every process is waited for (`finish`); the venv and the source copy are
in pytest tmp dirs, removed by pytest.
"""

from __future__ import annotations

import os
import shutil
import subprocess
import sys
from pathlib import Path

import pytest

from tests.support.procs import finish

# a cold wheel cache: ~1 min more; one xdist worker runs the module, so its tests share one wheel, venv and install
pytestmark = [pytest.mark.install, pytest.mark.timeout(300), pytest.mark.xdist_group("install")]

ROOT = Path(__file__).resolve().parents[2]
PACKAGES = ("gcs", "bci_adapters", "controllers", "sitl_mock")
PIP_TIMEOUT_S = 300.0


def _env() -> dict[str, str]:
    """The environment of a user's shell: none of this checkout on the path, no user site, no venv."""
    env = {k: v for k, v in os.environ.items() if k not in ("PYTHONPATH", "VIRTUAL_ENV", "PYTHONHOME")}
    env["PYTHONNOUSERSITE"] = "1"
    env.pop("PYTHONDONTWRITEBYTECODE", None)  # the venv is a tmp dir: cache what the first command compiles
    env["NO_COLOR"] = "1"
    env.pop("DISPLAY", None)  # no viewer is spawned; the demo saves its recording
    env.pop("WAYLAND_DISPLAY", None)
    return env


def _run(args: list[str], cwd: Path, timeout: float = 60.0) -> subprocess.CompletedProcess[str]:
    proc = subprocess.Popen(args, cwd=cwd, env=_env(), stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    out, err = finish(proc, timeout=timeout)
    return subprocess.CompletedProcess(args, proc.returncode, out, err)


def _pip(*args: str, cwd: Path) -> subprocess.CompletedProcess[str]:
    return _run([sys.executable, "-m", "pip", "--disable-pip-version-check", *args], cwd, PIP_TIMEOUT_S)


@pytest.fixture(scope="module")
def venv_bin(request: pytest.FixtureRequest, tmp_path_factory: pytest.TempPathFactory) -> Path:
    tmp = tmp_path_factory.mktemp("install")
    # build from a copy: building in place leaves build/ and *.egg-info in the checkout
    src = tmp / "src"
    src.mkdir()
    for name in ("pyproject.toml", "README.md", "LICENSE"):
        shutil.copy2(ROOT / name, src / name)
    for package in PACKAGES:
        shutil.copytree(ROOT / package, src / package, ignore=shutil.ignore_patterns("__pycache__", "*.pyc"))
    built = _pip("wheel", "--no-deps", "-q", "-w", str(tmp / "dist"), str(src), cwd=tmp)
    assert built.returncode == 0, built.stderr
    [wheel] = (tmp / "dist").glob("brainpilot-*.whl")

    cache = getattr(request.config, "cache", None)
    wheels = cache.mkdir("brainpilot-wheels") if cache is not None else tmp_path_factory.mktemp("wheels")
    venv = tmp / "venv"
    made = _run([sys.executable, "-m", "venv", "--without-pip", str(venv)], tmp)
    assert made.returncode == 0, made.stderr
    python = venv / "bin" / "python"
    install = ["--python", str(python), "install", "-q", "--no-compile", "--no-index", "--find-links", str(wheels)]
    done = _pip(*install, str(wheel), cwd=tmp)
    if done.returncode != 0:  # the cache misses something: fill it from the index, once
        fetched = _pip("download", "-q", "-d", str(wheels), str(wheel), cwd=tmp)
        assert fetched.returncode == 0, fetched.stderr
        for stale in wheels.glob("brainpilot-*.whl"):
            stale.unlink()  # only the dependencies are cached; ours is built fresh every time
        done = _pip(*install, str(wheel), cwd=tmp)
    assert done.returncode == 0, done.stderr
    return venv / "bin"


def _no_traceback(result: subprocess.CompletedProcess[str]) -> None:
    assert "Traceback" not in result.stdout + result.stderr, result.stdout + result.stderr


def test_the_wheel_holds_no_extras_and_runs_from_site_packages(venv_bin, tmp_path):
    probe = _run(
        [
            str(venv_bin / "python"),
            "-c",
            "import importlib.util as u, gcs; "
            "print(gcs.__file__); print(*(u.find_spec(m) is not None for m in ('pylsl', 'zenoh', 'rich', 'rerun')))",
        ],
        tmp_path,
    )
    where, found = probe.stdout.splitlines()
    assert "site-packages" in where and str(ROOT) not in where  # the wheel, not this checkout
    assert found == "False False False True"  # no extra installed; rerun-sdk is a core dependency


def test_help_and_version(venv_bin, tmp_path):
    helped = _run([str(venv_bin / "brainpilot"), "--help"], tmp_path)
    assert helped.returncode == 0
    _no_traceback(helped)
    for command in ("sim", "fly", "experiment", "demo", "param", "config", "kill", "bci-publish"):
        assert command in helped.stdout
    version = _run([str(venv_bin / "brainpilot"), "--version"], tmp_path)
    assert version.returncode == 0 and version.stdout.split()[0] == "brainpilot" and "unknown" not in version.stdout


def test_demo_prints_its_table_and_writes_its_recording(venv_bin, tmp_path):
    demo = _run([str(venv_bin / "brainpilot"), "demo"], tmp_path, timeout=180.0)
    _no_traceback(demo)
    assert demo.returncode == 0, demo.stderr
    table = [line for line in demo.stdout.splitlines() if line.startswith("| ")]
    assert [line.split("|")[1].strip() for line in table[1:]] == ["brain", "shared", "auto"]  # header + 3 rows
    assert (tmp_path / "demo.rrd").stat().st_size > 10_000
    for name in ("summary.json", "results.md", "results.csv", "paths_top.png", "cross_track.png"):
        assert (tmp_path / "demo_out" / name).stat().st_size > 0, name


CONNECT = ["--connect", "udpin:127.0.0.1:9", "--heartbeat-timeout", "1"]


@pytest.mark.parametrize(
    "argv,extra",
    [
        (["brainpilot", "fly", *CONNECT, "--control", "shared", "--bci", "lsl:name=Decoder"], "lsl"),
        (["brainpilot", "fly", *CONNECT, "--control", "shared", "--bci", "zenoh:brainpilot/bci"], "bus"),
        (["brainpilot", "fly", *CONNECT, "--zenoh", "tcp/127.0.0.1:7447"], "bus"),
        (["brainpilot", "fly", *CONNECT, "--status", "panel"], "tui"),
        (["brainpilot", "fly", *CONNECT, "--lsl-out"], "lsl"),
        (["brainpilot", "lsl", "list"], "lsl"),
        (["brainpilot", "bci-publish", "brainpilot/bci", "--label", "left"], "bus"),
        (["python", "-m", "gcs.sinks.zenoh", "--connect", "tcp/127.0.0.1:7447", "--count", "1"], "bus"),
    ],
)
def test_each_extra_missing_is_one_line_and_exit_2(venv_bin, tmp_path, argv, extra):
    result = _run([str(venv_bin / argv[0]), *argv[1:]], tmp_path)
    _no_traceback(result)
    assert result.returncode == 2, result.stdout + result.stderr
    assert result.stderr.count("\n") == 1 and f"pip install 'brainpilot[{extra}]'" in result.stderr
    assert result.stdout == ""  # nothing started: no flight line, no status
