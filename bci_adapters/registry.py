"""`--bci SPEC` → adapter: spec parsing and discovery through the `brainpilot.bci_adapters` entry points.

A spec is `NAME` or `NAME:ARGS` (`lsl:name=Decoder,timeout=2`, `replay:flight.csv,speed=2`). The name picks
an entry point in group `brainpilot.bci_adapters`; the class's `from_spec(ARGS, context)` validates ARGS
(and e.g. loads a replay file) and returns an *unopened* adapter, so every bad spec fails with one-line
`UserError` before anything connects. Opening (`async with adapter`) is the caller's job.
"""

from __future__ import annotations

import re
from importlib import metadata
from typing import Any

from gcs.core.errors import UserError

from .base import AdapterContext

GROUP = "brainpilot.bci_adapters"
_NAME = re.compile(r"^[A-Za-z0-9_][A-Za-z0-9_.\-]*$")


def parse_spec(spec: str) -> tuple[str, str]:
    """'lsl:name=X' → ('lsl', 'name=X'); 'keyboard' → ('keyboard', ''). One-line UserError if malformed."""
    if not isinstance(spec, str) or not spec.strip():
        raise UserError("--bci: empty adapter spec (expected NAME[:ARGS], e.g. replay:FILE or lsl:name=NAME)")
    name, _, args = spec.strip().partition(":")
    name = name.strip()
    if not _NAME.match(name):
        raise UserError(f"--bci {spec!r}: bad adapter name {name!r} (expected NAME[:ARGS])")
    return name, args.strip()


def available() -> dict[str, metadata.EntryPoint]:
    """Registered adapters by spec name (first registration of a name wins)."""
    out: dict[str, metadata.EntryPoint] = {}
    for ep in metadata.entry_points(group=GROUP):
        out.setdefault(ep.name, ep)
    return out


def adapter_class(name: str) -> Any:
    """The class registered under `name`; UserError listing the known names if there is none."""
    eps = available()
    if name not in eps:
        known = ", ".join(sorted(eps)) or "none installed"
        raise UserError(f"--bci: unknown adapter {name!r} (known: {known})")
    try:
        cls = eps[name].load()
    except ImportError as exc:
        raise UserError(f"--bci {name}: adapter unavailable ({exc}); is its optional dependency installed?") from None
    if not hasattr(cls, "from_spec"):
        raise UserError(f"--bci {name}: entry point {eps[name].value} has no from_spec()")
    return cls


def open_adapter(spec: str, context: AdapterContext | None = None) -> Any:
    """Validate `spec` and build its adapter (not yet entered). Raises UserError on any bad input."""
    name, args = parse_spec(spec)
    cls = adapter_class(name)
    return cls.from_spec(args, context if context is not None else AdapterContext())


def validate_spec(spec: str, context: AdapterContext | None = None) -> None:
    """Raise UserError if `spec` would not open (same checks as `open_adapter`)."""
    open_adapter(spec, context)


def main(argv: list[str] | None = None) -> int:
    """`python -m bci_adapters.registry SPEC...`: validate specs as `--bci` would (exit 2, one line, on error)."""
    import sys

    argv = sys.argv[1:] if argv is None else argv
    if not argv:
        print(
            f"usage: python -m bci_adapters.registry SPEC...  (known: {', '.join(sorted(available()))})",
            file=sys.stderr,
        )
        return 2
    for spec in argv:
        try:
            adapter = open_adapter(spec)
        except UserError as exc:
            print(f"error: {exc}", file=sys.stderr)
            return 2
        print(f"{spec}: ok ({type(adapter).__module__}.{type(adapter).__name__})")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
