"""liblsl's INFO lines ("Loaded default config") stay off stderr in our processes; a user's LSL config wins.

Each case runs in a fresh interpreter: liblsl reads its configuration once per process.
"""

from __future__ import annotations

import os
import subprocess
import sys
from pathlib import Path

import pytest

from bci_adapters import lsl

pytestmark = pytest.mark.needs("lsl")

ROOT = Path(__file__).resolve().parents[3]
NOISE = "Loaded default config"

# what a decoder's outlet and our inlet do: describe, open an outlet, resolve
USE_LSL = """
import pylsl
outlet = pylsl.StreamOutlet(pylsl.StreamInfo("bp-quiet", "Markers", 1, 0.0, "string", "bp-quiet-src"))
pylsl.resolve_bypred("name='bp-quiet-absent'", 0, 0.2)
del outlet
"""


def run(parts: list[str], tmp_path: Path, **env: str) -> subprocess.CompletedProcess[str]:
    """The code `parts` in a fresh interpreter with no LSL configuration of the user's (own HOME, working dir)."""
    home = tmp_path / "home"
    home.mkdir(exist_ok=True)
    (tmp_path / "tmp").mkdir(exist_ok=True)
    base = {k: v for k, v in os.environ.items() if k != "LSLAPICFG"}
    base.update(HOME=str(home), TMPDIR=str(tmp_path / "tmp"), PYTHONPATH=os.pathsep.join([str(ROOT), *sys.path]))
    base.update(env)
    return subprocess.run(
        [sys.executable, "-c", "\n".join(parts)],
        cwd=tmp_path,
        env=base,
        capture_output=True,
        text=True,
        timeout=60,
    )


@pytest.fixture(autouse=True)
def _no_system_config():
    if os.path.isfile("/etc/lsl_api/lsl_api.cfg"):
        pytest.skip("this machine has /etc/lsl_api/lsl_api.cfg: liblsl's log level is its owner's")


def test_without_us_liblsl_prints_its_info_line(tmp_path):
    """The control: plain pylsl on this machine does print the line the adapter suppresses."""
    r = run([USE_LSL], tmp_path)
    assert r.returncode == 0, r.stderr
    assert NOISE in r.stderr


OPEN_THE_ADAPTER = """
import asyncio
from bci_adapters.lsl import LslAdapter

async def main():
    async with LslAdapter.from_spec("name=bp-quiet-absent,nowait"):
        await asyncio.sleep(0.5)  # the adapter's thread resolves meanwhile

asyncio.run(main())
"""

AS_OLDER_PYLSL = """
import os
import pylsl
del pylsl.set_config_content  # as pylsl < 1.18.2
from bci_adapters.lsl import quiet_liblsl
quiet_liblsl()
assert "LSLAPICFG" not in os.environ  # no child process inherits it
"""


def test_the_adapter_leaves_stderr_empty(tmp_path):
    r = run([OPEN_THE_ADAPTER, USE_LSL, "print('ok')"], tmp_path)
    assert r.returncode == 0, r.stderr
    assert r.stdout.strip() == "ok"
    assert r.stderr == ""


def test_older_pylsl_fall_back_to_lslapicfg_for_a_moment_only(tmp_path):
    r = run([AS_OLDER_PYLSL, USE_LSL, "print(sorted(os.listdir(os.environ['TMPDIR'])))"], tmp_path)
    assert r.returncode == 0, r.stderr
    assert r.stderr == ""
    assert r.stdout.strip() == "[]"  # the temporary config file is gone


@pytest.mark.parametrize("where", ["LSLAPICFG", "cwd", "home"])
def test_a_user_configuration_keeps_its_own_log_level(tmp_path, where):
    cfg = "[log]\nlevel = 0\n"  # INFO, liblsl's default
    env = {}
    if where == "LSLAPICFG":
        (tmp_path / "mine.cfg").write_text(cfg)
        env["LSLAPICFG"] = str(tmp_path / "mine.cfg")
    elif where == "cwd":
        (tmp_path / "lsl_api.cfg").write_text(cfg)
    else:
        (tmp_path / "home" / "lsl_api").mkdir(parents=True)
        (tmp_path / "home" / "lsl_api" / "lsl_api.cfg").write_text(cfg)
    r = run(["from bci_adapters.lsl import quiet_liblsl\nquiet_liblsl()", USE_LSL], tmp_path, **env)
    assert r.returncode == 0, r.stderr
    assert "Configuration loaded from" in r.stderr  # liblsl read the user's file, at the user's level


def test_user_lsl_config_follows_liblsls_search_order(tmp_path, monkeypatch):
    monkeypatch.delenv("LSLAPICFG", raising=False)
    monkeypatch.setenv("HOME", str(tmp_path / "home"))
    monkeypatch.chdir(tmp_path)
    assert lsl.user_lsl_config() is None
    (tmp_path / "home" / "lsl_api").mkdir(parents=True)
    (tmp_path / "home" / "lsl_api" / "lsl_api.cfg").write_text("")
    assert lsl.user_lsl_config() == str(tmp_path / "home" / "lsl_api" / "lsl_api.cfg")
    (tmp_path / "lsl_api.cfg").write_text("")
    assert lsl.user_lsl_config() == "lsl_api.cfg"
    monkeypatch.setenv("LSLAPICFG", "/somewhere/else.cfg")
    assert lsl.user_lsl_config() == "/somewhere/else.cfg"
