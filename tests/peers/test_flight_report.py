"""`brainpilot fly --report DIR`: one shared-control flight (fly's path, in-process mock, virtual time) writes
its figures, series and a markdown summary whose figures are the flight summary's."""

from __future__ import annotations

import csv

import pytest

from gcs.app.flight_report import write_report
from tests.peers.test_e2e_bci_flights import VIRTUAL, fly_args, run_flight

pytestmark = pytest.mark.needs("matplotlib")


def test_fly_report_writes_figures_series_and_a_summary_that_agree_with_the_flight(tmp_path):
    out = tmp_path / "report"
    run = run_flight(
        [
            "--control",
            "shared",
            "--bci",
            "sim:accuracy=0.75,period=0.5,latency=0.2,seed=3",
            "--duration",
            "30",
            "--report",
            str(out),
        ],
        VIRTUAL,
    )
    assert run.result.completed, run.result.exit_reason
    rec = run.prep.recorder
    written = write_report(rec, run.summary, run.prep.report_dir, run.prep.bci_spec)
    names = {p.name for p in written}
    assert names == {"path.png", "errors.png", "authority.png", "bci.png", "series.csv", "report.md"}
    for p in written:
        if p.suffix == ".png":
            assert p.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n" and p.stat().st_size > 10_000, p
    with (out / "series.csv").open() as f:
        rows = list(csv.DictReader(f))
    assert len(rows) > 300 and {r["holder"] for r in rows} >= {"brain", "assistant"}
    assert len(rec.handovers) == run.summary["switches"] >= 2
    assert sum(a == "received" for _, a, _, _ in rec.bci) == run.summary["bci_commands_received"]
    md = (out / "report.md").read_text()
    assert f"| hand-overs (switches) | {run.summary['switches']} |" in md
    assert f"| BCI commands received | {run.summary['bci_commands_received']} |" in md
    assert "nominal (the simulated decoder's accuracy" in md  # the ITR says where it comes from
    assert "![path](path.png)" in md


def test_report_dir_that_cannot_be_written_is_a_usage_error(tmp_path):
    from gcs.app.fly import prepare
    from gcs.core.errors import UserError

    blocker = tmp_path / "file"
    blocker.write_text("")
    with pytest.raises(UserError, match="--report"):
        prepare(fly_args("--report", str(blocker / "sub")))
