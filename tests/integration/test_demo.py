"""`brainpilot demo` flies the shared-control lap, prints the metrics table and saves a Rerun recording."""

import json

from gcs.app.cli import main


def test_demo_prints_the_table_and_saves_a_recording(tmp_path, capsys):
    rrd = tmp_path / "demo.rrd"
    code = main(["demo", "--no-compare", "--rerun", f"save={rrd}", "--out", str(tmp_path / "out")])
    out = capsys.readouterr().out
    assert code == 0
    assert "| shared | 0.80 | 1 | 100% |" in out and f"Rerun recording: {rrd}" in out
    assert rrd.stat().st_size > 100_000
    (run,) = json.loads((tmp_path / "out" / "summary.json").read_text())
    assert run["control"] == "shared" and run["completed"] and run["bci_commands_received"] > 100
    assert (tmp_path / "out" / "paths_top.png").exists()
