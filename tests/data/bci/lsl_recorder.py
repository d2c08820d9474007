"""Test helper run in its own process: what LabRecorder does with brainpilot's two outlets.

usage: lsl_recorder.py NAME OUT.json TIMEOUT_S
Resolves NAME-events and NAME-state, prints "ready" once both inlets are open, records every sample with its
time stamp (no post-processing: the outlet's own stamps, plus the inlets' time corrections) until the events
stream says {"event": "end"} or TIMEOUT_S passes, and writes the streams' metadata and samples to OUT.json.
"""

import json
import sys
import time

import pylsl

from bci_adapters.lsl import quiet_liblsl

quiet_liblsl()
name, out, timeout = sys.argv[1], sys.argv[2], float(sys.argv[3])
deadline = time.monotonic() + timeout


def resolve(stream: str):
    while time.monotonic() < deadline:
        found = pylsl.resolve_byprop("name", stream, 1, 0.5)
        if found:
            return found[0]
    sys.exit(f"no stream {stream}")


def meta(info) -> dict:
    chans, ch = [], info.desc().child("channels").child("channel")
    while not ch.empty():
        chans.append({k: ch.child_value(k) for k in ("label", "unit", "type")})
        ch = ch.next_sibling()
    return {
        "name": info.name(),
        "type": info.type(),
        "source_id": info.source_id(),
        "channel_count": info.channel_count(),
        "nominal_srate": info.nominal_srate(),
        "channel_format": info.channel_format(),
        "channels": chans,
    }


events_in = pylsl.StreamInlet(resolve(f"{name}-events"), max_buflen=360)
state_in = pylsl.StreamInlet(resolve(f"{name}-state"), max_buflen=360)
rec = {"events_info": meta(events_in.info(5.0)), "state_info": meta(state_in.info(5.0)), "events": [], "state": []}
rec["events_correction"] = events_in.time_correction(5.0)
rec["state_correction"] = state_in.time_correction(5.0)
print("ready", flush=True)
ended = False
while time.monotonic() < deadline and not ended:
    samples, stamps = events_in.pull_chunk(timeout=0.05)
    for s, t in zip(samples, stamps, strict=True):
        rec["events"].append([t, s[0]])
        ended = ended or json.loads(s[0]).get("event") == "end"
    samples, stamps = state_in.pull_chunk(timeout=0.0)
    rec["state"] += [[t, list(s)] for s, t in zip(samples, stamps, strict=True)]
time.sleep(0.2)
samples, stamps = state_in.pull_chunk(timeout=0.2)
rec["state"] += [[t, list(s)] for s, t in zip(samples, stamps, strict=True)]
with open(out, "w") as f:
    json.dump(rec, f)
print("done", flush=True)
