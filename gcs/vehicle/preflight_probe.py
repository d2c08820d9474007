"""Gathering what the preflight audit (`gcs.vehicle.preflight`) judges, over a running `VehicleSession`, and
writing its fixes. Nothing here arms or changes a mode.

Owns: reading the audit's parameters (alternative names tried in turn: SYSID_MYGCS, then MAV_GCS_SYSID), asking
for AUTOPILOT_VERSION (REQUEST_MESSAGE) and, on ArduPilot, the RC_CHANNELS stream group, listening for
AUTOPILOT_VERSION, RC_CHANNELS and RADIO_STATUS (a radio reports with its own sysid), waiting up to `wait_s` for
the readiness checks to settle, and the `Snapshot` of it all; `apply_fixes` writes parameters with the type the
vehicle reported, confirmed by the PARAM_VALUE echo (`gcs.link.params`).
Must not: decide what a value means (`gcs.vehicle.preflight`), arm, change modes, block, or read any clock but
the loop's.
"""

from __future__ import annotations

import asyncio
import math
from collections.abc import Sequence
from dataclasses import dataclass
from typing import Any

from pymavlink.dialects.v20 import ardupilotmega as mavlink

from gcs.core.clock import now
from gcs.link.codec import Autopilot
from gcs.link.params import Param, read_one, write_param
from gcs.vehicle.events import SEVERITY_WARNING
from gcs.vehicle.preflight import BciProbe, Check, Snapshot, wanted_params
from gcs.vehicle.session import VehicleSession

PARAM_TIMEOUT_S = 1.0
PARAM_TRIES = 2  # a parameter the vehicle does not have costs tries x timeout
MIN_LISTEN_S = 1.5  # listen at least this long for RC_CHANNELS / RADIO_STATUS / AUTOPILOT_VERSION
POLL_S = 0.1
RC_STREAM_HZ = 2


@dataclass(frozen=True, slots=True)
class Gathered:
    params: dict[str, Param]  # what the vehicle has of the audit's parameters, with their types
    snapshot: Snapshot

    def values(self) -> dict[str, float]:
        return {name: p.value for name, p in self.params.items()}


def firmware_text(msg: Any) -> str:
    """AUTOPILOT_VERSION.flight_sw_version (major<<24 | minor<<16 | patch<<8 | type) as `1.15.4` (+ type)."""
    v = int(msg.flight_sw_version)
    major, minor, patch, kind = v >> 24 & 0xFF, v >> 16 & 0xFF, v >> 8 & 0xFF, v & 0xFF
    kinds = {0: "dev", 64: "alpha", 128: "beta", 192: "rc", 255: ""}
    suffix = kinds.get(kind, f"type {kind}")
    return f"{major}.{minor}.{patch}" + (f" {suffix}" if suffix else "")


class _Listener:
    """AUTOPILOT_VERSION and RC_CHANNELS from the vehicle; RADIO_STATUS from anyone (the radio's own sysid)."""

    def __init__(self, session: VehicleSession) -> None:
        self.session = session
        self.firmware: str | None = None
        self.rc: tuple[int, int] | None = None  # chancount, rssi
        self.radio: tuple[int, int] | None = None

    def __call__(self, msg: Any) -> None:
        kind = msg.get_type()
        if kind == "RADIO_STATUS":
            self.radio = (int(msg.rssi), int(msg.remrssi))
            return
        if msg.get_srcSystem() != self.session.target_system:
            return
        if kind == "AUTOPILOT_VERSION":
            self.firmware = firmware_text(msg)
        elif kind == "RC_CHANNELS" and msg.chancount > 0:
            self.rc = (int(msg.chancount), int(msg.rssi))


async def read_params(session: VehicleSession) -> dict[str, Param]:
    """The audit's parameters the vehicle has (the first alternative name it answers for)."""
    bytewise = session.autopilot == Autopilot.PX4
    out: dict[str, Param] = {}
    for names in wanted_params(session.autopilot or Autopilot.PX4):
        for name in names:
            p = await read_one(
                session.link,
                session.target_system,
                session.target_component,
                name,
                bytewise=bytewise,
                timeout_s=PARAM_TIMEOUT_S,
                tries=PARAM_TRIES,
            )
            if p is not None:
                out[name] = p
                break
    return out


async def gather(session: VehicleSession, wait_s: float, bci: BciProbe | None = None) -> Gathered:
    """Parameters and telemetry of the vehicle `session` has heard (`wait_heartbeat` first). Waits until the
    readiness checks pass (or `wait_s` has passed, at least MIN_LISTEN_S) so a vehicle that just booted is seen
    as it will be, not as it was."""
    link = session.link
    listener = _Listener(session)
    link.add_handler(listener)
    t0 = now()
    try:
        session.commands.send_long(mavlink.MAV_CMD_REQUEST_MESSAGE, mavlink.MAVLINK_MSG_ID_AUTOPILOT_VERSION)
        if session.autopilot == Autopilot.ARDUPILOT:  # ArduCopter streams nothing it was not asked for
            link.send(
                link.mav.request_data_stream_encode(
                    session.target_system,
                    session.target_component,
                    mavlink.MAV_DATA_STREAM_RC_CHANNELS,
                    RC_STREAM_HZ,
                    1,
                )
            )
        params = await read_params(session)
        deadline = t0 + max(wait_s, MIN_LISTEN_S)
        asked_version_s = now()
        while now() < deadline:
            settled = now() - t0 >= MIN_LISTEN_S and not session.readiness.problems(now())
            if settled and listener.firmware is not None:
                break
            if listener.firmware is None and now() - asked_version_s >= 1.0:
                session.commands.send_long(mavlink.MAV_CMD_REQUEST_MESSAGE, mavlink.MAVLINK_MSG_ID_AUTOPILOT_VERSION)
                asked_version_s = now()
            await asyncio.sleep(POLL_S)
    finally:
        link.remove_handler(listener)
    return Gathered(params, snapshot(session, listener, t0, bci))


def snapshot(session: VehicleSession, listener: _Listener, since_s: float, bci: BciProbe | None) -> Snapshot:
    st = session.state
    t = session.telemetry
    battery_bit = mavlink.MAV_SYS_STATUS_SENSOR_BATTERY
    texts = tuple(text for t_s, sev, text in session.statustexts if t_s >= since_s - 0.5 and sev <= SEVERITY_WARNING)
    return Snapshot(
        autopilot=session.autopilot or Autopilot.GENERIC,
        firmware=listener.firmware,
        readiness=tuple(session.readiness.problems(now())),
        prearm_reported=bool(t.sensors_present & mavlink.MAV_SYS_STATUS_PREARM_CHECK),
        statustexts=texts,
        gps_fix=st.gps_fix,
        satellites=st.satellites,
        estimator_flags=t.estimator_flags,
        home_known=t.home_known,
        battery_present=bool(t.sensors_present & battery_bit),
        battery_healthy=bool(t.sensors_health & battery_bit) or not t.sensors_present & battery_bit,
        battery_v=st.battery_v if st.battery_v is not None else math.nan,
        battery_pct=st.battery_pct if st.battery_pct is not None else math.nan,
        rc_channels=listener.rc[0] if listener.rc else None,
        rc_rssi=listener.rc[1] if listener.rc else None,
        radio_rssi=listener.radio,
        link_loss=session.watch.loss(),
        bci=bci,
    )


async def apply_fixes(
    session: VehicleSession, params: dict[str, Param], fixes: Sequence[Check]
) -> list[tuple[Check, Param | None]]:
    """Write each fix (`check.param` = `check.fix_value`, the type the vehicle reported); returns each with the
    vehicle's PARAM_VALUE echo (None: no echo), in order."""
    bytewise = session.autopilot == Autopilot.PX4
    out: list[tuple[Check, Param | None]] = []
    for check in fixes:
        assert check.param is not None and check.fix_value is not None
        echo = await write_param(
            session.link,
            session.target_system,
            session.target_component,
            check.param,
            check.fix_value,
            params[check.param].ptype,
            bytewise=bytewise,
            timeout_s=PARAM_TIMEOUT_S,
            tries=3,
        )
        out.append((check, echo))
    return out
