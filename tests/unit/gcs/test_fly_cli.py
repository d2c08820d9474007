"""`brainpilot fly` flag validation: bad input is one line, exit 2, before anything connects."""

from __future__ import annotations

import pytest

from gcs.app.cli import main


@pytest.mark.parametrize(
    "argv,fragment",
    [
        (["--connect", "bogus"], "--connect"),
        (["--connect", "udpin:0.0.0.0:14540", "--control", "brain"], "--control brain"),
        (["--connect", "udpin:0.0.0.0:14540", "--control", "telepathy"], "unknown control mode"),
        (["--connect", "udpin:0.0.0.0:14540", "--altitude", "-3"], "--altitude"),
        (["--connect", "udpin:0.0.0.0:14540", "--speed", "nan"], "--speed"),
        (["--connect", "udpin:0.0.0.0:14540", "--laps", "0"], "--laps"),
        (["--connect", "udpin:0.0.0.0:14540", "--track", "hover"], "--duration"),
        (["--connect", "udpin:0.0.0.0:14540", "--link-budget", "50"], "--link-budget"),
        (["--connect", "udpin:0.0.0.0:14540", "--tlog", "/nonexistent-dir/x.tlog"], "--tlog"),
        (["--connect", "tcpin:0.0.0.0:5760"], "use tcp:"),
        (["--connect", "udpin:0.0.0.0:14540", "--autopilot-fence", "maybe"], "--autopilot-fence 'maybe'"),
        (["--connect", "udpin:0.0.0.0:14540", "--radio-adapt", "maybe"], "--radio-adapt 'maybe'"),
        (["--connect", "udpin:0.0.0.0:14540", "--speedup", "0"], "--speedup"),
        (["--connect", "udpin:0.0.0.0:14540", "--out", "qgc"], "--out 'qgc': unknown connection URL"),
        (["--connect", "udpin:0.0.0.0:14540", "--out", "udpout:h:99999"], "--out 'udpout:h:99999': port 99999"),
        (["--connect", "udpin:0.0.0.0:14540", "--out-policy", "full"], "--out-policy needs --out"),
        (["--connect", "udpin:0.0.0.0:14540", "--out", "udpout::14550", "--out-policy", "all"], "--out-policy 'all'"),
        (["--connect", "udpin:0.0.0.0:14540", "--out", "udpout::1", "--out", "udpout::1"], "given twice"),
        # 400 B/s alone is 6 setpoints/s; less two clients' 64 B/s each it is under PX4's 2/s
        (
            ["--connect", "udpin:0.0.0.0:14540", "--link-budget", "250", "--out", "udpout::1", "--out", "udpout::2"],
            "less 2 --out client(s)",
        ),
    ],
)
def test_bad_flags_exit_2_with_one_line(argv, fragment, capsys):
    code = main(["fly", *argv])
    err = capsys.readouterr().err.strip()
    assert code == 2
    assert fragment in err and "\n" not in err and "Traceback" not in err


def test_exit_codes_tell_a_takeover_from_a_failure():
    from gcs.app.fly import EXIT_TAKEOVER, exit_code
    from gcs.flight.metrics import FlightResult
    from gcs.flight.supervision import Takeover

    taken = Takeover(42.0, "OFFBOARD", "POSCTL", "").describe()
    assert taken.startswith("pilot took over: vehicle switched from OFFBOARD to POSCTL at 42.0 s")
    assert exit_code(FlightResult(completed=True, exit_reason="completed")) == 0
    assert exit_code(FlightResult(exit_reason="link lost")) == 1
    assert exit_code(FlightResult(exit_reason=taken)) == EXIT_TAKEOVER == 3


def test_autopilot_fence_is_on_for_fly_unless_told_off(tmp_path):
    from gcs.app import fly
    from gcs.app.cli import build_parser

    def flight_config(*argv: str):
        return fly.prepare(build_parser().parse_args(["fly", "--connect", "udpin:0.0.0.0:14540", *argv])).flight_config

    assert flight_config().autopilot_fence is True
    assert flight_config("--autopilot-fence", "off").autopilot_fence is False
    cfg = tmp_path / "off.toml"
    cfg.write_text("[flight]\nautopilot_fence = false\n")
    assert flight_config("--config", str(cfg)).autopilot_fence is False
    assert flight_config("--config", str(cfg), "--autopilot-fence", "on").autopilot_fence is True  # flags win


def test_radio_adaptation_is_on_unless_the_flag_or_the_config_says_off(tmp_path):
    from gcs.app import fly
    from gcs.app.cli import build_parser

    def adaptive(*argv: str) -> bool:
        args = build_parser().parse_args(["fly", "--connect", "udpin:0.0.0.0:14540", *argv])
        return fly.prepare(args).flight_config.session.radio_adaptive

    assert adaptive() is True
    assert adaptive("--radio-adapt", "off") is False
    cfg = tmp_path / "off.toml"
    cfg.write_text("[link]\nradio_adaptive = false\n")
    assert adaptive("--config", str(cfg)) is False
    assert adaptive("--config", str(cfg), "--radio-adapt", "on") is True  # flags win


def _prepare(argv):
    import argparse

    from gcs.app.fly import configure, prepare

    parser = argparse.ArgumentParser()
    configure(parser)
    return prepare(parser.parse_args(["--connect", "udpin:0.0.0.0:14540", *argv]))


def test_speedup_takes_a_number_or_auto_from_the_flag_or_the_config(tmp_path, capsys):
    """`--speedup auto` (or `[flight] speedup = "auto"`) runs the flight on a loop that follows the vehicle's
    clock; a number is the fixed factor it always was; anything else is one line, exit 2."""
    from gcs.core import clock

    assert _prepare(["--speedup", "auto"]).speedup == clock.AUTO
    assert _prepare(["--speedup", "5"]).speedup == 5.0
    assert _prepare([]).speedup == 1.0
    config = tmp_path / "auto.toml"
    config.write_text('[flight]\nspeedup = "auto"\n')
    assert _prepare(["--config", str(config)]).speedup == clock.AUTO
    assert _prepare(["--config", str(config), "--speedup", "3"]).speedup == 3.0  # the flag wins
    loop = clock.make_loop(clock.AUTO)
    try:
        assert clock.follows_vehicle(loop) and clock.speedup_of(loop) == 1.0
    finally:
        loop.close()
    config.write_text('[flight]\nspeedup = "fast"\n')
    assert main(["fly", "--connect", "udpin:0.0.0.0:14540", "--config", str(config)]) == 2
    err = capsys.readouterr().err.strip()
    assert err.endswith('[flight] speedup = "fast": expected a number or "auto"') and "\n" not in err
    with pytest.raises(SystemExit) as exc:
        main(["fly", "--connect", "udpin:0.0.0.0:14540", "--speedup", "fast"])
    assert exc.value.code == 2
    assert capsys.readouterr().err.strip().splitlines()[-1].endswith("'fast': expected a number or auto")


def test_out_urls_and_policy_reach_the_flight_and_each_client_takes_its_share_of_the_budget():
    from gcs.app import fly
    from gcs.app.cli import build_parser
    from gcs.flight.flight import preflight_targets, setpoint_budget
    from gcs.link.share import OUT_BUDGET_B_S, OutPolicy

    def prepared(*argv: str):
        return fly.prepare(build_parser().parse_args(["fly", "--connect", "udpin:0.0.0.0:14540", *argv]))

    none = prepared("--link-budget", "1000").flight_config
    assert none.outs == () and setpoint_budget(none) == 1000
    two = prepared("--link-budget", "1000", "--out", "udpout:127.0.0.1:14550", "--out", "udpin::14551")
    fc = two.flight_config
    assert fc.outs == ("udpout:127.0.0.1:14550", "udpin::14551") and fc.out_policy is OutPolicy.WATCH
    assert setpoint_budget(fc) == 1000 - 2 * OUT_BUDGET_B_S == 1000 - 2 * fly.OUT_BUDGET_HELP
    assert preflight_targets(fc).stream_hz < preflight_targets(none).stream_hz
    assert prepared("--out", "udpout::14550", "--out-policy", "full").flight_config.out_policy is OutPolicy.FULL
