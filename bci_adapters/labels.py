"""Label → `Intent` mapping shared by every adapter: the default vocabulary, common synonyms, marker codes.

Owns only the vocabulary tables and their parsing. A label that maps to nothing is *unknown*: callers reject
and count it (see `bci_adapters.hygiene`); it never becomes a `BciCommand`.

Labels are normalised before lookup: surrounding whitespace stripped, lower-cased, `-`/space → `_`.
Integer marker codes (OpenViBE stimulations, BCI2000 states, any decoder's class index) map through a code
table; `DEFAULT_MARKER_CODES` is documented in docs/adapters.md and can be overridden per stream.
"""

from __future__ import annotations

import re
from collections.abc import Mapping

from gcs.core.types import DEFAULT_VOCABULARY, Intent

# Synonyms seen in decoders and toolkits, normalised. Every Intent's own value maps to itself.
SYNONYMS: dict[str, Intent] = {
    **{i.value: i for i in Intent},
    # forward
    "fwd": Intent.FORWARD,
    "ahead": Intent.FORWARD,
    "go": Intent.FORWARD,
    "straight": Intent.FORWARD,
    "push": Intent.FORWARD,
    "feet": Intent.FORWARD,
    "foot": Intent.FORWARD,
    "both_feet": Intent.FORWARD,
    # left / right (motor-imagery class names)
    "l": Intent.LEFT,
    "left_hand": Intent.LEFT,
    "lh": Intent.LEFT,
    "mi_left": Intent.LEFT,
    "r": Intent.RIGHT,
    "right_hand": Intent.RIGHT,
    "rh": Intent.RIGHT,
    "mi_right": Intent.RIGHT,
    # vertical
    "ascend": Intent.UP,
    "climb": Intent.UP,
    "rise": Intent.UP,
    "descend": Intent.DOWN,
    "sink": Intent.DOWN,
    # hold still
    "hold": Intent.HOVER,
    "stop": Intent.HOVER,
    "rest": Intent.HOVER,
    "idle": Intent.HOVER,
    "neutral": Intent.HOVER,
    "stay": Intent.HOVER,
    "none": Intent.HOVER,
    "brake": Intent.HOVER,
    # yaw
    "turn_left": Intent.YAW_LEFT,
    "rotate_left": Intent.YAW_LEFT,
    "ccw": Intent.YAW_LEFT,
    "turn_right": Intent.YAW_RIGHT,
    "rotate_right": Intent.YAW_RIGHT,
    "cw": Intent.YAW_RIGHT,
    # land
    "landing": Intent.LAND,
    # OpenViBE stimulation names, as string markers
    "ovtk_gdf_left": Intent.LEFT,
    "ovtk_gdf_right": Intent.RIGHT,
    "ovtk_gdf_foot": Intent.FORWARD,
}

# Integer marker codes. 0..8: brainpilot's class indices; 769..771: OpenViBE/GDF motor-imagery stimulations
# (OVTK_GDF_Left 0x301, OVTK_GDF_Right 0x302, OVTK_GDF_Foot 0x303).
DEFAULT_MARKER_CODES: dict[int, Intent] = {
    0: Intent.HOVER,
    1: Intent.FORWARD,
    2: Intent.LEFT,
    3: Intent.RIGHT,
    4: Intent.UP,
    5: Intent.DOWN,
    6: Intent.YAW_LEFT,
    7: Intent.YAW_RIGHT,
    8: Intent.LAND,
    0x301: Intent.LEFT,
    0x302: Intent.RIGHT,
    0x303: Intent.FORWARD,
}

_NORMALISE = re.compile(r"[\s\-]+")


def normalise(label: str) -> str:
    return _NORMALISE.sub("_", label.strip().lower())


def map_label(label: str, extra: Mapping[str, Intent] | None = None) -> Intent | None:
    """The Intent a label names, or None if it is unknown. `extra` (normalised keys) wins over synonyms."""
    if not isinstance(label, str):
        return None
    key = normalise(label)
    if not key:
        return None
    if extra and key in extra:
        return extra[key]
    return SYNONYMS.get(key)


def map_code(code: int, table: Mapping[int, Intent] | None = None) -> Intent | None:
    """The Intent an integer marker code names in `table` (default `DEFAULT_MARKER_CODES`), or None."""
    return (DEFAULT_MARKER_CODES if table is None else table).get(int(code))


def known_labels() -> list[str]:
    """The canonical labels (Intent values), for error messages."""
    return [i.value for i in Intent]


def _split_list(text: str) -> list[str]:
    """Items of a spec list: separated by '+', ';' or '|' (commas separate spec fields)."""
    return [p.strip() for p in re.split(r"[+;|]", text) if p.strip()]


def parse_class_list(text: str) -> tuple[str, ...]:
    """`classes=left+right+rest` → ('left', 'right', 'rest'); each must be a known label."""
    names = tuple(_split_list(text))
    if not names:
        raise ValueError("expected class names separated by '+'")
    for name in names:
        if map_label(name) is None:
            raise ValueError(f"unknown class label {name!r} (known: {', '.join(known_labels())})")
    if len(set(names)) != len(names):
        raise ValueError("class names must be unique")
    return names


def parse_code_map(text: str) -> dict[int, Intent]:
    """`map=769:left+770:right+0:hover` → {769: LEFT, ...} (replaces the default code table)."""
    out: dict[int, Intent] = {}
    for item in _split_list(text):
        if ":" not in item:
            raise ValueError(f"expected CODE:LABEL, got {item!r}")
        code_text, label = item.split(":", 1)
        try:
            code = int(code_text.strip(), 0)
        except ValueError:
            raise ValueError(f"marker code must be an integer, got {code_text!r}") from None
        intent = map_label(label)
        if intent is None:
            raise ValueError(f"unknown label {label!r} (known: {', '.join(known_labels())})")
        out[code] = intent
    if not out:
        raise ValueError("expected CODE:LABEL pairs separated by '+'")
    return out


def parse_vocabulary(text: str) -> tuple[Intent, ...]:
    """`forward+left+right` → the Intents the operator may use."""
    out = []
    for name in _split_list(text):
        intent = map_label(name)
        if intent is None:
            raise ValueError(f"unknown label {name!r} (known: {', '.join(known_labels())})")
        out.append(intent)
    return tuple(dict.fromkeys(out)) or DEFAULT_VOCABULARY
