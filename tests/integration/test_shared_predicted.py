"""Shared control with the predicting arbiter and a hand-over ramp (`[control.switching] judge = "predicted"`,
`handover_ramp_s`) and with the operator-reliability adaptation (`adapt = "reliability"`) flies a whole flight on
the mock, and the flight summary says how it judged."""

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
        "adapt": "off",
        "reliability": None,
        "commands_judged": None,
        "commands_leading_out": None,
        "adaptation_mean": None,
    }
    arb = pred["arbiter"]
    assert (arb["judge"], arb["horizon_s"], arb["handover_ramp_s"]) == ("predicted", 1.5, 0.5)
    # the prediction decided hand-overs the current status alone would not have made
    assert 0 < arb["switches_on_prediction"] <= pred["switches"]
    assert pred["max_cross_track_m"] < paper["max_cross_track_m"]


def test_reliability_adaptation_flies_and_is_reported_in_the_summary():
    pred = {"switching.judge": "predicted", "switching.horizon_s": 2.0, "switching.score.cross_track_limit_m": 0.5}
    plain = _fly(pred)
    adapt = {
        **pred,
        "switching.adapt": "reliability",
        # a strict judge of this operator (0.7 accuracy): it adapts fully, halving the threshold
        "switching.reliability.reliable": 0.99,
        "switching.reliability.unreliable": 0.95,
        "switching.reliability.threshold_scale": 0.5,
        "switching.reliability.dwell_scale": 3.0,
    }
    rec = _fly(adapt)
    assert rec["completed"], rec["exit_reason"]
    arb = rec["arbiter"]
    assert arb["adapt"] == "reliability" and arb["judge"] == "predicted"
    # every command of the flight was judged once; some led out of the corridor
    assert 0 < arb["commands_leading_out"] < arb["commands_judged"] <= rec["bci_commands_received"]
    assert 0.0 < arb["reliability"] < 1.0 and 0.0 < arb["adaptation_mean"] <= 1.0
    # adapted to an unreliable operator (lower threshold and release, longer assistant dwell): the assistant
    # holds more of the same flight (same seed)
    assert rec["bci_authority_fraction"] < plain["bci_authority_fraction"] - 0.05
    assert plain["arbiter"]["adapt"] == "off" and plain["arbiter"]["reliability"] is None
