"""gcs.app.config: the example loads, bad configs exit 2 with one line, `config show` merges, flags win."""

from __future__ import annotations

import argparse
import dataclasses
import json
import re
import subprocess
import sys
from pathlib import Path

import pytest

from gcs.app import cli, config
from gcs.core.errors import UserError

EXAMPLE = Path(__file__).resolve().parents[3] / "docs" / "brainpilot.example.toml"
SCHEMA = EXAMPLE.with_name("brainpilot.schema.json")


def run_cli(argv: list[str], capsys) -> tuple[int, str, str]:
    code = cli.main(argv)
    out, err = capsys.readouterr()
    return code, out, err


def dotted_keys(obj, prefix=""):
    for f in dataclasses.fields(obj):
        value = getattr(obj, f.name)
        key = f"{prefix}{f.name}"
        if dataclasses.is_dataclass(value):
            yield from dotted_keys(value, key + ".")
        else:
            yield key


def test_example_loads_and_equals_the_defaults():
    cfg = config.load_config(EXAMPLE)
    assert cfg == config.Config()


def _outside_control(text: str) -> str:
    """The example without its [control…] tables: those mirror controllers.shared.ControlConfig, whose
    fields belong to the controllers package (new ones get their defaults without being listed)."""
    return re.sub(
        r"(?ms)^(?:# --- [^\n]*\n)?\[control[\].][^\n]*\n.*?(?=^(?:# --- [^\n]*\n)?\[(?!control[\].])|\Z)", "", text
    )


def test_example_documents_every_key():
    text = EXAMPLE.read_text()
    for key in dotted_keys(config.Config()):
        if key.startswith("control."):
            continue
        section, _, name = key.rpartition(".")
        assert f"[{section}]" in text, section
        assert re.search(rf"^#? ?{re.escape(name)} = ", text, re.M), key
    assert "[control.switching]" in text and "[control.position.horizontal.base]" in text
    # the shipped file is the generated one
    assert _outside_control(text) == _outside_control(config.example_toml()), (
        "regenerate: python -m gcs.app.config example > docs/brainpilot.example.toml"
    )


def test_example_with_every_key_uncommented_loads(tmp_path):
    """The example values shown for unset keys and the commented [control] defaults are valid too."""
    text = re.sub(r"^# (\w+ = .*?)    # unset by default$", r"\1", EXAMPLE.read_text(), flags=re.M)
    path = tmp_path / "full.toml"
    path.write_text(text)
    cfg = config.load_config(path)
    assert cfg.flight.duration_s == 120.0
    assert cfg.bci.spec.startswith("sim:")
    assert cfg.streamer.link_budget_b_s == 1500.0
    # the [control] defaults as the generator shows them (from the controllers as they are now) load back
    generated = re.sub(
        rf"^# (\w+ = .*?){re.escape(config.CONTROLLER_DEFAULT_NOTE)}$", r"\1", config.example_toml(), flags=re.M
    )
    assert config.loads_config(generated).control == config.Config().control


BAD_CONFIGS = {
    "unknown_section": ("[bogus]\nx = 1\n", r"\[bogus\]: unknown section"),
    "unknown_key": ("[track]\nspeeed_m_s = 3.0\n", r"\[track\] speeed_m_s: unknown key"),
    "unknown_nested_key": ("[track.runway]\nstraigh_m = 3.0\n", r"\[track.runway\] straigh_m: unknown key"),
    "wrong_type": ('[track]\nlaps = "two"\n', r'\[track\] laps = "two": expected an integer'),
    "float_for_int": ("[track]\nlaps = 1.5\n", r"\[track\] laps = 1.5: expected an integer"),
    "bool_for_number": ("[safety]\nmax_alt_m = true\n", r"\[safety\] max_alt_m = true: expected a number"),
    "negative_speed": ("[track]\nspeed_m_s = -3.0\n", r"\[track\] speed_m_s = -3.0: must be > 0"),
    "nan": ("[safety]\nmax_speed_xy_m_s = nan\n", r"\[safety\] max_speed_xy_m_s = nan: must be a finite number"),
    "min_above_max": (
        "[safety]\nmin_alt_m = 10.0\nmax_alt_m = 5.0\n",
        r"\[safety\] max_alt_m = 5.0: must be > min_alt_m \(10\)",
    ),
    "bad_control_mode": ('[flight]\ncontrol = "telepathy"\n', r'\[flight\] control = "telepathy": expected one of'),
    "bad_track": ('[track]\nname = "oval"\n', r'\[track\] name = "oval": expected one of runway, hover'),
    "bad_bci_prefix": ('[bci]\nspec = "eeg:gain=2"\n', r"\[bci\] spec = \"eeg:gain=2\": unknown adapter 'eeg'"),
    "toml_syntax": ("[track]\nspeed_m_s = \n", r"TOML syntax error: .*line 2"),
    "section_not_table": ("track = 3\n", r"track = 3: expected a table"),
    "release_above_threshold": (
        "[control.switching]\nthreshold = 0.3\nrelease = 0.4\n",
        r"\[control.switching\] release = 0.4: must be < threshold \(0.3\)",
    ),
    "negative_gain": (
        "[control.position.horizontal.base]\nkp = -1.0\n",
        r"\[control.position.horizontal.base\] kp = -1.0: must be >= 0",
    ),
    "bad_enum": ('[control.intents]\nidle = "fly"\n', r'\[control.intents\] idle = "fly": expected one of forward'),
    "short_list": ("[safety]\nfence_north_m = [1.0]\n", r"\[safety\] fence_north_m = \[1.0\]: expected a list of 2"),
    "bad_rerun_mode": ('[rerun]\nmode = "show"\n', r'\[rerun\] mode = "show": expected spawn, connect'),
    "bad_dwell": ("[bci]\ndwell = 0\n", r"\[bci\] dwell = 0: must be >= 1"),
    "value_is_table": ("[track]\nlaps = { n = 2 }\n", r"\[track\] laps = \{…\}: expected a value"),
    "bool_expected": (
        '[control.position]\nvelocity_feedforward = "yes"\n',
        r'\[control.position\] velocity_feedforward = "yes": expected true or false',
    ),
    "altitude_above_ceiling": (
        "[track]\naltitude_m = 40.0\n",
        r"\[track\] altitude_m = 40.0: must lie within \[safety\] min_alt_m..max_alt_m",
    ),
    "sysid_range": ("[connection]\nsysid = 300\n", r"\[connection\] sysid = 300: must be <= 255"),
    # one fence: the arbiters score against [safety]; the old second setting names its replacement
    "control_fence_removed": (
        "[control]\nfence_radius_m = 50.0\n",
        r"\[control\] fence_radius_m = 50.0: removed: .*set \[safety\] fence_radius_m",
    ),
}


@pytest.mark.parametrize("name", sorted(BAD_CONFIGS))
def test_bad_config_exits_2_with_one_line(name, tmp_path, capsys):
    text, pattern = BAD_CONFIGS[name]
    path = tmp_path / f"{name}.toml"
    path.write_text(text)
    code, out, err = run_cli(["config", "show", "--config", str(path)], capsys)
    assert code == 2
    assert out == ""
    lines = err.strip().splitlines()
    assert len(lines) == 1, err
    assert "Traceback" not in err
    assert lines[0].startswith(f"brainpilot config: error: {path}: ")
    assert re.search(pattern, lines[0]), lines[0]


def test_missing_and_non_utf8_files(tmp_path, capsys):
    code, _, err = run_cli(["config", "show", "--config", str(tmp_path / "nope.toml")], capsys)
    assert code == 2 and "config file not found" in err
    bad = tmp_path / "latin1.toml"
    bad.write_bytes(b'[flight]\ncontrol = "\xe9"\n')
    code, _, err = run_cli(["config", "show", "--config", str(bad)], capsys)
    assert code == 2 and "not UTF-8" in err and len(err.strip().splitlines()) == 1


def test_bad_config_through_the_console_script(tmp_path):
    """End to end: the installed entry point, a fresh process, no traceback."""
    path = tmp_path / "bad.toml"
    path.write_text("[safety]\nmax_alt_m = -3\n")
    proc = subprocess.run(
        [sys.executable, "-m", "gcs", "config", "show", "--config", str(path)],
        capture_output=True,
        text=True,
        timeout=60,
    )
    assert proc.returncode == 2
    assert proc.stdout == ""
    assert proc.stderr.strip().splitlines() == [
        f"brainpilot config: error: {path}: [safety] max_alt_m = -3: must be > 0"
    ]


def test_show_prints_merged_values(tmp_path, capsys):
    path = tmp_path / "c.toml"
    path.write_text('[track]\nspeed_m_s = 4.5\n[track.runway]\nradius_m = 30.0\n[safety]\nfence = "box"\n')
    code, out, _ = run_cli(["config", "show", "--config", str(path)], capsys)
    assert code == 0
    assert "speed_m_s = 4.5" in out and "radius_m = 30.0" in out and 'fence = "box"' in out
    assert "altitude_m = 5.0" in out  # defaults fill the rest
    # the printed TOML is itself a valid config equal to the effective one
    assert config.loads_config(out) == config.load_config(path)
    code, out, _ = run_cli(["config", "show", "--config", str(path), "--json"], capsys)
    data = json.loads(out)
    assert data["track"]["speed_m_s"] == 4.5 and data["track"]["runway"]["radius_m"] == 30.0
    assert data["flight"]["duration_s"] is None


def test_set_overrides_the_file(tmp_path, capsys):
    path = tmp_path / "c.toml"
    path.write_text("[track]\nspeed_m_s = 4.5\nlaps = 2\n")
    code, out, _ = run_cli(
        ["config", "show", "--config", str(path), "--set", "track.speed_m_s=6", "--set", "bci.spec=keyboard", "--json"],
        capsys,
    )
    assert code == 0
    data = json.loads(out)
    assert data["track"]["speed_m_s"] == 6.0 and data["track"]["laps"] == 2
    assert data["bci"]["spec"] == "keyboard"
    code, _, err = run_cli(["config", "show", "--set", "track.speed_m_s=-1"], capsys)
    assert code == 2 and "--set track.speed_m_s -1: must be > 0" in err
    code, _, err = run_cli(["config", "show", "--set", "track.nope=1"], capsys)
    assert code == 2 and "unknown config key 'track.nope'" in err
    code, _, err = run_cli(["config", "show", "--set", "novalue"], capsys)
    assert code == 2 and "expected KEY=VALUE" in err


def test_apply_overrides_flags_win_and_none_keeps_the_file(tmp_path):
    path = tmp_path / "c.toml"
    path.write_text('[track]\nspeed_m_s = 4.5\naltitude_m = 8.0\n[connection]\nurl = "tcp:127.0.0.1:5760"\n')
    ns = argparse.Namespace(
        config=str(path), speed=5.5, altitude=None, connect=None, control="shared", bci="sim:accuracy=0.9"
    )
    cfg = config.config_from_args(ns)
    assert cfg.track.speed_m_s == 5.5  # flag beats file
    assert cfg.track.altitude_m == 8.0  # file beats default (flag not given)
    assert cfg.connection.url == "tcp:127.0.0.1:5760"
    assert cfg.flight.control == "shared" and cfg.bci.spec == "sim:accuracy=0.9"
    ns.speed = -2.0
    with pytest.raises(UserError, match=r"^--speed -2.0: must be > 0$"):
        config.config_from_args(ns)
    ns.speed, ns.control = 3.0, "mind"
    with pytest.raises(UserError, match=r"^--control \"mind\": expected one of"):
        config.config_from_args(ns)


def test_overrides_recheck_cross_field_rules():
    cfg = config.Config()
    with pytest.raises(UserError, match="must be > min_alt_m"):
        config.apply_overrides(cfg, {"safety.min_alt_m": 40.0})
    cfg2 = config.apply_overrides(cfg, {"safety.min_alt_m": 2.0, "safety.fence_north_m": (-50.0, 50.0)})
    assert cfg2.safety.min_alt_m == 2.0 and cfg2.safety.fence_north_m == (-50.0, 50.0)
    assert cfg.safety.min_alt_m == 1.0  # frozen: the original is untouched


def test_track_dims_feed_make_track(tmp_path):
    from controllers import trajectory

    cfg = config.loads_config('[track]\nname = "square"\n[track.square]\nside_m = 20.0\ncorner_radius_m = 2.0\n')
    track = trajectory.make_track(cfg.track.name, cfg.track.altitude_m, **cfg.track.dims())
    assert track.name == "square"
    assert cfg.track.dims()["side_m"] == 20.0
    runway = config.Config().track
    track = trajectory.make_track(runway.name, runway.altitude_m, **runway.dims())
    assert abs(track.length_m - (400 + 2 * 3.14159265 * 50)) < 1.0


def test_safety_section_is_the_safety_config():
    from gcs.flight.safety import SafetyConfig

    cfg = config.loads_config('[safety]\nfence = "box"\nfence_east_m = [-20.0, 20.0]\n')
    assert isinstance(cfg.safety, SafetyConfig)
    assert cfg.safety.fence_east_m == (-20.0, 20.0)


def test_adapters_to_the_consumers_configs():
    from gcs.flight.flight import FlightConfig

    cfg = config.loads_config(
        '[track]\nname = "line"\nlaps = 1\n[track.line]\nlength_m = 40.0\n'
        "[streamer]\nrate_hz = 10.0\nlink_budget_b_s = 1500.0\n"
        '[connection]\nurl = "tcp:127.0.0.1:5760"\nretries = 3\n'
    )
    fc = config.to_flight_config(cfg)
    assert isinstance(fc, FlightConfig)
    assert (fc.connect, fc.track, fc.stream_hz, fc.budget_bytes_s) == ("tcp:127.0.0.1:5760", "line", 10.0, 1500.0)
    assert fc.session.retries == 3 and fc.track_dims["length_m"] == 40.0 and fc.safety == cfg.safety
    assert config.command_filter_kwargs(cfg) == {
        "max_age_s": 1.0,
        "min_confidence": 0.0,
        "dwell": 1,
        "refractory_s": 0.0,
    }


def test_control_section_is_the_controllers_config():
    from controllers.shared import ControlConfig
    from gcs.core.types import Intent

    assert config.Config().control == ControlConfig()
    cfg = config.loads_config(
        "[control.position.vertical.base]\nkp = 2.0\n"
        '[control.intents]\nidle = "hover"\n[control.switching]\nthreshold = 0.8\n'
    )
    default = ControlConfig()
    assert cfg.control.position.vertical.base.kp == 2.0
    # a partial table keeps the nested defaults, not the class defaults (vertical ki differs from PidGains())
    assert cfg.control.position.vertical.base.ki == default.position.vertical.base.ki
    assert cfg.control.position.horizontal == default.position.horizontal
    assert cfg.control.intents.idle is Intent.HOVER
    assert cfg.control.switching.threshold == 0.8 and cfg.control.switching.release == default.switching.release
    # the printed TOML round-trips, enums included
    assert config.loads_config(config.to_toml(cfg)) == cfg
    assert config.to_dict(cfg)["control"]["intents"]["idle"] == "hover"


def test_rerun_kwargs_build_a_sink():
    from gcs.sinks import rerun as viz

    cfg = config.loads_config('[rerun]\nmode = "off"\nstate_hz = 10.0\n')
    sink = viz.RerunSink(**config.rerun_kwargs(cfg))
    assert sink.state_hz == 10.0 and not sink.enabled


# ------------------------------------------------------------------ JSON Schema, one fence, log level


def test_schema_command_prints_the_shipped_json_schema(capsys):
    code, out, _ = run_cli(["config", "schema"], capsys)
    assert code == 0
    schema = json.loads(out)
    assert schema["$schema"] == "http://json-schema.org/draft-07/schema#"  # what taplo reads
    assert list(schema["properties"]) == [f.name for f in dataclasses.fields(config.Config)]
    assert schema["additionalProperties"] is False
    safety = schema["definitions"][schema["properties"]["safety"]["allOf"][0]["$ref"].rpartition("/")[2]]
    assert safety["properties"]["fence_radius_m"] == {
        "default": 300.0,
        "description": "cylinder radius around home",
        "exclusiveMinimum": 0,
        "title": "fence_radius_m",
        "type": "number",
    }
    # nested defaults are the ones at that place (the vertical axis's own gains), not the class defaults
    vertical = schema["definitions"]["ConfigControlPositionVerticalBase"]["properties"]
    assert vertical["kp"]["default"] == config.Config().control.position.vertical.base.kp == 1.0
    # the shipped schema (the example's `#:schema` line names it) is the generated one (compared as JSON:
    # pydantic versions differ in writing 0 or 0.0)
    assert json.loads(SCHEMA.read_text()) == schema, (
        "regenerate: python -m gcs.app.config schema > docs/brainpilot.schema.json"
    )
    assert EXAMPLE.read_text().startswith(f"#:schema ./{SCHEMA.name}\n")


def test_defaults_are_the_consumers_own():
    """One place per default: the config's defaults build exactly the consumers' default configs."""
    from bci_adapters.hygiene import CommandFilter
    from gcs.flight.flight import FlightConfig
    from gcs.link.mavlink_link import DEFAULT_SYSID

    fc = config.to_flight_config(config.Config())
    # session, safety, ids, timeouts; the two deliberate differences: `brainpilot fly` audits before arming by
    # default ([flight] preflight = "warn") and installs the autopilot's own fence; a Flight built in code
    # (experiment, demo, tests) does either only when asked
    assert fc == FlightConfig(connect=fc.connect, track_dims=fc.track_dims, preflight="warn", autopilot_fence=True)
    assert FlightConfig(connect=None).preflight == "off"
    assert not FlightConfig(connect=fc.connect).autopilot_fence
    assert fc.sysid == DEFAULT_SYSID
    defaults = CommandFilter()
    assert config.command_filter_kwargs(config.Config()) == {
        k: getattr(defaults, k) for k in ("max_age_s", "min_confidence", "dwell", "refractory_s")
    }


def test_set_safety_fence_radius_reaches_the_arbiter(tmp_path, capsys):
    """`--set safety.fence_radius_m=50`: `fly` with that config scores the arbiter against 50 m, not 300."""
    from gcs.app import fly
    from gcs.core.loopback import loopback_pair
    from gcs.core.types import VehicleState

    code, out, _ = run_cli(["config", "show", "--set", "safety.fence_radius_m=50"], capsys)
    assert code == 0 and "fence_radius_m = 50.0" in out
    path = tmp_path / "fence.toml"
    path.write_text(out)
    args = cli.build_parser().parse_args(
        ["fly", "--config", str(path), "--control", "shared", "--bci", "sim:accuracy=0.8,seed=0"]
    )
    prep = fly.prepare(args)
    assert "fence_radius_m" not in config.to_dict(prep.config)["control"]  # one fence
    flight = fly.build_prepared(prep, connect=loopback_pair()[0])
    law = flight.control.controller
    assert law.fence_margin((45.0, 0.0, -5.0)) == pytest.approx(5.0)  # the envelope's 50 m fence, not 300 m
    step = law.step(1.0, 0.05, VehicleState(t_s=1.0, pos_ned_m=(45.0, 0.0, -5.0)), flight.control.reference.at(0.0))
    assert step.authority.extra["components"]["fence"] > 0  # 5 m from the fence scores; 255 m would not
    code, _, err = run_cli(["config", "show", "--set", "control.fence_radius_m=50"], capsys)
    assert code == 2 and "set [safety] fence_radius_m" in err and len(err.strip().splitlines()) == 1


def test_show_reports_the_log_level_fly_uses(tmp_path, capsys):
    import logging

    from gcs.app import fly
    from gcs.app.logsetup import level_from_args

    code, out, _ = run_cli(["config", "show", "--json"], capsys)
    assert code == 0
    shown = json.loads(out)["logging"]["level"]
    assert shown == "warning"
    args = cli.build_parser().parse_args(["fly"])
    prep = fly.prepare(args)
    assert prep.log_level == shown and level_from_args(args, prep.log_level) == logging.WARNING
    path = tmp_path / "c.toml"
    path.write_text('[logging]\nlevel = "info"\n')
    prep = fly.prepare(cli.build_parser().parse_args(["fly", "--config", str(path), "-v"]))
    assert prep.log_level == "info"
