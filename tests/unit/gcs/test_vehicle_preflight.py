"""The preflight audit's rules (`gcs.vehicle.preflight`): pure, from a parameter dict and a telemetry snapshot."""

from __future__ import annotations

import dataclasses

import pytest
from pymavlink.dialects.v20 import ardupilotmega as mavlink

from gcs.flight.flight import FlightConfig, preflight_targets
from gcs.flight.safety import SafetyConfig
from gcs.link.codec import Autopilot
from gcs.vehicle import preflight as pf
from gcs.vehicle.preflight import BciProbe, Snapshot, Status, Targets
from sitl_mock.params import ARDUPILOT_PARAMS, PX4_PARAMS

OK_FLAGS = (
    mavlink.ESTIMATOR_ATTITUDE
    | mavlink.ESTIMATOR_VELOCITY_HORIZ
    | mavlink.ESTIMATOR_POS_HORIZ_ABS
    | mavlink.ESTIMATOR_POS_VERT_ABS
)
TARGETS = Targets(gcs_sysid=245)


def _healthy(autopilot: Autopilot, **kw) -> Snapshot:
    base = dict(
        autopilot=autopilot,
        firmware="1.15.4",
        prearm_reported=True,
        gps_fix=3,
        satellites=12,
        estimator_flags=OK_FLAGS,
        home_known=True,
        battery_present=True,
        battery_v=16.4,
        battery_pct=95.0,
    )
    return Snapshot(**{**base, **kw})


def _defaults(autopilot: Autopilot) -> dict[str, float]:
    specs = ARDUPILOT_PARAMS if autopilot == Autopilot.ARDUPILOT else PX4_PARAMS
    return {s.name: s.default for s in specs}


def _by_name(checks) -> dict[str, pf.Check]:
    return {c.name: c for c in checks}


def test_the_firmware_defaults_fail_and_their_fixes_pass():
    for ap, fixed in (
        (Autopilot.PX4, {"COM_OBL_RC_ACT", "COM_RCL_EXCEPT", "NAV_DLL_ACT", "GF_MAX_HOR_DIST", "GF_MAX_VER_DIST"}),
        (Autopilot.ARDUPILOT, {"FS_GCS_ENABLE", "FENCE_ENABLE"}),
    ):
        params = _defaults(ap)
        checks = pf.audit(params, _healthy(ap), TARGETS)
        assert {c.name for c in pf.failed(checks)} == fixed
        assert pf.hard_faults(checks) == []
        for c in pf.fixes(checks):
            params[c.param] = c.fix_value
        assert pf.failed(pf.audit(params, _healthy(ap), TARGETS)) == []


def test_rc_present_changes_what_the_offboard_loss_action_may_be():
    params = _defaults(Autopilot.PX4)
    no_rc = _by_name(pf.audit(params, _healthy(Autopilot.PX4), TARGETS))
    rc = _by_name(pf.audit(params, _healthy(Autopilot.PX4, rc_channels=8, rc_rssi=200), TARGETS))
    assert no_rc["COM_OBL_RC_ACT"].status == Status.FAIL and "needs RC sticks" in no_rc["COM_OBL_RC_ACT"].why
    assert rc["COM_OBL_RC_ACT"].status == Status.PASS and rc["COM_RCL_EXCEPT"].status == Status.PASS
    assert rc["COM_RC_OVERRIDE"].status == Status.WARN and rc["COM_RC_OVERRIDE"].fix_value == 3  # 1 | bit 1
    assert rc["RC"].status == Status.PASS and rc["RC"].found == "8 channels, RSSI 200"
    assert no_rc["RC"].status == Status.WARN
    params["COM_OBL_RC_ACT"] = 7  # Disarm: a fall, with or without RC
    assert _by_name(pf.audit(params, _healthy(Autopilot.PX4, rc_channels=8), TARGETS))["COM_OBL_RC_ACT"].status == (
        Status.FAIL
    )


def test_offboard_loss_timeout_against_the_stream_rate():
    params = {**_defaults(Autopilot.PX4), "COM_OF_LOSS_T": 0.1}
    slow = dataclasses.replace(TARGETS, stream_hz=10.0)  # 3 periods = 0.3 s
    row = _by_name(pf.audit(params, _healthy(Autopilot.PX4), slow))["COM_OF_LOSS_T"]
    assert row.status == Status.FAIL and "3 setpoint periods at 10 Hz" in row.why and row.fix_value == 0.5
    params["COM_OF_LOSS_T"] = 5.0
    assert _by_name(pf.audit(params, _healthy(Autopilot.PX4), slow))["COM_OF_LOSS_T"].status == Status.FAIL
    params["COM_OF_LOSS_T"] = 0.5
    assert _by_name(pf.audit(params, _healthy(Autopilot.PX4), slow))["COM_OF_LOSS_T"].status == Status.PASS


def test_fence_recommendations_follow_brainpilots_own_fence():
    box = SafetyConfig(fence="box", fence_north_m=(-40.0, 120.0), fence_east_m=(-30.0, 50.0), max_alt_m=60.0)
    targets = preflight_targets(FlightConfig(connect=None, safety=box))
    assert targets.fence_extent_m == pytest.approx(130.0)  # hypot(120, 50): the farthest corner from home
    params = {**_defaults(Autopilot.ARDUPILOT), "FENCE_ENABLE": 1, "FENCE_RADIUS": 100.0, "FENCE_ALT_MAX": 65.0}
    rows = _by_name(pf.audit(params, _healthy(Autopilot.ARDUPILOT), targets))
    assert rows["FENCE_RADIUS"].status == Status.FAIL and rows["FENCE_RADIUS"].fix_value == 140.0
    assert "autopilot would trip first" in rows["FENCE_RADIUS"].why
    assert rows["FENCE_ALT_MAX"].status == Status.WARN and rows["FENCE_ALT_MAX"].fix_value == 70.0
    none = preflight_targets(FlightConfig(connect=None, safety=SafetyConfig(fence="none")))
    assert none.fence_extent_m is None
    assert _by_name(pf.audit(params, _healthy(Autopilot.ARDUPILOT), none))["FENCE_RADIUS"].status == Status.PASS


def test_stream_rate_is_bounded_by_the_link_budget():
    assert preflight_targets(FlightConfig(connect=None, budget_bytes_s=650.0)).stream_hz == pytest.approx(10.0)


def test_gcs_sysid_rules_and_the_alternative_name():
    params = _defaults(Autopilot.ARDUPILOT)
    adopt = _by_name(pf.audit(params, _healthy(Autopilot.ARDUPILOT), TARGETS))["SYSID_MYGCS"]
    assert adopt.status == Status.PASS and "adopts" in adopt.recommended
    chosen = Targets(gcs_sysid=200, adopts_mygcs=False)
    row = _by_name(pf.audit(params, _healthy(Autopilot.ARDUPILOT), chosen))["SYSID_MYGCS"]
    assert row.status == Status.FAIL and row.param == "SYSID_MYGCS" and row.fix_value == 200
    newer = {k: v for k, v in params.items() if k != "SYSID_MYGCS"} | {"MAV_GCS_SYSID": 200}
    row = _by_name(pf.audit(newer, _healthy(Autopilot.ARDUPILOT), chosen))["MAV_GCS_SYSID"]
    assert row.status == Status.PASS
    neither = {k: v for k, v in params.items() if k != "SYSID_MYGCS"}
    row = _by_name(pf.audit(neither, _healthy(Autopilot.ARDUPILOT), chosen))["SYSID_MYGCS"]
    assert row.status == Status.WARN and "SYSID_MYGCS / MAV_GCS_SYSID not found" in row.why and row.param is None


def test_guided_timeout_must_outlast_the_stale_limit():
    params = {**_defaults(Autopilot.ARDUPILOT), "GUID_TIMEOUT": 0.4}
    row = _by_name(pf.audit(params, _healthy(Autopilot.ARDUPILOT), TARGETS))["GUID_TIMEOUT"]
    assert row.status == Status.FAIL and "stale limit 0.5 s" in row.why and row.fix_value == 1.0


def test_hard_faults_and_the_pre_arm_reason():
    params = _defaults(Autopilot.ARDUPILOT)
    snap = _healthy(
        Autopilot.ARDUPILOT,
        readiness=("home position not set", "pre-arm checks failing"),
        home_known=False,
        statustexts=("PreArm: Battery 1 below critical voltage",),
        battery_healthy=False,
    )
    rows = _by_name(pf.audit(params, snap, TARGETS))
    hard = {c.name for c in pf.hard_faults(rows.values())}
    assert hard == {"home", "pre-arm", "battery"}
    assert rows["pre-arm"].found == "PreArm: Battery 1 below critical voltage"
    # PX4 only says why when asked to arm: a silent failing bit is a warning, the arm attempt tells
    px4 = _by_name(
        pf.audit(_defaults(Autopilot.PX4), _healthy(Autopilot.PX4, readiness=("pre-arm checks failing",)), TARGETS)
    )
    assert px4["pre-arm"].status == Status.WARN and not px4["pre-arm"].hard
    lost = _healthy(Autopilot.PX4, readiness=("no local position estimate",), gps_fix=1, estimator_flags=0x400)
    rows = _by_name(pf.audit(_defaults(Autopilot.PX4), lost, TARGETS))
    assert rows["position estimate"].hard and rows["GPS"].status == Status.FAIL
    assert rows["estimator"].status == Status.FAIL and "no attitude" in rows["estimator"].found


def test_radio_link_and_bci_rows():
    snap = _healthy(
        Autopilot.PX4, radio_rssi=(40, 120), link_loss=0.12, bci=BciProbe("lsl:name=EEG", 0, 2.0, error="no stream")
    )
    rows = _by_name(pf.audit(_defaults(Autopilot.PX4), snap, TARGETS))
    assert rows["radio"].status == Status.WARN and rows["radio"].found == "RSSI 40 / remote 120"
    assert rows["link loss"].status == Status.FAIL and rows["link loss"].found == "12.0%"
    assert rows["BCI source"].status == Status.FAIL and rows["BCI source"].found == "no stream"
    live = dataclasses.replace(snap, bci=BciProbe("sim", 8, 2.0, age_s=0.1), radio_rssi=None, link_loss=0.0)
    rows = _by_name(pf.audit(_defaults(Autopilot.PX4), live, TARGETS))
    assert rows["BCI source"].status == Status.PASS and rows["BCI source"].found.startswith("4.0 Hz")
    assert "radio" not in rows and rows["link loss"].status == Status.PASS
    stale = dataclasses.replace(live, bci=BciProbe("sim", 8, 2.0, age_s=5.0))
    assert _by_name(pf.audit(_defaults(Autopilot.PX4), stale, TARGETS))["BCI source"].status == Status.WARN
