"""`brainpilot --version`: the installed distribution's version on stdout, exit 0, before any subcommand."""

from __future__ import annotations

import importlib.metadata

import pytest

from gcs.app import cli


def _installed() -> str | None:
    try:
        return importlib.metadata.version("brainpilot")
    except importlib.metadata.PackageNotFoundError:
        return None


def test_version_flag_prints_the_distribution_version_and_exits_0(capsys):
    with pytest.raises(SystemExit) as exc:
        cli.build_parser().parse_args(["--version"])
    assert exc.value.code == 0
    out = capsys.readouterr().out.strip()
    assert out == f"brainpilot {_installed() or 'unknown'}"


def test_version_flag_through_main_needs_no_subcommand(capsys):
    with pytest.raises(SystemExit) as exc:
        cli.main(["--version"])
    assert exc.value.code == 0
    assert capsys.readouterr().out.startswith("brainpilot ")


@pytest.mark.skipif(_installed() is None, reason="brainpilot is not installed in this environment")
def test_the_installed_version_is_a_release_number():
    parts = cli.version().split(".")
    assert len(parts) >= 2 and all(p.isdigit() for p in parts[:2])


def test_a_source_tree_that_is_not_installed_says_unknown(monkeypatch):
    def missing(name: str) -> str:
        raise importlib.metadata.PackageNotFoundError(name)

    monkeypatch.setattr(importlib.metadata, "version", missing)
    assert cli.version() == "unknown"
