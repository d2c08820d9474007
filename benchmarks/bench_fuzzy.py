"""Fuzzy gain tuner: scalar and vectorised evaluations/s, and error and speed against scikit-fuzzy's control API."""

from __future__ import annotations

import time
import warnings

import numpy as np

from benchmarks.common import spread, write
from controllers.fuzzy import KD_RULES, KI_RULES, KP_RULES, LABELS, GainTuner


def _skfuzzy_sim(step: float = 0.001):
    import skfuzzy as fuzz
    from skfuzzy import control as ctrl

    u = np.round(np.arange(-3.0, 3.0 + step / 2, step), 10)
    e = ctrl.Antecedent(u, "e")
    ec = ctrl.Antecedent(u, "ec")
    outs = [ctrl.Consequent(u, n, defuzzify_method="centroid") for n in ("dkp", "dki", "dkd")]
    for var in (e, ec, *outs):
        for k, lab in enumerate(LABELS):
            c = k - 3
            var[lab] = fuzz.trimf(u, [max(c - 1, -3), c, min(c + 1, 3)])
    rules = [
        ctrl.Rule(e[a] & ec[b], tuple(o[t[i][j]] for o, t in zip(outs, (KP_RULES, KI_RULES, KD_RULES))))
        for i, a in enumerate(LABELS)
        for j, b in enumerate(LABELS)
    ]
    return ctrl.ControlSystemSimulation(ctrl.ControlSystem(rules), cache=False)


def main() -> None:
    tuner = GainTuner.paper()
    rng = np.random.default_rng(0)

    # scalar: plain Python floats, as a control tick calls it
    pts = rng.uniform(-3.5, 3.5, (20000, 2)).tolist()
    runs = []
    for _ in range(5):
        t0 = time.perf_counter()
        for e, ec in pts:
            tuner.infer(e, ec)
        runs.append((time.perf_counter() - t0) / len(pts) * 1e6)
    scalar_us = spread(runs)

    # vectorised: 10^6 points per call
    e = rng.uniform(-3.5, 3.5, 10**6)
    ec = rng.uniform(-3.5, 3.5, 10**6)
    rates = []
    for _ in range(5):
        t0 = time.perf_counter()
        tuner.infer(e, ec)
        rates.append(e.size / (time.perf_counter() - t0))
    vec = spread(rates)

    # scikit-fuzzy control API (fine universe): a few points only, it is slow
    sim = _skfuzzy_sim()
    few = [(0.37, -1.21), (-2.5, 2.9), (3.0, -3.0), (1.5, 0.5), (-0.8, 0.05), (2.2, -2.7), (-1.3, 1.7), (0.0, 0.0)]
    sk_ms, errs = [], []
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        for a, b in few:
            t0 = time.perf_counter()
            sim.input["e"] = a
            sim.input["ec"] = b
            sim.compute()
            sk_ms.append((time.perf_counter() - t0) * 1e3)
            ref = np.array([sim.output[k] for k in ("dkp", "dki", "dkd")])
            errs.append(float(np.abs(np.array(tuner.infer(a, b)) - ref).max()))
    sk = spread(sk_ms)
    ratio = sk["median"] * 1e3 / scalar_us["median"]
    print(
        f"   scalar: {scalar_us['median']:.2f} us/eval (min {scalar_us['min']:.2f}) = "
        f"{1e6 / scalar_us['median']:.0f} evals/s"
    )
    print(f"   vectorised: {vec['median']:.3g} evals/s (max {vec['max']:.3g})")
    print(f"   scikit-fuzzy control API: {sk['median']:.1f} ms/eval; speed ratio {ratio:.3g}x (scalar)")
    print(f"   max |error| vs scikit-fuzzy on {len(few)} points: {max(errs):.2e}")
    write(
        "fuzzy",
        {
            "scalar_us_per_eval": scalar_us,
            "scalar_evals_per_s": 1e6 / scalar_us["median"],
            "vector_evals_per_s": vec,
            "skfuzzy_ms_per_eval": sk,
            "speed_ratio_scalar": ratio,
            "max_abs_error_vs_skfuzzy": max(errs),
            "skfuzzy_points": few,
            "skfuzzy_universe_step": 0.001,
        },
    )


if __name__ == "__main__":
    main()
