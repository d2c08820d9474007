"""Zenoh telemetry out: a flight's state, setpoints, authority, BCI events, phases and the telemetry radio's
reports for viewers elsewhere.

Modules: `payloads` (keys, JSON schemas, rates; pure), `bridge` (`ZenohBridge`: the session and its worker
thread), `flight` (`flight_task` / `bridge_task`: the bridge following a flight's `FlightFeed`) and `viewer`
(`python -m gcs.sinks.zenoh --connect ENDPOINT [--vehicle NAME] [--kind KIND]` prints `KEY JSON` lines).

Owns: publishing the flight's feed over zenoh. Must not: stall or end the flight (a bounded drop-oldest queue
and one worker thread), accept commands, or read the `Flight`.
"""

from gcs.sinks.zenoh.bridge import ZenohBridge, require_zenoh
from gcs.sinks.zenoh.flight import bridge_task, flight_task
from gcs.sinks.zenoh.payloads import (
    KEY_PREFIX,
    KINDS,
    SCHEMA_VERSION,
    RateLimiter,
    Rates,
    authority_payload,
    bci_payload,
    check_vehicle,
    encode,
    event_payload,
    jsonable,
    key_for,
    radio_payload,
    setpoint_payload,
    state_payload,
)
from gcs.sinks.zenoh.viewer import main

__all__ = [
    "KEY_PREFIX",
    "KINDS",
    "SCHEMA_VERSION",
    "RateLimiter",
    "Rates",
    "ZenohBridge",
    "authority_payload",
    "bci_payload",
    "bridge_task",
    "check_vehicle",
    "encode",
    "event_payload",
    "flight_task",
    "jsonable",
    "key_for",
    "main",
    "radio_payload",
    "require_zenoh",
    "setpoint_payload",
    "state_payload",
]
