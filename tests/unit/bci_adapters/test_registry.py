"""Spec parsing, entry-point discovery (including a third-party plugin) and one-line errors."""

from __future__ import annotations

import subprocess
import sys
from pathlib import Path

import pytest

from bci_adapters import registry
from bci_adapters.registry import open_adapter, parse_spec
from bci_adapters.replay import ReplayAdapter
from gcs.core.clock import run
from gcs.core.errors import UserError
from gcs.core.types import Intent

ROOT = Path(__file__).resolve().parents[3]
PLUGIN = ROOT / "tests" / "data" / "plugin_pkg"


def test_parse_spec():
    assert parse_spec("keyboard") == ("keyboard", "")
    assert parse_spec(" lsl:name=X,timeout=2 ") == ("lsl", "name=X,timeout=2")
    assert parse_spec("replay:C:/data/x.csv") == ("replay", "C:/data/x.csv")
    for bad in ("", "   ", ":x", "bad name:x"):
        with pytest.raises(UserError):
            parse_spec(bad)


def test_builtin_adapters_are_registered():
    names = set(registry.available())
    assert {"lsl", "keyboard", "replay", "zenoh", "sim"} <= names
    assert isinstance(open_adapter(f"replay:{ROOT / 'docs/examples/replay_square.csv'}"), ReplayAdapter)


def test_unknown_adapter_lists_known_ones():
    with pytest.raises(UserError) as info:
        open_adapter("telepathy:strength=9")
    msg = str(info.value)
    assert "unknown adapter 'telepathy'" in msg and "lsl" in msg and "replay" in msg and "\n" not in msg


def _install_plugin(tmp_path: Path, monkeypatch: pytest.MonkeyPatch, target: str) -> None:
    """Make the plugin importable and visible to importlib.metadata, as `pip install` would."""
    dist = tmp_path / "brainpilot_test_plugin-0.1.0.dist-info"
    dist.mkdir()
    (dist / "METADATA").write_text("Metadata-Version: 2.1\nName: brainpilot-test-plugin\nVersion: 0.1.0\n")
    (dist / "entry_points.txt").write_text(f"[brainpilot.bci_adapters]\nmyplugin = {target}\n")
    monkeypatch.syspath_prepend(str(tmp_path))
    monkeypatch.syspath_prepend(str(PLUGIN))


def test_third_party_plugin_found_by_spec_name(tmp_path, monkeypatch):
    with pytest.raises(UserError, match="unknown adapter 'myplugin'"):
        open_adapter("myplugin:n=2")
    _install_plugin(tmp_path, monkeypatch, "brainpilot_test_plugin:CountdownAdapter")
    assert "myplugin" in registry.available()
    adapter = open_adapter("myplugin:n=4,label=left")
    assert type(adapter).__name__ == "CountdownAdapter"

    async def main():
        async with adapter:
            return [c async for c in adapter.commands()]

    cmds = run(main(), float("inf"))
    assert [c.intent for c in cmds] == [Intent.LEFT] * 4
    assert [round(c.t_s, 6) for c in cmds] == [0.1, 0.2, 0.3, 0.4]
    with pytest.raises(UserError, match="myplugin"):
        open_adapter("myplugin:label=jump")  # the plugin's own validation, still one line


def test_plugin_that_fails_to_import_is_a_user_error(tmp_path, monkeypatch):
    _install_plugin(tmp_path, monkeypatch, "no_such_module_xyz:Adapter")
    with pytest.raises(UserError, match="adapter unavailable"):
        open_adapter("myplugin")


def test_validate_cli_exit_codes():
    good = subprocess.run(
        [sys.executable, "-m", "bci_adapters.registry", "replay:docs/examples/replay_demo.jsonl,speed=2"],
        capture_output=True,
        text=True,
        cwd=ROOT,
        timeout=30,
    )
    assert good.returncode == 0 and "ReplayAdapter" in good.stdout
    bad = subprocess.run(
        [sys.executable, "-m", "bci_adapters.registry", "replay:tests/data/replay_bad/unknown_label.csv"],
        capture_output=True,
        text=True,
        cwd=ROOT,
        timeout=30,
    )
    assert bad.returncode == 2 and "Traceback" not in bad.stderr
    assert bad.stderr.strip() == (
        "error: tests/data/replay_bad/unknown_label.csv:4: field 'label': expected a known "
        "label (forward, left, right, up, down, hover, yaw_left, yaw_right, land), got 'jump'"
    )
