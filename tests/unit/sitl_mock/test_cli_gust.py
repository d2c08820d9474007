"""`--gust` has one default rule for `brainpilot sim` and `brainpilot experiment runway`: a third of the
steady wind speed (sitl_mock.dynamics.default_gust_m_s), so no gusts in calm air."""

from __future__ import annotations

import argparse

import pytest

from sitl_mock import cli
from sitl_mock.dynamics import default_gust_m_s


def _sim_gust(*argv: str) -> float:
    parser = argparse.ArgumentParser()
    cli.configure(parser)
    return cli._validate(parser.parse_args(list(argv)))["gust"]


def test_sim_gust_defaults_to_a_third_of_the_wind_speed():
    assert _sim_gust() == 0.0
    assert _sim_gust("--wind", "0,3,0") == pytest.approx(1.0)
    assert _sim_gust("--wind", "3,4,0") == pytest.approx(5.0 / 3.0)
    assert _sim_gust("--wind", "0,3,0", "--gust", "0") == 0.0  # an explicit value wins
    assert _sim_gust("--wind", "0,3,0", "--gust", "2.5") == 2.5


def test_experiment_uses_the_same_rule(monkeypatch, tmp_path):
    from gcs.app import experiment

    seen: dict = {}

    def matrix(*args, **kwargs):  # stop after the matrix is built: only its gust matters here
        seen.update(kwargs)
        raise SystemExit(0)

    monkeypatch.setattr(experiment, "build_matrix", matrix)
    parser = argparse.ArgumentParser()
    experiment.configure(parser)
    args = parser.parse_args(["runway", "--wind", "3,4,0", "--out", str(tmp_path)])
    with pytest.raises(SystemExit):
        experiment.run(args)
    assert seen["gust_m_s"] == default_gust_m_s((3.0, 4.0, 0.0)) == _sim_gust("--wind", "3,4,0")
