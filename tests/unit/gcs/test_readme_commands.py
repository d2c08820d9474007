"""README.md's command list names every `brainpilot` subcommand (gcs.app.cli.SUBCOMMANDS), and shows the pip
way next to `make demo` / `make test`."""

from __future__ import annotations

import re
from pathlib import Path

from gcs.app.cli import SUBCOMMANDS

README = Path(__file__).resolve().parents[3] / "README.md"


def test_readme_lists_every_subcommand():
    text = README.read_text()
    listed = set(re.findall(r"`brainpilot ([a-z][a-z-]*)", text))
    missing = sorted(set(SUBCOMMANDS) - listed)
    assert not missing, f"README.md's command list misses: {', '.join(missing)}"


def test_readme_shows_pip_next_to_make():
    text = README.read_text()
    quick = text[text.index("## Quick start") : text.index("## What is inside")]
    for line in (
        "make demo",
        "make test",
        "pip install brainpilot",
        "brainpilot demo",
        "pip install 'brainpilot[all]'",
    ):
        assert line in quick, line
