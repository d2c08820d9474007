"""A motor-imagery decoder flying brainpilot, end to end: synthetic EEG → CSP + LDA → class probabilities on LSL
→ `brainpilot fly --control shared` against the bundled mock.

Owns: the whole example a lab can copy — a seeded 8-channel EEG simulator whose mu/beta band power drops over
the motor cortex of the imagined limb (no download), a calibration session, the decoder (MNE's CSP + scikit-learn's
LDA) and its k-fold cross-validated accuracy, the online loop (a simulated operator imagining a class sequence,
1 s windows classified at 2 Hz, the probabilities pushed on an LSL outlet whose channel labels are brainpilot
intents), `brainpilot sim` and `brainpilot fly` as subprocesses, and the report: the commands brainpilot
accepted (its `--lsl-out` event stream and `--summary-json`), their accuracy against what the operator
intended, and Wolpaw's ITR from that measured accuracy and the accepted commands' rate.
Must not: report a nominal accuracy (the one printed for the decoder is cross-validated; the online one is
measured), import brainpilot internals beyond `sitl_mock.runner.SimProcess` and `quiet_liblsl`.

    pip install 'brainpilot[lsl,examples]'
    python examples/decoder/mi_decoder.py                     # 60 s on the track at 1x
    python examples/decoder/mi_decoder.py --duration 15 --speedup 4 --json out.json

Exit code: brainpilot fly's (0: the flight completed).
"""

from __future__ import annotations

import argparse
import json
import math
import os
import signal as signal_mod
import socket
import subprocess
import sys
import tempfile
import threading
import time
import uuid
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
from scipy import signal

FS_HZ = 250.0
CHANNELS = ("FC3", "FC4", "C3", "Cz", "C4", "CP3", "CPz", "CP4")
# the decoder's classes = brainpilot intents (channel labels of the outlet); imagery → sensorimotor source
CLASSES = ("left", "right", "forward", "hover")  # left hand, right hand, feet, rest
ERD_SOURCE = {"left": "C4", "right": "C3", "forward": "Cz", "hover": None}  # contralateral; feet: midline
ERD_GAIN = 0.55  # band power of the imagining source drops to ERD_GAIN² (event-related desynchronisation)
WINDOW_S = 1.0  # the decoder's window, calibration and online
DECISION_HZ = 2.0  # online decisions per second (session time)
SEGMENT_S = 4.0  # the simulated operator holds each intention this long
CV_FOLDS = 5


# ------------------------------------------------------------------------------------------- synthetic EEG
class EegSimulator:
    """Continuous 8-channel EEG at 250 Hz, generated chunk by chunk with filter state carried over (µV-ish units).

    Three sensorimotor sources (under C3, Cz, C4) carry mu (9-12 Hz) and beta (18-24 Hz) rhythms; imagining a
    limb attenuates its source's amplitude by ERD_GAIN. A posterior alpha source unrelated to the task, 1/f
    background and sensor noise are mixed onto every channel through fixed, slightly individual spatial patterns.
    """

    SOURCES = ("C3", "Cz", "C4")

    def __init__(self, seed: int) -> None:
        self.rng = np.random.default_rng(seed)
        n_ch = len(CHANNELS)
        pos = {c: i for i, c in enumerate(CHANNELS)}
        neighbours = {"C3": ("FC3", "CP3", "Cz"), "Cz": ("C3", "C4", "CPz"), "C4": ("FC4", "CP4", "Cz")}
        self.patterns = np.full((n_ch, len(self.SOURCES)), 0.15)
        for j, src in enumerate(self.SOURCES):
            self.patterns[pos[src], j] = 1.0
            for nb in neighbours[src]:
                self.patterns[pos[nb], j] = 0.5
        self.patterns *= 1.0 + 0.1 * self.rng.standard_normal(self.patterns.shape)
        self.alpha_pattern = 0.6 + 0.2 * self.rng.random(n_ch)  # posterior alpha, volume-conducted everywhere
        self._mu = _StatefulFilter(signal.butter(4, [9, 12], "bandpass", fs=FS_HZ, output="sos"), 3)
        self._beta = _StatefulFilter(signal.butter(4, [18, 24], "bandpass", fs=FS_HZ, output="sos"), 3)
        self._alpha = _StatefulFilter(signal.butter(4, [8, 11], "bandpass", fs=FS_HZ, output="sos"), 1)
        self._pink = _StatefulFilter(signal.tf2sos([1.0], [1.0, -0.97]), n_ch)

    def chunk(self, label: str, n: int) -> np.ndarray:
        """The next `n` samples (channels × n) while the operator imagines `label`."""
        gains = np.ones((len(self.SOURCES), 1))
        if (src := ERD_SOURCE[label]) is not None:
            gains[self.SOURCES.index(src)] = ERD_GAIN
        rhythm = 4.0 * self._mu(self.rng.standard_normal((3, n))) + 2.0 * self._beta(self.rng.standard_normal((3, n)))
        eeg = self.patterns @ (gains * rhythm)
        eeg += self.alpha_pattern[:, None] * 3.0 * self._alpha(self.rng.standard_normal((1, n)))
        eeg += 0.25 * self._pink(self.rng.standard_normal((len(CHANNELS), n)))
        eeg += 0.6 * self.rng.standard_normal((len(CHANNELS), n))
        return eeg


class _StatefulFilter:
    """A causal IIR filter over channels × samples that continues across chunks."""

    def __init__(self, sos: np.ndarray, n_ch: int) -> None:
        self.sos = sos
        self.zi = np.zeros((sos.shape[0], n_ch, 2))

    def __call__(self, x: np.ndarray) -> np.ndarray:
        y, self.zi = signal.sosfilt(self.sos, x, axis=-1, zi=self.zi)
        return y


def band_filter() -> _StatefulFilter:
    """The decoder's preprocessing, causal so calibration and online see the same signal: 8-30 Hz."""
    return _StatefulFilter(signal.butter(4, [8, 30], "bandpass", fs=FS_HZ, output="sos"), len(CHANNELS))


# ----------------------------------------------------------------------------------------- the decoder
def calibrate(seed: int, trials_per_class: int) -> tuple[np.ndarray, np.ndarray]:
    """A cued calibration session: 2 s trials in random order; the epoch is the cue's [0.5, 1.5] s window."""
    rng = np.random.default_rng(seed + 1)
    sim, filt = EegSimulator(seed), band_filter()
    filt(sim.chunk("hover", int(2 * FS_HZ)))  # settle the filters
    order = rng.permutation(np.repeat(np.arange(len(CLASSES)), trials_per_class))
    start, n_win = int(0.5 * FS_HZ), int(WINDOW_S * FS_HZ)
    epochs = [filt(sim.chunk(CLASSES[k], int(2 * FS_HZ)))[:, start : start + n_win] for k in order]
    return np.stack(epochs), order


def make_decoder():
    """CSP (6 log-variance components) + LDA: deterministic, so no seed."""
    import mne
    from mne.decoding import CSP
    from sklearn.discriminant_analysis import LinearDiscriminantAnalysis
    from sklearn.pipeline import make_pipeline

    mne.set_log_level("WARNING")  # no per-fit rank/covariance report
    return make_pipeline(CSP(n_components=6, log=True, norm_trace=False), LinearDiscriminantAnalysis())


def cross_validate(x: np.ndarray, y: np.ndarray, seed: int) -> np.ndarray:
    """Stratified k-fold accuracies of a fresh decoder (the honest number: never scored on its training data)."""
    from sklearn.model_selection import StratifiedKFold, cross_val_score

    folds = StratifiedKFold(n_splits=CV_FOLDS, shuffle=True, random_state=seed)
    return cross_val_score(make_decoder(), x, y, cv=folds, scoring="accuracy")


def wolpaw_bits(p: float, n: int) -> float:
    """Bits per selection (Wolpaw et al. 2002) for accuracy `p` among `n` classes; 0 at or below chance."""
    if p <= 1.0 / n:
        return 0.0
    bits = math.log2(n) + p * math.log2(p)
    if p < 1.0:
        bits += (1 - p) * math.log2((1 - p) / (n - 1))
    return bits


# -------------------------------------------------------------------------------------- online + flight
@dataclass
class Decision:
    stamp: float  # LSL clock, as pushed
    t_s: float  # operator (session) time of the window's end
    intended: str
    decoded: str


@dataclass
class GcsEvents:
    """brainpilot's `--lsl-out NAME-events` markers, read in a thread (what LabRecorder would record)."""

    name: str
    events: list[tuple[float, dict]] = field(default_factory=list)
    found: threading.Event = field(default_factory=threading.Event)
    stop: threading.Event = field(default_factory=threading.Event)

    def run(self) -> None:
        import pylsl

        streams: list = []
        while not streams and not self.stop.is_set():
            streams = pylsl.resolve_byprop("source_id", f"brainpilot-{self.name}-events", 1, 0.5)
        if not streams:
            return
        inlet = pylsl.StreamInlet(streams[0], max_buflen=600, processing_flags=pylsl.proc_clocksync)
        inlet.open_stream(timeout=10.0)  # subscribed now (an inlet connects lazily): nothing after this is missed
        self.found.set()
        try:
            idle_after_stop = 0
            while idle_after_stop < 50:  # after fly exits: drain until nothing more arrives (1 s)
                # a short wait: "end" is read and the inlet closed before fly exits and its outlet vanishes
                # (liblsl would report that as a broken transmission)
                samples, stamps = inlet.pull_chunk(timeout=0.02)
                for (text,), stamp in zip(samples, stamps):
                    event = json.loads(text)
                    self.events.append((stamp, event))
                    if event.get("event") == "end":
                        return
                idle_after_stop = idle_after_stop + 1 if self.stop.is_set() and not samples else 0
        finally:
            inlet.close_stream()


def free_udp_port() -> int:
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def operator_plan(seed: int, total_s: float) -> list[str]:
    """The intended class for each SEGMENT_S segment: a seeded sequence, never the same class twice in a row."""
    rng = np.random.default_rng(seed + 2)
    plan = [str(rng.choice(CLASSES))]
    while len(plan) * SEGMENT_S < total_s:
        plan.append(str(rng.choice([c for c in CLASSES if c != plan[-1]])))
    return plan


def match_accepted(events: list[tuple[float, dict]], decisions: list[Decision]) -> list[tuple[dict, Decision]]:
    """Each command brainpilot accepted, paired with the decision it came from: the newest one pushed before
    it (LSL clock) with the same label, at most two decision periods earlier (a wall-time bound)."""
    out = []
    stamps = np.array([d.stamp for d in decisions])
    for stamp, ev in events:
        if ev.get("event") != "bci" or ev.get("action") != "accepted":
            continue
        i = int(np.searchsorted(stamps, stamp + 0.002, side="right")) - 1
        while i >= 0 and decisions[i].decoded != ev.get("label"):
            i -= 1
        if i >= 0 and stamp - decisions[i].stamp < 2.0 / DECISION_HZ:
            out.append((ev, decisions[i]))
    return out


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("--duration", type=float, default=60.0, help="seconds on the track [60]")
    parser.add_argument("--speedup", type=float, default=1.0, help="mock, GCS and EEG N times faster [1]")
    parser.add_argument("--seed", type=int, default=7, help="EEG, calibration order and operator plan [7]")
    parser.add_argument("--trials", type=int, default=40, help="calibration trials per class [40]")
    parser.add_argument("--autopilot", choices=("px4", "ardupilot"), default="px4")
    parser.add_argument("--stream", default=None, help="the decoder's LSL stream name [mi_decoder-RANDOM]")
    parser.add_argument("--json", type=Path, default=None, help="also write the figures as JSON")
    parser.add_argument("--summary-json", type=Path, default=None, help="keep brainpilot fly's flight summary")
    args = parser.parse_args(argv)
    signal_mod.signal(signal_mod.SIGTERM, lambda *_: sys.exit(143))  # a terminated run still ends sim and fly
    if not (args.duration > 0 and args.speedup > 0 and args.trials >= CV_FOLDS):
        parser.error("--duration and --speedup must be > 0, --trials at least the number of folds")

    # 1. calibration and the cross-validated accuracy
    x, y = calibrate(args.seed, args.trials)
    scores = cross_validate(x, y, args.seed)
    decoder = make_decoder().fit(x, y)
    chance = 1.0 / len(CLASSES)
    print(
        f"decoder: CSP(6) + LDA, {len(CLASSES)} classes, {len(y)} calibration epochs of {WINDOW_S:g} s; "
        f"cross-validated accuracy ({CV_FOLDS}-fold) {scores.mean():.3f} ± {scores.std():.3f} (chance {chance:.2f})",
        flush=True,
    )

    import pylsl

    from bci_adapters.lsl_inlet import quiet_liblsl
    from sitl_mock.runner import SimProcess

    quiet_liblsl()
    tag = uuid.uuid4().hex[:8]
    name = args.stream or f"mi_decoder-{tag}"
    source_id = f"mi-decoder-{name}"  # fixed per stream: brainpilot pins the source it started with
    gcs_name = f"bp-{tag}"
    info = pylsl.StreamInfo(name, "Probabilities", len(CLASSES), pylsl.IRREGULAR_RATE, "float32", source_id)
    chans = info.desc().append_child("channels")
    for c in CLASSES:
        chans.append_child("channel").append_child_value("label", c).append_child_value("type", "probability")
    # synchronous: push_sample writes to brainpilot's socket itself (no liblsl send thread to wake: lower
    # latency, docs/adapters.md); liblsl makes these for numeric streams only, and a push waits for the inlets
    outlet = pylsl.StreamOutlet(info, transport_flags=pylsl.transp_sync_blocking)

    port = free_udp_port()
    sim_args = ["--autopilot", args.autopilot, "--speedup", f"{args.speedup:g}", "--seed", str(args.seed)]
    if args.autopilot == "px4":
        sim_args += ["--mavlink", f"udpout:127.0.0.1:{port}"]
        connect = f"udpin:127.0.0.1:{port}"
    else:
        sim_args += ["--mavlink", "tcpin:127.0.0.1:0"]
        connect = ""
    workdir = tempfile.TemporaryDirectory(prefix="mi_decoder-")
    summary_path = args.summary_json or Path(workdir.name) / "summary.json"
    gcs = GcsEvents(gcs_name)
    reader = threading.Thread(target=gcs.run, name="gcs-events", daemon=True)
    decisions: list[Decision] = []
    with SimProcess(*sim_args) as sim:
        if not connect:
            connect = "tcp:127.0.0.1:" + sim.endpoints[0].rsplit(":", 1)[-1]  # the port it picked
        fly_cmd = [
            sys.executable, "-m", "gcs.app.cli", "fly", "--connect", connect,
            "--control", "shared", "--bci", f"lsl:name={name},source_id={source_id},timeout=30,silence=30",
            "--track", "runway", "--duration", f"{args.duration:g}", "--speedup", f"{args.speedup:g}",
            "--summary-json", str(summary_path), "--lsl-out", gcs_name, "--status", "off",
        ]  # fmt: skip
        reader.start()
        fly = subprocess.Popen(fly_cmd, env={**os.environ, "PYTHONUNBUFFERED": "1"})
        try:
            # 2. online: the operator imagines the plan; a 1 s window is classified every 0.5 s (session time)
            eeg, filt = EegSimulator(args.seed + 100), band_filter()
            plan = operator_plan(args.seed, 3600.0)
            step = int(FS_HZ / DECISION_HZ)
            n_win = int(WINDOW_S * FS_HZ)
            buf = filt(eeg.chunk(plan[0], n_win))
            # decide only once brainpilot's event stream is read (it appears when the flight connects), so
            # every command's fate is seen; fly has resolved our outlet (a stream with no samples yet) by then,
            # and `silence=30` keeps it from reporting that quiet start
            deadline = time.monotonic() + 60.0
            while fly.poll() is None and not gcs.found.wait(0.05) and time.monotonic() < deadline:
                pass
            t_s, k, wall0 = WINDOW_S, 0, time.monotonic()
            while fly.poll() is None:
                intended = plan[int(t_s // SEGMENT_S) % len(plan)]
                buf = np.concatenate([buf, filt(eeg.chunk(intended, step))], axis=1)[:, -n_win:]
                t_s += step / FS_HZ
                probs = decoder.predict_proba(buf[None])[0]
                stamp = pylsl.local_clock()
                outlet.push_sample([float(p) for p in probs], stamp)
                decisions.append(Decision(stamp, t_s, intended, CLASSES[int(np.argmax(probs))]))
                k += 1
                delay = wall0 + k / (DECISION_HZ * args.speedup) - time.monotonic()
                if delay > 0:
                    time.sleep(delay)  # a plain script: no event loop here to block
            code = fly.wait()
        finally:
            if fly.poll() is None:
                fly.terminate()
                try:
                    fly.wait(10)
                except subprocess.TimeoutExpired:
                    fly.kill()
                    fly.wait()
            gcs.stop.set()
            reader.join(15)
    del outlet

    # 3. what brainpilot accepted, its accuracy against the operator's intention, and the ITR
    summary = json.loads(summary_path.read_text()) if summary_path.exists() else {}
    workdir.cleanup()
    hygiene = summary.get("bci_hygiene", {})
    matched = match_accepted(gcs.events, decisions)
    accepted_events = sum(1 for _, e in gcs.events if e.get("event") == "bci" and e.get("action") == "accepted")
    online_acc = float(np.mean([d.decoded == d.intended for d in decisions])) if decisions else math.nan
    hits = sum(d.decoded == d.intended for _, d in matched)
    acc = hits / len(matched) if matched else math.nan
    span_s = (matched[-1][0]["t_s"] - matched[0][0]["t_s"] + 1.0 / DECISION_HZ) if matched else math.nan
    rate_per_min = 60.0 * len(matched) / span_s if matched else 0.0
    bits = wolpaw_bits(acc, len(CLASSES)) if matched else 0.0
    figures = {
        "cv_accuracy": float(scores.mean()),
        "cv_accuracy_std": float(scores.std()),
        "cv_folds": CV_FOLDS,
        "chance": chance,
        "commands_published": len(decisions),
        "online_decoder_accuracy": online_acc,
        "commands_received": summary.get("bci_commands_received", 0),
        "commands_accepted": hygiene.get("accepted", 0),
        "accepted_seen_on_lsl": accepted_events,
        "accepted_matched": len(matched),
        "accepted_accuracy": acc,
        "accepted_per_min": rate_per_min,
        "bits_per_command": bits,
        "itr_bits_per_min": bits * rate_per_min,
        "flight_completed": bool(summary.get("completed")),
        "brain_authority_fraction": summary.get("bci_authority_fraction"),
        "exit_code": code,
    }
    print(f"commands published: {len(decisions)} (online decoder accuracy vs intention {online_acc:.3f})")
    print(
        f"commands accepted by brainpilot: {figures['commands_accepted']} of {figures['commands_received']} "
        f"received ({accepted_events} seen on its LSL event stream, {len(matched)} matched to a decision)"
    )
    print(
        f"accepted commands' accuracy vs intention: {acc:.3f} ({hits}/{len(matched)}), "
        f"{rate_per_min:.1f} commands/min → ITR (Wolpaw, N={len(CLASSES)}) {bits:.3f} bits/command, "
        f"{bits * rate_per_min:.1f} bits/min"
    )
    print(f"flight: completed={figures['flight_completed']}, exit code {code}")
    if args.json is not None:
        args.json.write_text(json.dumps(figures, indent=2) + "\n")
    return code


if __name__ == "__main__":
    sys.exit(main())
