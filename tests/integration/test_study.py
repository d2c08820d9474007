"""`brainpilot study run` end to end on short flights (a 15 m line, 3 m up): the reports; a study killed with
SIGKILL halfway and resumed flies no flight twice and ends with the file an uninterrupted run writes; the
same per-flight rows on a Dask LocalCluster as on local worker processes."""

from __future__ import annotations

import csv
import os
import subprocess
import sys
import time
from pathlib import Path

import pytest

from gcs.app.cli import main
from gcs.app.study_store import PARQUET_FILE, RESULTS_FILE

pytestmark = [
    pytest.mark.needs("scipy", "pyarrow", "tqdm", "matplotlib"),
    pytest.mark.timeout(900),
    pytest.mark.xdist_group("study"),  # one worker: the tests share the `reference` run
]

ROOT = Path(__file__).resolve().parents[2]
STUDY = """\
[study]
name = "short"
trials = 2
seed = 5

[operator]
accuracy = [0.7, 0.9]

[environment]
track = "line"
speed_m_s = 4.0
altitude_m = 3.0

[environment.dims.line]
length_m = 15.0

[control]
modes = ["brain", "shared", "auto"]
"""
FLIGHTS = 2 * (2 * 2 + 1)  # trials x (2 accuracies x 2 BCI modes + auto)


def _rows(out: Path) -> list[dict[str, str]]:
    with open(out / RESULTS_FILE, newline="") as f:
        return list(csv.DictReader(f))


@pytest.fixture(scope="module")
def reference(tmp_path_factory):
    """The uninterrupted run (2 local worker processes)."""
    tmp = tmp_path_factory.mktemp("study")
    (tmp / "short.toml").write_text(STUDY)
    out = tmp / "ref"
    code = main(["study", "run", str(tmp / "short.toml"), "--out", str(out), "--jobs", "2"])
    return code, tmp / "short.toml", out


def test_writes_the_results_summary_paired_tests_and_plots(reference):
    code, _, out = reference
    assert code == 0
    rows = _rows(out)
    assert len(rows) == FLIGHTS and len({r["flight_id"] for r in rows}) == FLIGHTS
    assert all(r["error"] == "" and r["flight_completed"] == "true" for r in rows)
    assert {r["arm"] for r in rows} == {"brain", "shared", "auto"}
    brain = [float(r["bci_authority_fraction"]) for r in rows if r["arm"] == "brain"]
    assert all(b == 1.0 for b in brain)
    import pyarrow.parquet as pq

    table = pq.read_table(out / PARQUET_FILE)
    assert table.num_rows == FLIGHTS and table.schema.field("rms_cross_track_m").type == "double"
    assert table.column("flight_id").to_pylist() == [r["flight_id"] for r in rows]  # the same, in study order
    summary = (out / "summary.md").read_text()
    assert "95 %" in summary and "wilcoxon_p" in summary
    with open(out / "paired.csv", newline="") as f:
        pairs = {(p["arm_a"], p["arm_b"]): p for p in csv.DictReader(f)}
    assert int(pairs[("brain", "shared")]["pairs"]) == 4  # same seed and accuracy
    assert int(pairs[("brain", "auto")]["pairs"]) == 4  # auto's flight of that seed, for each accuracy
    assert float(pairs[("brain", "auto")]["mean_diff_m"]) > 0  # the brain alone flies further off than auto
    for name in ("error_vs_accuracy.png", "error_vs_authority.png", "summary.csv", "study.toml"):
        assert (out / name).stat().st_size > 100, name


def test_rerunning_a_finished_study_flies_nothing(reference, capsys):
    _, study, out = reference
    before = (out / RESULTS_FILE).read_bytes()
    assert main(["study", "run", str(study), "--out", str(out), "--jobs", "1"]) == 0
    err = capsys.readouterr().err
    assert f"{FLIGHTS} flights, {FLIGHTS} already in" in err and "0 to fly" in err
    assert (out / RESULTS_FILE).read_bytes() == before


def test_killed_halfway_it_resumes_without_flying_a_flight_twice(reference, processes, tmp_path):
    _, study, ref = reference
    out = tmp_path / "killed"
    env = {**os.environ, "PYTHONPATH": str(ROOT)}
    cmd = [sys.executable, "-m", "gcs.app.cli", "study", "run", str(study), "--out", str(out), "--jobs", "1"]
    proc = processes.popen(cmd, env=env, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    deadline = time.monotonic() + 600
    while time.monotonic() < deadline and proc.poll() is None:
        if (out / RESULTS_FILE).exists() and len(_rows(out)) >= 4:
            break
        time.sleep(0.2)
    assert proc.poll() is None, "the study ended before it could be killed"
    proc.kill()  # SIGKILL: no chance to clean up
    proc.wait(30)
    flown = {r["flight_id"] for r in _rows(out)}
    assert 4 <= len(flown) < FLIGHTS
    assert main(["study", "run", str(study), "--out", str(out), "--jobs", "2"]) == 0
    rows = _rows(out)
    assert len(rows) == FLIGHTS and len({r["flight_id"] for r in rows}) == FLIGHTS  # none twice
    assert (out / RESULTS_FILE).read_bytes() == (ref / RESULTS_FILE).read_bytes()  # as if never interrupted
    import pyarrow.parquet as pq

    assert pq.read_table(out / PARQUET_FILE).equals(pq.read_table(ref / PARQUET_FILE))


@pytest.mark.needs("dask")
def test_a_dask_cluster_gives_the_same_rows_as_local_processes(reference, tmp_path):
    from distributed import LocalCluster

    _, study, ref = reference
    out = tmp_path / "dask"
    with LocalCluster(
        n_workers=2, threads_per_worker=1, processes=True, dashboard_address=None, host="127.0.0.1"
    ) as cluster:
        code = main(["study", "run", str(study), "--out", str(out), "--executor", f"dask:{cluster.scheduler_address}"])
    assert code == 0
    assert _rows(out) == _rows(ref)
    assert (out / RESULTS_FILE).read_bytes() == (ref / RESULTS_FILE).read_bytes()


@pytest.mark.needs("dask")
def test_an_unreachable_scheduler_is_one_line(reference, tmp_path, capsys):
    import socket

    from tests.support.ports import free_port

    _, study, _ = reference
    address = f"tcp://127.0.0.1:{free_port(socket.SOCK_STREAM)}"
    t0 = time.monotonic()
    assert main(["study", "run", str(study), "--out", str(tmp_path), "--executor", f"dask:{address}"]) == 2
    err = capsys.readouterr().err
    assert f"--executor dask:{address}: cannot reach the scheduler" in err and "Traceback" not in err
    assert time.monotonic() - t0 < 60
