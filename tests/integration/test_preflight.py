"""`brainpilot preflight` and `fly --preflight` on the in-process mock (virtual time), both personalities: the
mock's default failsafe parameters fail with their reasons, `--fix --yes` sets them on the vehicle and the
audit passes; `fly --preflight require` refuses to arm (no arm command reaches the mock), `warn` flies."""

from __future__ import annotations

import argparse
import asyncio
import io
import json
import logging

import pytest

from gcs.app import cli, fly
from gcs.app import preflight as preflight_cmd
from gcs.core.errors import FlightError, UserError
from tests.support.harness import run_debug
from tests.support.mock import mock_link

# what the audit must fail on the mock's defaults (the real firmwares' defaults), with a word of each reason
DEFAULT_FAILS = {
    "px4": {
        "COM_OBL_RC_ACT": "needs RC sticks",
        "COM_RCL_EXCEPT": "RC-loss failsafe",
        "NAV_DLL_ACT": "no data-link-loss failsafe",
        # GF_MAX_HOR_DIST 0 passes: the flight audited (fly's defaults) uploads an inclusion fence
        "GF_MAX_VER_DIST": "no vertical fence",
    },
    "ardupilot": {"FS_GCS_ENABLE": "no GCS failsafe", "FENCE_ENABLE": "fence (the second layer) is off"},
}
# `brainpilot fly` installs the autopilot's fence (and its parameters) before its audit: those then pass
FLY_FAILS = {
    "px4": {k: v for k, v in DEFAULT_FAILS["px4"].items() if not k.startswith("GF_")},
    "ardupilot": {k: v for k, v in DEFAULT_FAILS["ardupilot"].items() if not k.startswith("FENCE_")},
}
# what --fix --yes sets on the mock (brainpilot's default fence: 300 m radius, 30 m ceiling)
FIXED = {
    "px4": {"COM_OBL_RC_ACT": 4, "COM_RCL_EXCEPT": 4, "NAV_DLL_ACT": 3, "GF_MAX_VER_DIST": 40},
    "ardupilot": {"FS_GCS_ENABLE": 5, "FENCE_ENABLE": 1, "FENCE_RADIUS": 310},
}
ARM = 400  # MAV_CMD_COMPONENT_ARM_DISARM


@pytest.fixture(autouse=True, scope="module")
def _imported():
    """The command's lazy imports (pydantic config models, the probe), done before any loop runs: a first
    import inside a test's loop would hold it longer than the harness allows."""
    import gcs.vehicle.preflight_probe  # noqa: F401

    preflight_cmd.check(_args())


def _args(*argv: str) -> argparse.Namespace:
    parser = argparse.ArgumentParser()
    preflight_cmd.configure(parser)
    return parser.parse_args(list(argv))


async def _preflight(gcs_end, *argv: str, **kw) -> tuple[int, str, str]:
    out, err = io.StringIO(), io.StringIO()
    code = await preflight_cmd.run_async(_args(*argv), connect=gcs_end, out=out, err=err, **kw)
    return code, out.getvalue(), err.getvalue()


def _rows(table: str) -> dict[str, tuple[str, str]]:
    """CHECK -> (STATUS, the rest of the line) of the table's rows."""
    rows = {}
    for line in table.splitlines():
        parts = line.split()
        if len(parts) >= 3 and parts[0] in ("PASS", "WARN", "FAIL"):
            rows[parts[1]] = (parts[0], line)
    return rows


def test_defaults_fail_with_reasons_fix_yes_sets_them_and_the_audit_passes(autopilot):
    async def main():
        async with mock_link(autopilot, seed=1) as (gcs_end, vehicle):
            code, out, err = await _preflight(gcs_end)
            before = {name: vehicle.params.get(name) for name in FIXED[autopilot]}
            fixed = await _preflight(gcs_end, "--fix", "--yes")
            after = {name: vehicle.params.get(name) for name in FIXED[autopilot]}
            again = await _preflight(gcs_end)
            return (code, out, err), before, fixed, after, again, vehicle.autopilot.armed

    (code, out, err), before, fixed, after, again, armed = run_debug(main)
    assert code == 1, out + err
    rows = _rows(out)
    failing = {name for name, (status, _) in rows.items() if status == "FAIL"}
    assert failing == set(DEFAULT_FAILS[autopilot]), out
    for name, reason in DEFAULT_FAILS[autopilot].items():
        assert reason in rows[name][1], rows[name]
    assert "fail" in err.splitlines()[-1] and "fix the failing checks" in err
    # the telemetry rows are there and pass on a booted mock
    for name in ("autopilot", "pre-arm", "home", "GPS", "estimator", "battery"):
        assert rows[name][0] == "PASS", rows[name]
    assert rows["RC"][0] == "WARN"  # the mock's transmitter is off: no RC_CHANNELS
    assert before != after and after == pytest.approx(FIXED[autopilot]), after
    code, out, err = fixed
    assert code == 0, out + err
    for name, value in FIXED[autopilot].items():
        assert f"{name}: " in err and f"-> {value:g}" in err
    assert "after --fix:" in out
    code, out, err = again
    assert code == 0 and not any(s == "FAIL" for s, _ in _rows(out).values()), out
    assert not armed  # the audit never arms


def test_json_shape(autopilot):
    async def main():
        async with mock_link(autopilot, seed=2) as (gcs_end, _):
            return await _preflight(gcs_end, "--json")

    code, out, _ = run_debug(main)
    doc = json.loads(out)
    assert code == 1 and doc["ok"] is False and doc["autopilot"] == autopilot and doc["vehicle"] == 1
    assert set(doc["counts"]) == {"pass", "warn", "fail"} and doc["counts"]["fail"] == len(DEFAULT_FAILS[autopilot])
    assert doc["fixed"] == []
    for c in doc["checks"]:
        assert set(c) == {"name", "status", "found", "recommended", "why", "hard", "param", "fix_value"}
        assert c["status"] in ("pass", "warn", "fail") and c["why"]
    failing = {c["name"]: c for c in doc["checks"] if c["status"] == "fail"}
    assert set(failing) == set(DEFAULT_FAILS[autopilot])
    assert all(c["param"] == c["name"] and c["fix_value"] is not None and not c["hard"] for c in failing.values())


def test_fix_without_a_terminal_or_yes_changes_nothing_and_asks_on_a_terminal(autopilot):
    answers: list[str] = []

    def ask(prompt: str) -> str:
        answers.append(prompt)
        return "n" if len(answers) == 1 else "y"

    async def main():
        async with mock_link(autopilot, seed=3) as (gcs_end, vehicle):
            table = lambda: {n: vehicle.params.get(n) for n in vehicle.params.names()}  # noqa: E731
            original = table()
            with pytest.raises(UserError) as info:
                await _preflight(gcs_end, "--fix", tty=False)
            unchanged_no_tty = table() == original
            declined = await _preflight(gcs_end, "--fix", tty=True, ask=ask)
            unchanged_declined = table() == original
            accepted = await _preflight(gcs_end, "--fix", tty=True, ask=ask)
            return info.value, unchanged_no_tty, declined, unchanged_declined, accepted, table() != original

    exc, unchanged_no_tty, declined, unchanged_declined, accepted, changed = run_debug(main)
    assert "--yes" in str(exc) and "nothing changed" in str(exc) and exc.exit_code == 2
    assert unchanged_no_tty and unchanged_declined
    n = len(FIXED[autopilot])
    assert answers == [f"apply {n} change(s)? [y/N] "] * 2
    assert declined[0] == 1 and "not confirmed, nothing changed" in declined[2]
    assert accepted[0] == 0 and changed


def test_explicit_sysid_must_match_sysid_mygcs_and_fix_sets_it():
    async def main():
        async with mock_link("ardupilot", seed=4) as (gcs_end, vehicle):
            code, out, _ = await _preflight(gcs_end, "--sysid", "200")
            fixed = await _preflight(gcs_end, "--sysid", "200", "--fix", "--yes")
            return code, out, fixed[0], vehicle.params.get("SYSID_MYGCS")

    code, out, fixed_code, mygcs = run_debug(main)
    status, line = _rows(out)["SYSID_MYGCS"]
    assert code == 1 and status == "FAIL" and "only sysid 255" in line and "brainpilot is 200" in line
    assert fixed_code == 0 and mygcs == 200


def test_bci_source_row(tmp_path):
    async def main():
        async with mock_link("px4", seed=5) as (gcs_end, _):
            live = await _preflight(gcs_end, "--bci", "sim:accuracy=0.9,period=0.25,seed=1", "--json")
            return json.loads(live[1])

    doc = run_debug(main)
    (row,) = [c for c in doc["checks"] if c["name"] == "BCI source"]
    assert row["status"] == "pass" and "Hz" in row["found"], row
    rate = float(row["found"].split()[0])
    assert 3.0 <= rate <= 4.5, row  # one command per 0.25 s
    with pytest.raises(UserError):  # a spec that cannot be right is a usage error before anything connects
        preflight_cmd.check(_args("--bci", f"replay:{tmp_path / 'missing.jsonl'}"))


# ------------------------------------------------------------------------------------- fly --preflight


def _fly_prep(mode: str | None) -> fly.Prepared:
    argv = ["fly", "--track", "hover", "--duration", "3", "--altitude", "3", "--rerun", "off", "--status", "off"]
    args = cli.build_parser().parse_args(argv + (["--preflight", mode] if mode else []))
    return fly.prepare(args)


def _arm_commands(vehicle) -> list[float]:
    """Taps the mock's receiver: param1 of every COMPONENT_ARM_DISARM that reaches it, from now on."""
    seen: list[float] = []
    handle = vehicle.endpoint.handle

    def tap(link, msg):
        if msg.get_type() in ("COMMAND_LONG", "COMMAND_INT") and msg.command == ARM:
            seen.append(msg.param1)
        handle(link, msg)

    vehicle.endpoint.handle = tap
    return seen


async def _fly(prep: fly.Prepared, autopilot: str, params: dict | None = None):
    async with mock_link(autopilot, seed=6) as (gcs_end, vehicle):
        for name, value in (params or {}).items():
            vehicle.params.set(name, value)
        arms = _arm_commands(vehicle)
        result, summary = await fly.fly_prepared(prep, fly.build_prepared(prep, connect=gcs_end))
        return result, summary, arms, vehicle.autopilot.armed


def test_fly_preflight_require_refuses_to_arm_on_the_default_failsafes(autopilot):
    prep = _fly_prep("require")
    assert prep.flight_config.preflight == "require"
    result, summary, arms, armed = run_debug(lambda: _fly(prep, autopilot))
    assert not result.completed and fly.exit_code(result) == 1
    assert result.exit_reason.startswith("preflight failed (require), not arming"), result.exit_reason
    for name in FLY_FAILS[autopilot]:
        assert name in result.exit_reason
    assert "\n" not in result.exit_reason
    assert [p for p in arms if p == 1] == [] and not armed  # nothing armed: no arm command reached the mock
    assert summary["preflight"].startswith("require: ") and "fail" in summary["preflight"]


def test_fly_preflight_warn_is_the_default_logs_each_fail_and_flies(autopilot, caplog):
    prep = _fly_prep(None)
    assert prep.flight_config.preflight == "warn"
    with caplog.at_level(logging.WARNING, logger="gcs.flight.flight"):
        result, summary, arms, _ = run_debug(lambda: _fly(prep, autopilot))
    assert result.completed, result.exit_reason
    assert 1 in arms
    warned = [r.getMessage() for r in caplog.records if r.getMessage().startswith("preflight: FAIL")]
    assert len(warned) == len(FLY_FAILS[autopilot]), warned
    for name in FLY_FAILS[autopilot]:
        assert any(f"FAIL {name} " in w for w in warned), warned
    assert summary["preflight"].startswith("warn: ")


def test_fly_preflight_require_flies_once_fixed(autopilot):
    prep = _fly_prep("require")
    result, summary, arms, _ = run_debug(lambda: _fly(prep, autopilot, FIXED[autopilot]))
    assert result.completed and 1 in arms, result.exit_reason
    assert summary["preflight"].startswith("require: ") and " 0 fail" in summary["preflight"]


def test_a_hard_fault_refuses_even_with_preflight_warn():
    prep = _fly_prep("warn")
    # a 0.2 mAh battery: critical within seconds (the autopilot's own arming check would refuse as well)
    result, _, arms, armed = run_debug(lambda: _fly(prep, "px4", {"BAT1_CAPACITY": 0.2, **FIXED["px4"]}))
    assert not result.completed and result.exit_reason.startswith("preflight: not arming: battery"), result
    assert [p for p in arms if p == 1] == [] and not armed


def test_fly_preflight_flag_is_checked_before_connecting():
    args = cli.build_parser().parse_args(["fly", "--preflight", "maybe"])
    with pytest.raises(UserError) as info:
        fly.prepare(args)
    assert "--preflight 'maybe'" in str(info.value)


def test_fix_refuses_on_an_armed_vehicle_and_changes_nothing():
    async def main():
        async with mock_link("px4", seed=8, boot_to_armable_s=0.2) as (gcs_end, vehicle):
            loop = asyncio.get_running_loop()
            await asyncio.sleep(1.0)
            assert vehicle.autopilot.arm(loop.time(), force=False) == 0  # someone else armed it (ACCEPTED)
            before = {n: vehicle.params.get(n) for n in vehicle.params.names()}
            with pytest.raises(FlightError) as info:
                await _preflight(gcs_end, "--fix", "--yes")
            return info.value, before == {n: vehicle.params.get(n) for n in vehicle.params.names()}

    exc, unchanged = run_debug(main)
    assert "is armed: --fix changes nothing in flight" in str(exc) and unchanged
