"""The zenoh telemetry's wire format (pure): keys, JSON payload schemas, rates.

Keys, under `brainpilot/<vehicle>/`: `state` (VehicleState, <= 10 Hz), `setpoint` (the setpoints that left
after safety, <= 10 Hz), `authority` (on a change of holder, else <= 2 Hz), `bci` (every hygiene-log entry:
received, accepted, dropped, gated, stale) and `event` (phase changes, session events, bridge on/offline).
Every payload is one UTF-8 JSON object with `schema` ("brainpilot.state", ...), `version` (1), `vehicle`,
`seq` (per key), `t_s` (the data's time on the flight's session clock, s) and `bridge_t_s` (when the
bridge took it, same clock; a held setpoint keeps its `t_s`); NaN/inf become null. Rates are per wall second.
Must not: do I/O or import zenoh.
"""

from __future__ import annotations

import collections
import enum
import json
import math
from collections.abc import Mapping
from dataclasses import dataclass
from typing import Any

SCHEMA_VERSION = 1
KEY_PREFIX = "brainpilot"
DEFAULT_VEHICLE = "vehicle1"  # brainpilot/<vehicle>/...
KINDS = ("state", "setpoint", "authority", "bci", "event", "radio")
_BAD_CHUNK = set("/*$?#@ \t\r\n")


@dataclass(frozen=True, slots=True)
class Rates:
    """Upper bounds per wall second (authority also goes out at once when its holder changes)."""

    state_hz: float = 10.0
    setpoint_hz: float = 10.0
    authority_hz: float = 2.0
    poll_hz: float = 10.0  # how often phase and the BCI hygiene log are looked at

    def __post_init__(self) -> None:
        for name in ("state_hz", "setpoint_hz", "authority_hz", "poll_hz"):
            v = getattr(self, name)
            if not (isinstance(v, (int, float)) and math.isfinite(v) and v > 0):
                raise ValueError(f"{name} must be a number > 0, got {v!r}")


def check_vehicle(name: str) -> str:
    """A vehicle name is one key-expression chunk: non-empty, no '/', wildcards, '$', '?', '#', '@' or spaces."""
    if not isinstance(name, str) or not name or any(c in _BAD_CHUNK for c in name):
        raise ValueError(f"expected one key chunk like vehicle1 (no '/', '*', '$', '?', '#', spaces), got {name!r}")
    return name


def key_for(vehicle: str, kind: str) -> str:
    return f"{KEY_PREFIX}/{vehicle}/{kind}"


def jsonable(value: Any) -> Any:
    """Plain JSON types: tuples → lists, enums → names, NaN/inf → None, dataclass-likes → repr fallback."""
    if value is None or isinstance(value, (bool, str)):
        return value
    if isinstance(value, enum.Enum):
        return value.value if isinstance(value, str) else value.name
    if isinstance(value, int):
        return value
    if isinstance(value, float):
        return value if math.isfinite(value) else None
    if isinstance(value, Mapping):
        return {str(k): jsonable(v) for k, v in value.items()}
    if isinstance(value, (list, tuple, set, frozenset, collections.deque)):
        return [jsonable(v) for v in value]
    try:  # numpy scalars and arrays
        import numpy as np

        if isinstance(value, np.generic):
            return jsonable(value.item())
        if isinstance(value, np.ndarray):
            return jsonable(value.tolist())
    except ImportError:  # pragma: no cover
        pass
    return repr(value)


def _head(kind: str, vehicle: str, t_s: float) -> dict[str, Any]:
    return {"schema": f"{KEY_PREFIX}.{kind}", "version": SCHEMA_VERSION, "vehicle": vehicle, "t_s": t_s}


def state_payload(vehicle: str, st: Any) -> dict[str, Any]:
    """A `gcs.core.types.VehicleState` (plus `altitude_m` = −down, metres above the local origin)."""
    out = _head("state", vehicle, st.t_s)
    out.update(
        time_boot_ms=st.time_boot_ms,
        pos_ned_m=st.pos_ned_m,
        vel_ned_m_s=st.vel_ned_m_s,
        altitude_m=-st.pos_ned_m[2],
        roll_rad=st.roll_rad,
        pitch_rad=st.pitch_rad,
        yaw_rad=st.yaw_rad,
        yaw_rate_rad_s=st.yaw_rate_rad_s,
        armed=st.armed,
        mode=st.mode,
        custom_mode=st.custom_mode,
        landed_state=st.landed_state,
        battery_v=st.battery_v,
        battery_pct=st.battery_pct,
        gps_fix=st.gps_fix,
        satellites=st.satellites,
        home_lat_lon_alt=st.home_lat_lon_alt,
        link_age_s=st.link_age_s,
        link_loss=st.link_loss,
    )
    return out


def setpoint_payload(vehicle: str, sp: Any) -> dict[str, Any]:
    """A `gcs.core.types.Setpoint` as sent (None = that field not controlled); `frame` by name."""
    out = _head("setpoint", vehicle, sp.t_s)
    out.update(
        pos_ned_m=sp.pos_ned_m,
        vel_ned_m_s=sp.vel_ned_m_s,
        acc_ned_m_s2=sp.acc_ned_m_s2,
        yaw_rad=sp.yaw_rad,
        yaw_rate_rad_s=sp.yaw_rate_rad_s,
        frame=getattr(sp.frame, "name", sp.frame),
    )
    return out


def authority_payload(vehicle: str, auth: Any) -> dict[str, Any]:
    """A `gcs.core.types.Authority`: alpha 1 = brain, 0 = assistant."""
    out = _head("authority", vehicle, auth.t_s)
    out.update(alpha=auth.alpha, holder=auth.holder, score=auth.score, reason=auth.reason, extra=auth.extra)
    return out


def bci_payload(vehicle: str, entry: Any) -> dict[str, Any]:
    """A `bci_adapters.hygiene.LogEntry`: action received|accepted|dropped|gated|stale, with its reason."""
    out = _head("bci", vehicle, entry.t_s)
    out.update(
        action=entry.action,
        reason=entry.reason,
        source=entry.source,
        label=entry.label,
        intent=entry.intent,
        confidence=entry.confidence,
        detail=entry.detail,
    )
    return out


def radio_payload(vehicle: str, st: Any) -> dict[str, Any]:
    """A `gcs.vehicle.radio.RadioStatus`: the telemetry radio's report (SiK units, dBm where known)."""
    out = _head("radio", vehicle, st.t_s)
    out.update(
        sysid=st.sysid,
        compid=st.compid,
        rssi=st.rssi,
        remrssi=st.remrssi,
        rssi_dbm=st.rssi_dbm,
        remrssi_dbm=st.remrssi_dbm,
        noise=st.noise,
        remnoise=st.remnoise,
        txbuf_pct=st.txbuf_pct,
        rxerrors=st.rxerrors,
        fixed=st.fixed,
        slowdown_s=st.slowdown_s,
    )
    return out


def event_payload(vehicle: str, t_s: float, kind: str, text: str, data: Mapping | None = None) -> dict[str, Any]:
    """kind: phase | bridge | a `gcs.vehicle.session.SessionEvent` kind (link_lost, mode, armed, statustext, ...)."""
    out = _head("event", vehicle, t_s)
    out.update(kind=kind, text=text, data=dict(data or {}))
    return out


def encode(payload: Mapping[str, Any]) -> bytes:
    return json.dumps(jsonable(payload), separators=(",", ":"), allow_nan=False).encode("utf-8")


class RateLimiter:
    """`ready(now_s)` is True at most once per `period_s` (pure: time passed in)."""

    def __init__(self, period_s: float) -> None:
        self.period_s = float(period_s)
        self._last = -math.inf

    def ready(self, now_s: float) -> bool:
        if now_s - self._last >= self.period_s * (1.0 - 1e-6):  # float sums of ticks fall just short
            self._last = now_s
            return True
        return False

    def reset(self, now_s: float) -> None:
        """Count `now_s` as a send (the next `ready` is one period later)."""
        self._last = now_s
