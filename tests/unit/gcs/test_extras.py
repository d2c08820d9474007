"""Optional packages: each feature that needs one says which extra to install, in one line, exit 2, before
anything connects or flies (gcs.core.extras). The package is made unimportable in-process
(`sys.modules[name] = None`); tests/peers/test_install.py checks the same from a real wheel without them."""

from __future__ import annotations

import logging
import re
import sys
import threading
import tomllib
from collections import deque
from pathlib import Path

import pytest

from gcs.app.cli import main
from gcs.core import extras
from gcs.core.errors import UserError
from tests.support import extras as test_extras

ROOT = Path(__file__).resolve().parents[3]
CONNECT = ["--connect", "udpin:127.0.0.1:9", "--heartbeat-timeout", "1"]


def _hide(monkeypatch: pytest.MonkeyPatch, module: str) -> None:
    monkeypatch.setitem(sys.modules, module, None)  # find_spec -> None, import -> ImportError


def test_require_names_the_feature_and_the_extra(monkeypatch):
    extras.require("rerun", "--rerun save=x.rrd")  # installed here: no error
    _hide(monkeypatch, "pylsl")
    assert not extras.available("pylsl")
    with pytest.raises(UserError) as info:
        extras.require("pylsl", "--bci lsl")
    assert str(info.value) == "--bci lsl: needs pylsl, which is not installed; pip install 'brainpilot[lsl]'"
    with pytest.raises(KeyError):
        extras.require("pyls", "--bci lsl")  # a typo is a bug, not a hint


def test_extras_agree_with_pyproject_and_the_test_markers():
    project = tomllib.loads((ROOT / "pyproject.toml").read_text())["project"]
    declared = project["optional-dependencies"]
    core = {re.split(r"[<>=!~ ;\[]", d, maxsplit=1)[0] for d in project["dependencies"]}
    for package in extras.OPTIONAL.values():
        pins = {re.split(r"[<>=!~ ;\[]", d, maxsplit=1)[0] for d in declared[package.extra]}
        assert package.distribution in pins, f"{package.distribution} not in the {package.extra!r} extra"
    for marker in test_extras.OPTIONAL.values():
        if marker.module in extras.OPTIONAL:
            assert marker.extra == extras.OPTIONAL[marker.module].extra, marker
    # the demo runs from a plain install: the recording and the plots are core; the rest stay extras
    assert {"rerun-sdk", "matplotlib"} <= core
    assert not {"pylsl", "eclipse-zenoh", "rich"} & core
    assert set(declared["all"][0].split("[")[1].rstrip("]").split(",")) == {"lsl", "xdf", "viz", "bus", "tui"}


@pytest.mark.parametrize(
    "hidden,argv,extra",
    [
        ("pylsl", ["fly", *CONNECT, "--control", "shared", "--bci", "lsl:name=Decoder"], "lsl"),
        ("zenoh", ["fly", *CONNECT, "--control", "shared", "--bci", "zenoh:brainpilot/bci"], "bus"),
        ("zenoh", ["fly", *CONNECT, "--zenoh", "tcp/127.0.0.1:7447"], "bus"),
        ("rich", ["fly", *CONNECT, "--status", "panel"], "tui"),
        ("rerun", ["fly", *CONNECT, "--rerun", "save=x.rrd"], "viz"),
        ("zenoh", ["bci-publish", "brainpilot/bci", "--label", "left"], "bus"),
        ("matplotlib", ["demo", "--no-compare", "--rerun", "off"], "viz"),
        ("rerun", ["demo", "--no-compare"], "viz"),
        ("matplotlib", ["experiment", "runway", "--controls", "auto", "--trials", "1"], "viz"),
    ],
)
def test_a_missing_extra_is_one_line_and_exit_2_before_anything_starts(
    hidden, argv, extra, monkeypatch, capsys, tmp_path
):
    monkeypatch.chdir(tmp_path)
    started = threading.active_count()
    _hide(monkeypatch, hidden)
    code = main([*argv, "--out", str(tmp_path / "out")] if argv[0] in ("demo", "experiment") else argv)
    out, err = capsys.readouterr()
    assert code == 2
    assert err.count("\n") == 1 and "Traceback" not in err, err
    assert f"pip install 'brainpilot[{extra}]'" in err
    assert "completed" not in out  # nothing flew
    assert not (tmp_path / "out").exists() and not (tmp_path / "x.rrd").exists()
    assert threading.active_count() == started  # no sink or link thread was started


def test_status_auto_without_rich_is_plain_lines_not_an_error(monkeypatch):
    from gcs.app.config import load_config
    from gcs.app.fly import _require_extras

    _hide(monkeypatch, "rich")
    _require_extras(load_config(None), "auto")  # `auto` falls back to plain lines: no error
    with pytest.raises(UserError, match=r"--status panel: .*brainpilot\[tui\]"):
        _require_extras(load_config(None), "panel")


def test_rerun_writer_without_rerun_logs_one_line_no_traceback(monkeypatch, caplog):
    from gcs.sinks.rerun.mode import parse_rerun_mode
    from gcs.sinks.rerun.worker import RecordingWriter

    errors: list[str] = []
    writer = RecordingWriter(
        parse_rerun_mode("save=never.rrd"), "t", None, False, 0, deque(), threading.Event(), 0.1, errors.append
    )
    _hide(monkeypatch, "rerun")
    with caplog.at_level(logging.WARNING, logger="gcs.sinks.rerun.worker"):
        writer.run()  # on the caller's thread here; the sink runs it on its own
    assert writer.failed and errors == []
    [record] = caplog.records
    assert record.exc_info is None and "brainpilot[viz]" in record.getMessage()
