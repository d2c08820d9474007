"""The configuration's validators, JSON Schema and one-line errors: pydantic v2 over `gcs.app.config_schema`.

Owns: one pydantic model per table of the tree, generated (once, lazily) from that table's dataclass — its
fields, type hints and defaults (the nested defaults at that place, e.g. the vertical axis's own gains) —
plus the rules of `gcs.app.config_schema`; each model converts to its dataclass after validation, so
`validate(data, source)` returns the `Config` tree of the consumers' own types. Scalars are strict (no "2" for 2,
no 1.5 for an integer, no true for a number), floats finite, unknown keys forbidden. `json_schema()` is the
same models as a JSON Schema for editors; `one_line(error, …)` turns a `pydantic.ValidationError` into the
config's one-line `UserError`, e.g. `config.toml: [safety] max_alt_m = -3: must be > 0`.
Must not: read files or know about flags (callers pass their names). The one config module that imports
pydantic (`gcs.app.config` imports it only when a config is checked).
"""

from __future__ import annotations

import dataclasses
import enum
import json
import math
import sys
import types
import typing
from collections.abc import Mapping
from functools import cache
from itertools import takewhile
from typing import Annotated, Any, Literal

from pydantic import (
    AfterValidator,
    ConfigDict,
    Field,
    PlainValidator,
    Strict,
    TypeAdapter,
    ValidationError,
    WithJsonSchema,
    create_model,
    model_validator,
)
from pydantic.json_schema import GenerateJsonSchema
from pydantic_core import PydanticCustomError

from gcs.app.config_schema import CROSS_RULES, REMOVED, Config, rules_of
from gcs.core.errors import UserError

RULE_ERROR = "config_rule"  # pydantic error type of the rules in gcs.app.config_schema
SCHEMA_URI = "http://json-schema.org/draft-07/schema#"  # the dialect TOML editors (taplo) read everywhere


def _hints(cls: type) -> dict[str, Any]:
    """Resolved annotations of a dataclass, in its own module's namespace."""
    module = sys.modules.get(cls.__module__)
    return typing.get_type_hints(cls, globalns=vars(module) if module else None)


def _fail(reason: str, **ctx: Any) -> typing.NoReturn:
    raise PydanticCustomError(RULE_ERROR, "{reason}", {"reason": reason, **ctx})


def _check(check: Any) -> AfterValidator:
    def run(value: Any) -> Any:
        reason = check(value) if value is not None else None
        if reason:
            _fail(reason)
        return value

    return AfterValidator(run)


def _optional_inner(hint: Any) -> Any | None:
    """T for `T | None`, else None."""
    if typing.get_origin(hint) in (typing.Union, types.UnionType) and type(None) in typing.get_args(hint):
        (inner,) = [a for a in typing.get_args(hint) if a is not type(None)]
        return inner
    return None


_BOUND_TEST = {"gt": float.__gt__, "ge": float.__ge__, "lt": float.__lt__, "le": float.__le__}
_BOUND_SCHEMA = {"gt": "exclusiveMinimum", "ge": "minimum", "lt": "exclusiveMaximum", "le": "maximum"}


def _number_or_word(rules: Mapping[str, Any]) -> Any:
    """`float | str` with `words`: a finite number within the bounds (an int is taken as a float) or one of
    the words (`speedup = "auto"`), as one validator so an error names the key, not a union member."""
    words = tuple(rules["words"])
    bounds = {k: float(rules[k]) for k in ("gt", "ge", "lt", "le") if k in rules}
    expected = f"expected a number or {' or '.join(json.dumps(w) for w in words)}"

    def parse(value: Any) -> float | str:
        if isinstance(value, str):
            if value in words:
                return value
            _fail(expected)
        if isinstance(value, bool) or not isinstance(value, (int, float)):
            _fail(expected)
        number = float(value)
        if not math.isfinite(number):
            _fail("must be a finite number")
        for kind, bound in bounds.items():
            if not _BOUND_TEST[kind](number, bound):
                _fail(f"must be {_BOUNDS[_BOUND_KINDS[kind]]} {bound:g}")
        return number

    number_schema: dict[str, Any] = {"type": "number", **{_BOUND_SCHEMA[k]: rules[k] for k in bounds}}
    return Annotated[
        float | str,
        PlainValidator(parse),
        WithJsonSchema({"anyOf": [number_schema, {"enum": list(words), "type": "string"}]}),
    ]


def _leaf_type(hint: Any, rules: Mapping[str, Any]) -> Any:
    """The pydantic type of one key: the dataclass's type hint with the key's rules."""
    if "words" in rules:
        return _number_or_word(rules)
    inner = _optional_inner(hint)
    if inner is not None:
        return _leaf_type(inner, rules) | None
    if "choices" in rules:
        t: Any = Literal[tuple(rules["choices"])]
    elif isinstance(hint, type) and issubclass(hint, enum.Enum):
        t = hint  # by value: "hover" -> Intent.HOVER
    elif hint in (bool, int, float, str):
        meta: list[Any] = [Strict()]
        bounds = {k: rules[k] for k in ("gt", "ge", "lt", "le") if k in rules}
        if bounds:
            meta.append(Field(**bounds))
        if rules.get("nonempty"):
            meta.append(Field(pattern=r"\S"))
        t = Annotated[(hint, *meta)]
    elif typing.get_origin(hint) is tuple:  # a TOML array of fixed length
        t = tuple[tuple(_leaf_type(a, {}) for a in typing.get_args(hint))]  # type: ignore[misc]  # a type built at runtime from the hint
    else:
        raise TypeError(f"unsupported config type {hint!r}")
    if "check" in rules:
        t = Annotated[t, _check(rules["check"])]
    return t


def _cross(rule: Any) -> Any:
    def check(self: Any) -> Any:
        problem = rule(self)
        if problem is not None:
            key, value, reason = problem
            _fail(reason, key=key, value=value)
        return self

    return model_validator(mode="after")(check)


def _table_type(cls: Any, default: Any, path: tuple[str, ...]) -> Any:
    """A pydantic model for the table at `path` (dataclass `cls`, defaults from `default`), validating to `cls`."""
    hints = _hints(cls)
    fields: dict[str, Any] = {}
    for f in dataclasses.fields(cls):
        rules = rules_of(cls, f)
        hint: Any = hints[f.name]
        value = getattr(default, f.name)
        extra: dict[str, Any] = {"description": rules.get("doc") or None}
        if dataclasses.is_dataclass(hint):
            t = _table_type(hint, value, (*path, f.name))
        else:
            t = _leaf_type(hint, rules)
            if rules.get("example") is not None:
                extra["examples"] = [rules["example"]]
        fields[f.name] = (t, Field(default=value, **extra))
    rule = CROSS_RULES.get(cls)
    name = "Config" + "".join(p.title().replace("_", "") for p in path)
    title = f"[{'.'.join(path)}]" if path else "brainpilot configuration"
    model = create_model(
        name,
        __config__=ConfigDict(
            extra="forbid", allow_inf_nan=False, title=title, field_title_generator=lambda key, _info: key
        ),
        __doc__=f"{cls.__module__}.{cls.__qualname__}",
        __validators__={"cross_rules": _cross(rule)} if rule else None,
        **fields,
    )
    names = [f.name for f in dataclasses.fields(cls)]
    return Annotated[model, AfterValidator(lambda m: cls(**{n: getattr(m, n) for n in names}))]


@cache
def _adapter() -> TypeAdapter:
    return TypeAdapter(_table_type(Config, Config(), ()))


def validate(
    data: Mapping[str, Any],
    source: str = "<config>",
    *,
    names: Mapping[str, str] | None = None,
    given: Mapping[str, Any] | None = None,
) -> Config:
    """The `Config` for `data` (a parsed TOML document: absent keys keep their defaults). A UserError worded
    by `one_line` (naming `source`, or the flag in `names` that gave the failing key) on the first problem."""
    try:
        return _adapter().validate_python(data)
    except ValidationError as exc:
        raise UserError(one_line(exc, source, data, names=names, given=given)) from None


class _TomlJsonSchema(GenerateJsonSchema):
    """TOML has no null (an unset key is left out), a table's defaults sit on its own keys, and a fixed-length
    array is draft-07's `items: [...]` (pydantic writes 2020-12's `prefixItems`)."""

    def nullable_schema(self, schema: Any) -> Any:
        return self.generate_inner(schema["schema"])

    def default_schema(self, schema: Any) -> Any:
        out = super().default_schema(schema)
        if out.get("default") is None or isinstance(out.get("default"), dict):
            out.pop("default", None)
        return out

    def tuple_schema(self, schema: Any) -> Any:
        out = super().tuple_schema(schema)
        if "prefixItems" in out:
            out["items"], out["additionalItems"] = out.pop("prefixItems"), False
        return out


def json_schema() -> dict[str, Any]:
    """JSON Schema of the config file (for taplo / VS Code: `#:schema ./brainpilot.schema.json`)."""
    out = _adapter().json_schema(schema_generator=_TomlJsonSchema, ref_template="#/definitions/{model}")
    return _wrap_refs({"$schema": SCHEMA_URI, "definitions": out.pop("$defs"), **out})


def _wrap_refs(node: Any) -> Any:
    """draft-07 ignores the siblings of a `$ref` (a table's description): wrap it in `allOf`, as older pydantic
    releases do themselves (so the shipped schema does not depend on the pydantic version)."""
    if isinstance(node, list):
        return [_wrap_refs(v) for v in node]
    if not isinstance(node, dict):
        return node
    node = {k: _wrap_refs(v) for k, v in node.items()}
    if "$ref" in node and len(node) > 1:
        node["allOf"] = [{"$ref": node.pop("$ref")}]
    return node


# ------------------------------------------------------------------------------------ one-line errors

_NOVALUE, _TABLE = object(), object()
_SIMPLE = {
    "int_type": "expected an integer",
    "float_type": "expected a number",
    "bool_type": "expected true or false",
    "string_type": "expected a string",
    "finite_number": "must be a finite number",
    "string_pattern_mismatch": "must not be empty",
    "model_type": "expected a table",
    "model_attributes_type": "expected a table",
}
_BOUNDS = {"greater_than": ">", "greater_than_equal": ">=", "less_than": "<", "less_than_equal": "<="}
_BOUND_KINDS = {"gt": "greater_than", "ge": "greater_than_equal", "lt": "less_than", "le": "less_than_equal"}


def show(value: Any) -> str:
    """A value as the error line shows it (TOML-like)."""
    if isinstance(value, enum.Enum):
        return show(value.value)
    if isinstance(value, str):
        return json.dumps(value)
    if isinstance(value, bool):
        return "true" if value else "false"
    if isinstance(value, float) and math.isnan(value):
        return "nan"
    if isinstance(value, (list, tuple)):
        return "[" + ", ".join(show(v) for v in value) + "]"
    if isinstance(value, dict):
        return "{…}"
    return str(value)


def _node(path: tuple[str, ...]) -> Any:
    """The dataclass of the table at `path`, `(hint, rules)` of the key at `path`, or None if there is none."""
    cls: Any = Config
    for i, part in enumerate(path):
        f = {f.name: f for f in dataclasses.fields(cls)}.get(part)
        if f is None:
            return None
        hint = _hints(cls)[part]
        if dataclasses.is_dataclass(hint):
            cls = hint
        elif i == len(path) - 1:
            return hint, rules_of(cls, f)
        else:
            return None
    return cls


def _lookup(data: Any, path: tuple[str, ...]) -> Any:
    for part in path:
        if not isinstance(data, Mapping) or part not in data:
            return _NOVALUE
        data = data[part]
    return data


def _reason(err: Mapping[str, Any], hint: Any, rules: Mapping[str, Any]) -> str:
    kind, ctx = err["type"], err.get("ctx") or {}
    if kind in _SIMPLE:
        return _SIMPLE[kind]
    if kind in _BOUNDS:
        (bound,) = ctx.values()
        return f"must be {_BOUNDS[kind]} {bound:g}"
    if kind in ("literal_error", "enum"):
        hint = _optional_inner(hint) or hint
        choices = rules.get("choices") or [m.value for m in hint]
        return f"expected one of {', '.join(map(str, choices))}"
    msg = str(err.get("msg", kind))
    return msg[:1].lower() + msg[1:]


def _explain(err: Mapping[str, Any], data: Mapping[str, Any]) -> tuple[tuple[str, ...], Any, str]:
    """(path of the key or table, value to show, reason) for one pydantic error."""
    loc = tuple(err["loc"])
    path = tuple(takewhile(lambda p: isinstance(p, str), loc))
    index = loc[len(path)] if len(loc) > len(path) else None
    raw = _lookup(data, path)
    value = raw if raw is not _NOVALUE else err.get("input", _NOVALUE)
    kind, ctx = err["type"], err.get("ctx") or {}
    if kind == RULE_ERROR:
        if "key" in ctx:
            return (*path, *str(ctx["key"]).split(".")), ctx["value"], ctx["reason"]
        return path, value, ctx["reason"]
    if kind == "extra_forbidden":
        dotted = ".".join(path)
        if dotted in REMOVED:
            return path, value, REMOVED[dotted]
        table = _node(path[:-1])
        known = ", ".join(f.name for f in dataclasses.fields(table)) if dataclasses.is_dataclass(table) else ""
        if len(path) == 1:
            return path, _TABLE, f"unknown section (known: {known})"
        return path, _NOVALUE, f"unknown key (known: {known})"
    if kind == "value_error":  # a consumer's own check (its __post_init__) on the whole table
        return path, _TABLE, str(err.get("msg", "")).removeprefix("Value error, ")
    node = _node(path)
    if not isinstance(node, tuple):  # a table
        return path, value, _SIMPLE.get(kind) or _reason(err, None, {})
    hint, rules = node
    if isinstance(value, Mapping):
        return path, value, "expected a value, not a table"
    if typing.get_origin(_optional_inner(hint) or hint) is tuple:
        n = len(typing.get_args(_optional_inner(hint) or hint))
        if index is not None and kind != "missing":
            return path, value, f"list item {show(err.get('input'))}: {_reason(err, float, {})}"
        return path, value, f"expected a list of {n} numbers"
    return path, value, _reason(err, hint, rules)


def one_line(
    exc: ValidationError,
    source: str,
    data: Mapping[str, Any],
    *,
    names: Mapping[str, str] | None = None,
    given: Mapping[str, Any] | None = None,
) -> str:
    """The first error as `SOURCE: [section] key = value: reason`; when the failing key came from a flag
    (`names[dotted] = "--speed"`, `given[dotted]` its value) as `--speed VALUE: reason`."""
    path, value, reason = _explain(exc.errors(include_url=False)[0], data)
    dotted = ".".join(path)
    if names and given and dotted in names and given.get(dotted) is not None:
        return f"{names[dotted]} {show(given[dotted])}: {reason}"
    if value is _TABLE:
        where = f"[{dotted}]"
    else:
        section, key = ".".join(path[:-1]), path[-1]
        where = f"[{section}] {key}" if section else key
        if value is not _NOVALUE:
            where += f" = {show(value)}"
    return f"{source}: {where}: {reason}"
