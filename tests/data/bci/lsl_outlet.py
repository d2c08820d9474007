"""Test helper run in its own process: a pylsl outlet publishing decoded BCI commands.

usage: lsl_outlet.py markers|epoch-markers|probs|codes NAME SOURCE_ID LABEL[,LABEL...] [PERIOD_S]
Prints "ready" once the outlet exists, then pushes one sample per period, cycling through the labels
(probs: one channel per class "forward,left,right,hover", p=0.7 on the label's class;
labels "bad"/"nan" push malformed vectors; epoch-markers: string markers stamped with Unix-epoch nanoseconds,
as Timeflux's Send node does, instead of LSL's clock), until killed.
"""

import sys
import time

import pylsl

from bci_adapters.lsl import quiet_liblsl

quiet_liblsl()  # no liblsl INFO line on this helper's stderr either
kind, name, source_id, seq = sys.argv[1:5]
period = float(sys.argv[5]) if len(sys.argv) > 5 else 0.05
labels = seq.split(",")
classes = ["forward", "left", "right", "hover"]
if kind in ("markers", "epoch-markers"):
    info = pylsl.StreamInfo(name, "Markers", 1, pylsl.IRREGULAR_RATE, "string", source_id)
elif kind == "codes":
    info = pylsl.StreamInfo(name, "Markers", 1, pylsl.IRREGULAR_RATE, "int32", source_id)
else:
    info = pylsl.StreamInfo(name, "Signal", len(classes), 1.0 / period, "float32", source_id)
    chans = info.desc().append_child("channels")
    for c in classes:
        chans.append_child("channel").append_child_value("label", c)
outlet = pylsl.StreamOutlet(info)
print("ready", flush=True)
i = 0
while True:
    label = labels[i % len(labels)]
    if kind == "markers":
        outlet.push_sample([label])
    elif kind == "epoch-markers":
        outlet.push_sample([label], float(time.time_ns()))
    elif kind == "codes":
        outlet.push_sample([int(label)])
    else:
        if label == "bad":  # malformed: sums to 2
            p = [0.5] * len(classes)
        elif label == "nan":
            p = [float("nan")] * len(classes)
        else:
            p = [0.7 if c == label else 0.1 for c in classes]
        outlet.push_sample(p)
    i += 1
    time.sleep(period)
