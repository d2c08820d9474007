"""Shared control with the predicting arbiter and a hand-over ramp (`[control.switching] judge = "predicted"`,
`handover_ramp_s`) flies a whole flight on the mock, and the flight summary says how it judged."""

from controllers.shared import ControlConfig
from gcs.app import experiment, tune


def _fly(overrides):
    control = tune.with_overrides(ControlConfig(), overrides)
    spec = experiment.RunSpec(
        control="shared",
        accuracy=0.7,
        trial=0,
        seed=4,
        track="line",
        speed_m_s=5.0,
        keep_series=False,
        control_config=control,
    )
    (rec,) = experiment.run_matrix([spec], 1)
    return rec


def test_predicted_judge_with_a_ramp_flies_and_is_reported_in_the_summary():
    paper = _fly({})
    pred = _fly({"switching.judge": "predicted", "switching.horizon_s": 1.5, "switching.handover_ramp_s": 0.5})
    for rec in (paper, pred):
        assert rec["completed"], rec["exit_reason"]
        assert rec["switches"] > 0 and 0.0 < rec["bci_authority_fraction"] < 1.0
    assert paper["arbiter"] == {
        "judge": "current",
        "horizon_s": None,
        "handover_ramp_s": 0.0,
        "switches_on_prediction": 0,
    }
    arb = pred["arbiter"]
    assert (arb["judge"], arb["horizon_s"], arb["handover_ramp_s"]) == ("predicted", 1.5, 0.5)
    # the prediction decided hand-overs the current status alone would not have made
    assert 0 < arb["switches_on_prediction"] <= pred["switches"]
    assert pred["max_cross_track_m"] < paper["max_cross_track_m"]
