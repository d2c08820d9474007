"""One TOML configuration for everything the flags set, and the `brainpilot config` command.

Owns: loading a TOML file into the typed, frozen `Config` tree (`load_config`, `loads_config`), applying
flag overrides on top of it (`apply_overrides`, `config_from_args`: flags win over the file, the file over
the defaults), the adapters from the tree to its consumers (`to_flight_config`, `command_filter_kwargs`,
`rerun_kwargs`), writing it as TOML (`to_toml`, and the commented example `example_toml` through tomlkit),
and the command: `brainpilot config show [--config FILE] [--set KEY=VALUE]... [--json]`, `brainpilot config
example`, `brainpilot config schema` (the JSON Schema, for editors).
The tree itself — sections, keys, defaults, rules, docs — is `gcs.app.config_schema` (re-exported here);
validation, the JSON Schema and the wording of errors are `gcs.app.config_model` (pydantic).
Every bad input is one `gcs.core.errors.UserError` line naming file, section, key and value, e.g.
`config.toml: [safety] max_alt_m = -3: must be > 0`; unknown sections and keys are errors. A key that is
absent keeps its default; optional keys (default "unset") are simply left out of the file.
Must not: open connections, import heavy optional dependencies, or read clocks.
"""

from __future__ import annotations

import argparse
import dataclasses
import enum
import json
import sys
import tomllib
from collections.abc import Mapping
from pathlib import Path
from typing import Any, cast

import tomlkit

from gcs.app.config_schema import (  # noqa: F401
    CONTROLS,
    LOG_LEVELS,
    REMOVED,
    TRACKS,
    TURNS,
    BciSection,
    Config,
    ConnectionConfig,
    FlightSection,
    LineDims,
    LoggingSection,
    RerunSection,
    RunwayDims,
    SquareDims,
    StreamerSection,
    TrackSection,
    ZenohSection,
    rules_of,
)
from gcs.core.errors import UserError

# ---------------------------------------------------------------------------------------- load


def load_config(path: str | Path | None) -> Config:
    """The config in `path` (TOML) merged over the defaults; `None` → the defaults. UserError on bad input."""
    if path is None:
        return Config()
    path = Path(path)
    try:
        text = path.read_bytes()
    except FileNotFoundError:
        raise UserError(f"{path}: config file not found") from None
    except OSError as exc:
        raise UserError(f"{path}: cannot read config file ({exc.strerror})") from None
    return loads_config(text, source=str(path))


def loads_config(text: str | bytes, source: str = "<config>") -> Config:
    """Parse TOML text (see `load_config`); `source` names it in errors."""
    if isinstance(text, bytes):
        try:
            text = text.decode("utf-8")
        except UnicodeDecodeError as exc:
            raise UserError(f"{source}: not UTF-8 text (byte {exc.start})") from None
    try:
        data = tomllib.loads(text)
    except tomllib.TOMLDecodeError as exc:
        raise UserError(f"{source}: TOML syntax error: {exc}") from None
    return _validate(data, source)


def _validate(
    data: Mapping[str, Any], source: str, names: Mapping[str, str] | None = None, given: Mapping[str, Any] | None = None
) -> Config:
    from gcs.app.config_model import validate  # pydantic: imported when a config is checked, not by every command

    return validate(data, source, names=names, given=given)


def to_dict(config: Any) -> dict[str, Any]:
    """Plain nested dict (tuples as lists, enums as their values, unset keys as None)."""
    out: dict[str, Any] = {}
    for f in dataclasses.fields(config):
        value = getattr(config, f.name)
        out[f.name] = to_dict(value) if dataclasses.is_dataclass(value) else _plain(value)
    return out


def _plain(value: Any) -> Any:
    if isinstance(value, enum.Enum):
        return value.value
    if isinstance(value, tuple):
        return [_plain(v) for v in value]
    return value


def get(config: Config, dotted: str) -> Any:
    """The value at a dotted key, e.g. `get(cfg, "track.runway.radius_m")`."""
    obj: Any = config
    for part in dotted.split("."):
        obj = getattr(obj, part)
    return obj


def apply_overrides(
    config: Config,
    overrides: Mapping[str, Any],
    *,
    names: Mapping[str, str] | None = None,
    source: str = "command line",
) -> Config:
    """A new Config with `overrides` (dotted key → value) applied on top: flags win over the file.

    Values that are None are skipped (an argparse flag left at default None does not override the file).
    Each value passes the same checks as the file; errors name `names[key]` (e.g. "--speed") when given,
    else `source` and the dotted key.
    """
    data = to_dict(config)
    for dotted, value in overrides.items():
        if value is None:
            continue
        if dotted in REMOVED:
            raise UserError(f"{source}: config key {dotted!r} {REMOVED[dotted]}")
        *parents, key = dotted.split(".")
        table: Any = data
        for part in parents:
            table = table.get(part) if isinstance(table, dict) else None
        if not isinstance(table, dict) or key not in table or isinstance(table[key], dict):
            raise UserError(f"{source}: unknown config key {dotted!r}")
        table[key] = list(value) if isinstance(value, tuple) else value
    return _validate(data, source, names=names, given=overrides)


# ------------------------------------------------------------------ adapters to the consumers' configs


def to_flight_config(config: Config, connect: Any = None) -> Any:
    """`gcs.flight.flight.FlightConfig` for this config (`connect` overrides `connection.url`, e.g. a LoopbackEnd)."""
    from gcs.flight.flight import FlightConfig
    from gcs.flight.supervision import LinkPolicy, SignalAction
    from gcs.vehicle.preflight import PreflightMode
    from gcs.vehicle.session import SessionConfig

    c = config
    session = SessionConfig(
        link_timeout_s=c.connection.link_timeout_s,
        ack_timeout_s=c.connection.ack_timeout_s,
        retries=c.connection.retries,
        telemetry_hz=c.connection.telemetry_hz,
        status_hz=c.connection.status_hz,
        radio_adaptive=c.link.radio_adaptive,
    )
    try:
        return FlightConfig(
            connect=c.connection.url if connect is None else connect,
            track=c.track.name,
            altitude_m=c.track.altitude_m,
            speed_m_s=c.track.speed_m_s,
            laps=c.track.laps,
            duration_s=c.flight.duration_s,
            control=c.flight.control,
            tlog=c.flight.tlog,
            autopilot_fence=c.flight.autopilot_fence,
            # the texts as they are: FlightConfig turns them into its enums (and names a bad one)
            link_policy=cast(LinkPolicy, c.flight.link_policy),
            signal_action=cast(SignalAction, c.flight.on_signal),
            heartbeat_timeout_s=c.connection.heartbeat_timeout_s,
            ready_timeout_s=c.flight.ready_timeout_s,
            arm_retry_s=c.flight.arm_retry_s,
            link_wait_s=c.flight.link_wait_s,
            land_timeout_s=c.flight.land_timeout_s,
            stream_hz=c.streamer.rate_hz,
            stale_s=c.streamer.stale_s,
            budget_bytes_s=c.streamer.link_budget_b_s,
            sysid=c.connection.sysid,
            compid=c.connection.compid,
            session=session,
            safety=c.safety,
            track_dims=c.track.dims(),
            preflight=cast(PreflightMode, c.flight.preflight),
        )
    except ValueError as exc:
        raise UserError(f"config: {exc}") from None


def command_filter_kwargs(config: Config) -> dict[str, Any]:
    """Keyword arguments for `bci_adapters.hygiene.CommandFilter` from `[bci]`."""
    b = config.bci
    return {
        "max_age_s": b.max_age_s,
        "min_confidence": b.min_confidence,
        "dwell": b.dwell,
        "refractory_s": b.refractory_s,
    }


def rerun_kwargs(config: Config) -> dict[str, Any]:
    """Keyword arguments for `gcs.sinks.rerun.RerunSink` from `[rerun]` (`RerunSink(**rerun_kwargs(cfg))`)."""
    r = config.rerun
    return {
        "mode": r.mode,
        "state_hz": r.state_hz,
        "setpoint_hz": r.setpoint_hz,
        "control_hz": r.control_hz,
        "authority_hz": r.control_hz,
        "path_hz": r.path_hz,
    }


# dotted keys the standard `fly` flags map onto (argparse dest → dotted key), for the composition root
FLAG_KEYS: dict[str, str] = {
    "connect": "connection.url",
    "sysid": "connection.sysid",
    "heartbeat_timeout": "connection.heartbeat_timeout_s",
    "track": "track.name",
    "altitude": "track.altitude_m",
    "speed": "track.speed_m_s",
    "laps": "track.laps",
    "control": "flight.control",
    "duration": "flight.duration_s",
    "speedup": "flight.speedup",
    "link_policy": "flight.link_policy",
    "on_signal": "flight.on_signal",
    "preflight": "flight.preflight",
    "autopilot_fence": "flight.autopilot_fence",
    "radio_adapt": "link.radio_adaptive",
    "tlog": "flight.tlog",
    "record": "flight.record",
    "summary_json": "flight.summary_json",
    "bci": "bci.spec",
    "stream_rate": "streamer.rate_hz",
    "rerun": "rerun.mode",
    "zenoh": "zenoh.endpoint",
    "log_file": "logging.file",
}


def config_from_args(args: argparse.Namespace, flag_keys: Mapping[str, str] = FLAG_KEYS) -> Config:
    """`load_config(args.config)` with every flag in `flag_keys` that is not None applied on top.

    For the file to matter, the flags must default to None (argparse `default=None`); the config's own
    defaults then fill in what neither sets.
    """
    config = load_config(getattr(args, "config", None))
    overrides = {dotted: getattr(args, dest) for dest, dotted in flag_keys.items() if hasattr(args, dest)}
    names = {dotted: "--" + dest.replace("_", "-") for dest, dotted in flag_keys.items()}
    return apply_overrides(config, overrides, names=names)


# ---------------------------------------------------------------------------------------- TOML out

CONTROLLER_DEFAULT_NOTE = "    # default from controllers"
UNSET_NOTE = "    # unset by default"


def _toml_value(value: Any) -> str:
    return tomlkit.item(_plain(value)).as_string()


def _fill(table: Any, obj: Any, path: tuple[str, ...], comments: bool, commented: tuple[str, ...]) -> None:
    """Add the keys of `obj` (a section dataclass) to the tomlkit `table`, then its sub-tables."""
    dotted = ".".join(path)
    commented_out = any(dotted == p or dotted.startswith(p + ".") for p in commented)
    subs = []
    for f in dataclasses.fields(obj):
        value, rules = getattr(obj, f.name), rules_of(type(obj), f)
        doc = rules.get("doc", "")
        if dataclasses.is_dataclass(value):
            subs.append((f.name, value, doc))
            continue
        if comments and doc:
            table.add(tomlkit.comment(doc))
        if value is None:
            example = rules.get("example")
            shown = _toml_value(example) if comments and example is not None else "(unset)"
            table.add(tomlkit.comment(f"{f.name} = {shown}" + (UNSET_NOTE if comments else "")))
        elif commented_out:
            table.add(tomlkit.comment(f"{f.name} = {_toml_value(value)}{CONTROLLER_DEFAULT_NOTE}"))
        else:
            table.add(f.name, _plain(value))
    for name, value, doc in subs:
        sub = tomlkit.table(is_super_table=False)
        if comments and doc:
            sub.comment(doc)
        _fill(sub, value, (*path, name), comments, commented)
        table.add(name, sub)


def to_toml(config: Any, *, comments: bool = False, commented_sections: tuple[str, ...] = ()) -> str:
    """TOML text for `config` (loads back to an equal Config); unset keys are written as comments.

    With `comments`, every key and table carries its doc line. Keys of `commented_sections` (and their
    sub-tables) are written commented out, marked as defaults: the example does that for `[control]`,
    whose defaults belong to the controllers package.
    """
    doc = tomlkit.document()
    _fill(doc, config, (), comments, commented_sections)
    return doc.as_string()


SCHEMA_FILE = "brainpilot.schema.json"
EXAMPLE_HEADER = f"""\
#:schema ./{SCHEMA_FILE}
# brainpilot configuration (TOML). Every key is optional: a missing key keeps the default shown here.
# Use it with `brainpilot fly --config FILE` (flags override the file) and check the result with
# `brainpilot config show --config FILE`. Unknown sections/keys and bad values are rejected with one line.
# Frames: local NED around home, metres, seconds. Keys that are unset by default are shown commented out,
# with an example value.
# The [control] keys are shown commented out: their defaults are the controllers package's own
# (controllers.shared.ControlConfig) and follow it; uncomment a key to override it.
# Editors (taplo, VS Code "Even Better TOML") complete and check keys against the JSON Schema named on the
# first line: `brainpilot config schema > {SCHEMA_FILE}` next to your file.
# Regenerate: python -m gcs.app.config example > docs/brainpilot.example.toml
#             python -m gcs.app.config schema > docs/{SCHEMA_FILE}
"""


def example_toml() -> str:
    """The commented example config (all defaults)."""
    return EXAMPLE_HEADER + "\n" + to_toml(Config(), comments=True, commented_sections=("control",))


def schema_json() -> str:
    """The JSON Schema of the config file, as text."""
    from gcs.app.config_model import json_schema

    return json.dumps(json_schema(), indent=2, ensure_ascii=False) + "\n"


# ---------------------------------------------------------------------------------------- command


def configure(parser: argparse.ArgumentParser) -> None:
    """`brainpilot config show [--config FILE] [--set KEY=VALUE]... [--json]`, `example`, `schema`."""
    sub = parser.add_subparsers(dest="config_command", metavar="ACTION")
    sub.required = True
    show = sub.add_parser(
        "show",
        help="print the effective configuration (defaults < file < --set)",
        description="Print the effective configuration: the defaults, overridden by "
        "--config FILE, overridden by each --set.",
    )
    show.add_argument("--config", metavar="FILE", default=None, help="configuration file (TOML)")
    show.add_argument(
        "--set",
        metavar="KEY=VALUE",
        action="append",
        default=[],
        dest="set_values",
        help="override a dotted key, e.g. --set track.speed_m_s=5 (VALUE is TOML: "
        'numbers, true/false, "strings", [lists]; bare words are strings); repeatable',
    )
    show.add_argument("--json", action="store_true", help="print JSON instead of TOML")
    sub.add_parser(
        "example",
        help="print the commented example configuration",
        description="Print the commented example configuration (all defaults).",
    )
    sub.add_parser(
        "schema",
        help="print the JSON Schema of the configuration file (for editors)",
        description="Print the JSON Schema of the configuration file, for editors that check "
        f"TOML against one (taplo, VS Code): start the file with #:schema ./{SCHEMA_FILE}.",
    )


def parse_set(items: list[str]) -> dict[str, Any]:
    """['a.b=3', 'c.d=word'] → {'a.b': 3, 'c.d': 'word'}; UserError naming --set on malformed items."""
    out: dict[str, Any] = {}
    for item in items:
        key, sep, raw = item.partition("=")
        key = key.strip()
        if not sep or not key:
            raise UserError(f"--set {item!r}: expected KEY=VALUE, e.g. track.speed_m_s=5")
        raw = raw.strip()
        try:
            value = tomllib.loads(f"v = {raw}")["v"]
        except tomllib.TOMLDecodeError:
            value = raw
        out[key] = value
    return out


def run(args: argparse.Namespace) -> int:
    if args.config_command == "example":
        sys.stdout.write(example_toml())
        return 0
    if args.config_command == "schema":
        sys.stdout.write(schema_json())
        return 0
    config = load_config(args.config)
    sets = parse_set(args.set_values)
    config = apply_overrides(config, sets, names={k: f"--set {k}" for k in sets}, source="--set")
    if args.json:
        print(json.dumps(to_dict(config), indent=2, allow_nan=True))
    else:
        sys.stdout.write(to_toml(config))
    return 0


if __name__ == "__main__":
    if sys.argv[1:] == ["example"]:
        sys.stdout.write(example_toml())
    elif sys.argv[1:] == ["schema"]:
        sys.stdout.write(schema_json())
    else:
        print("usage: python -m gcs.app.config example | schema", file=sys.stderr)
        sys.exit(2)
