"""A full disk while logging is one warning, and whatever writes goes on (/dev/full answers every write with
ENOSPC): the tlog, the BCI recording and the log file each stop writing, say so once, and never raise."""

from __future__ import annotations

import logging
import os

import pytest

from bci_adapters.replay import ReplayWriter
from gcs.app import logsetup
from gcs.core.types import BciCommand, Intent
from gcs.link.mavlink_link import TlogWriter

pytestmark = pytest.mark.skipif(not os.path.exists("/dev/full"), reason="needs /dev/full (Linux)")


def test_tlog_on_a_full_disk_warns_once_and_stops(caplog):
    tlog = TlogWriter("/dev/full")
    with caplog.at_level(logging.WARNING):
        for i in range(2000):  # beyond the write buffer: the write itself fails, not only the flush
            tlog.write(b"\xfd" + bytes(40), float(i) * 0.01)
            if i % 100 == 0:
                tlog.flush()
        tlog.close()
    assert tlog.failed is not None and "space" in tlog.failed.lower()
    warnings = [r for r in caplog.records if "tlog /dev/full: write failed" in r.getMessage()]
    assert len(warnings) == 1, [r.getMessage() for r in caplog.records]


def test_bci_recording_on_a_full_disk_warns_once_and_stops(caplog):
    rec = ReplayWriter("/dev/full", kind="jsonl", t0_s=0.0)
    with caplog.at_level(logging.WARNING):
        for i in range(5):
            rec.write(BciCommand(t_s=float(i), intent=Intent.FORWARD, confidence=0.9, source="test"))
        rec.close()
    assert rec.failed is not None and rec.written == 0
    warnings = [r for r in caplog.records if "--record /dev/full: write failed" in r.getMessage()]
    assert len(warnings) == 1, [r.getMessage() for r in caplog.records]


def test_log_file_on_a_full_disk_is_one_console_line_not_a_traceback_per_record(capsys):
    handler = logsetup._FileHandler("/dev/full", encoding="utf-8")
    logger = logging.getLogger("brainpilot.test.diskfull")
    logger.propagate = False
    logger.addHandler(handler)
    try:
        for i in range(5):
            logger.warning("record %d", i)
    finally:
        logger.removeHandler(handler)
        handler.close()
    err = capsys.readouterr().err
    assert err.count("write failed") == 1 and "file logging stops" in err, err
    assert "Traceback" not in err and "Logging error" not in err, err
    assert handler.failed is not None
