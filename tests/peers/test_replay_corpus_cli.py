"""Every malformed replay file in the corpus stops `brainpilot fly` before it connects: exit 2 and one line
naming FILE:LINE and the field, no traceback."""

from pathlib import Path

import pytest

from gcs.app.cli import main

BAD = Path(__file__).resolve().parents[1] / "data" / "replay_bad"


@pytest.mark.parametrize("path", sorted(BAD.iterdir()), ids=lambda p: p.name)
def test_fly_rejects_each_malformed_replay_with_exit_2_and_one_line(path, capsys):
    code = main(
        ["fly", "--connect", "udpin:127.0.0.1:9", "--control", "shared", "--bci", f"replay:{path}", "--status", "off"]
    )
    err = capsys.readouterr().err.strip()
    assert code == 2
    assert len(err.splitlines()) == 1 and "Traceback" not in err
    assert f"{path}:" in err and "field '" in err
