"""The fuzzy gain tuner: tables equal the paper's, exact against scikit-fuzzy, broadcasting, symmetries."""

from __future__ import annotations

import functools
import re
from pathlib import Path

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from controllers.fuzzy import KD_RULES, KI_RULES, KP_RULES, LABELS, GainTuner, memberships

TABLES_MD = Path(__file__).resolve().parents[2] / "data" / "paper_fuzzy_tables.md"
STEP = 0.002  # fine enough: the sampled engine is within ~1e-5 of the exact centroid
U = np.round(np.arange(-3.0, 3.0 + STEP / 2, STEP), 10)


def parse_paper_tables(text: str) -> dict[str, list[list[str]]]:
    """{'Kp'|'Ki'|'Kd': 7 rows of 7 labels} from the markdown copy of the paper's tables 1-3."""
    out: dict[str, list[list[str]]] = {}
    for m in re.finditer(r"Table \d (K[pid]) fuzzy rule table\n(.*?)(?=\nTable \d|\Z)", text, re.S):
        rows = []
        header = None
        for line in m.group(2).splitlines():
            cells = [c.strip() for c in line.strip().strip("|").split("|")]
            if len(cells) != 8 or set("".join(cells)) <= set("-"):
                continue
            if cells[0] == "" and cells[1:] != [""] * 7:
                header = cells[1:]
                continue
            if cells[0] in LABELS:
                rows.append((cells[0], cells[1:]))
        assert header == list(LABELS), f"{m.group(1)}: ec header {header}"
        assert [r[0] for r in rows] == list(LABELS), f"{m.group(1)}: e rows {[r[0] for r in rows]}"
        out[m.group(1)] = [r[1] for r in rows]
    return out


def test_rule_tables_equal_the_papers_tables():
    paper = parse_paper_tables(TABLES_MD.read_text())
    assert set(paper) == {"Kp", "Ki", "Kd"}
    assert [list(r) for r in KP_RULES] == paper["Kp"]
    assert [list(r) for r in KI_RULES] == paper["Ki"]
    assert [list(r) for r in KD_RULES] == paper["Kd"]
    assert GainTuner.paper().rules == (KP_RULES, KI_RULES, KD_RULES)


def test_memberships_form_a_partition_of_unity():
    for x in np.linspace(-4, 4, 161):
        mu = memberships(float(x))
        assert sum(mu) == pytest.approx(1.0)
        assert sum(m > 0 for m in mu) <= 2
    assert memberships(-3.0)[0] == 1.0 and memberships(3.0)[6] == 1.0 and memberships(0.0)[3] == 1.0


# --- reference Mamdani engine built from scikit-fuzzy ----------------------------------------------------
# scikit-fuzzy is a test-only dependency (pyproject [test] extra): imported by the tests marked needs("skfuzzy")


@functools.cache
def membership_functions() -> dict[str, np.ndarray]:
    """The seven triangular sets on U, built with skfuzzy.trimf."""
    import skfuzzy as fuzz

    def mf(label: str) -> np.ndarray:
        c = LABELS.index(label) - 3
        return fuzz.trimf(U, [max(c - 1, -3), c, min(c + 1, 3)])

    return {label: mf(label) for label in LABELS}


def skfuzzy_reference(e: np.ndarray, ec: np.ndarray) -> np.ndarray:
    """(3, n): min AND, min implication, max aggregation, centroid, on a 0.001 universe (skfuzzy primitives)."""
    import skfuzzy as fuzz

    MF = membership_functions()
    e = np.clip(np.ravel(e), -3, 3)
    ec = np.clip(np.ravel(ec), -3, 3)
    mu_e = {lab: fuzz.interp_membership(U, MF[lab], e) for lab in LABELS}
    mu_c = {lab: fuzz.interp_membership(U, MF[lab], ec) for lab in LABELS}
    out = np.empty((3, e.size))
    for t, table in enumerate((KP_RULES, KI_RULES, KD_RULES)):
        agg = np.zeros((e.size, U.size))
        for i, a in enumerate(LABELS):
            for j, b in enumerate(LABELS):
                w = np.fmin(mu_e[a], mu_c[b])
                rows = np.nonzero(w > 0)[0]
                if rows.size:
                    agg[rows] = np.fmax(agg[rows], np.fmin(w[rows, None], MF[table[i][j]][None, :]))
        out[t] = centroid_rows(agg)
        for r in range(0, e.size, max(1, e.size // 7)):  # spot-check against skfuzzy's own (slow) centroid
            assert abs(out[t, r] - fuzz.defuzz(U, agg[r], "centroid")) < 1e-9
    return out


def centroid_rows(mfx: np.ndarray) -> np.ndarray:
    """skfuzzy.defuzz(U, row, 'centroid') for every row: the same exact piecewise-linear integral, vectorized."""
    x1, x2 = U[:-1], U[1:]
    y1, y2 = mfx[:, :-1], mfx[:, 1:]
    area = 0.5 * (x2 - x1) * (y1 + y2)
    moment = (x2 - x1) * (y1 * (2 * x1 + x2) + y2 * (x1 + 2 * x2)) / 6.0
    return moment.sum(axis=1) / np.fmax(area.sum(axis=1), np.finfo(float).eps)


def skfuzzy_control_system():
    from skfuzzy import control as ctrl

    MF = membership_functions()
    e = ctrl.Antecedent(U, "e")
    ec = ctrl.Antecedent(U, "ec")
    outs = [ctrl.Consequent(U, name, defuzzify_method="centroid") for name in ("dkp", "dki", "dkd")]
    for var in (e, ec, *outs):
        for lab in LABELS:
            var[lab] = MF[lab]
    rules = [
        ctrl.Rule(e[a] & ec[b], tuple(o[t[i][j]] for o, t in zip(outs, (KP_RULES, KI_RULES, KD_RULES))))
        for i, a in enumerate(LABELS)
        for j, b in enumerate(LABELS)
    ]
    return ctrl.ControlSystemSimulation(ctrl.ControlSystem(rules))


@pytest.mark.needs("skfuzzy")
def test_exact_against_scikit_fuzzy_over_the_whole_square():
    # 41 x 41 grid covering [-3.5, 3.5]^2: the edges, the peaks, cell interiors and clipped outside inputs
    pts = np.linspace(-3.5, 3.5, 41)
    E, C = np.meshgrid(pts, pts, indexing="ij")
    want = skfuzzy_reference(E, C)
    tuner = GainTuner.paper()
    got = np.array(tuner.infer(E, C)).reshape(3, -1)
    assert np.abs(got - want).max() < 1e-3
    scalar = np.array([tuner.infer(float(x), float(y)) for x, y in zip(E.ravel(), C.ravel())]).T
    assert np.abs(scalar - want).max() < 1e-3
    # off-grid random points too (kinks of clipped sets fall between universe samples)
    rng = np.random.default_rng(7)
    x, y = rng.uniform(-3.2, 3.2, 300), rng.uniform(-3.2, 3.2, 300)
    assert np.abs(np.array(tuner.infer(x, y)) - skfuzzy_reference(x, y)).max() < 1e-3


@pytest.mark.needs("skfuzzy")
@pytest.mark.filterwarnings("ignore::DeprecationWarning")  # inside skfuzzy.control with numpy 2
def test_reference_engine_matches_the_scikit_fuzzy_control_api():
    sim = skfuzzy_control_system()
    tuner = GainTuner.paper()
    for e, ec in ((0.37, -1.21), (-2.5, 2.9), (3.0, -3.0), (1.5, 0.5), (-0.8, 0.05)):
        sim.input["e"] = e
        sim.input["ec"] = ec
        sim.compute()
        ctrl_api = [sim.output[k] for k in ("dkp", "dki", "dkd")]
        ref = skfuzzy_reference(np.array([e]), np.array([ec]))[:, 0]
        assert np.allclose(ctrl_api, ref, atol=1e-9)
        assert np.allclose(tuner.infer(e, ec), ctrl_api, atol=1e-3)


# --- API shape and properties -----------------------------------------------------------------------------


def test_floats_in_floats_out_and_arrays_broadcast():
    tuner = GainTuner.paper()
    out = tuner.infer(0.5, -1)
    assert len(out) == 3 and all(type(v) is float for v in out)
    a = tuner.infer(np.zeros((4, 1)), np.linspace(-3, 3, 5))
    assert all(v.shape == (4, 5) for v in a)
    b = tuner.infer(np.float64(0.5), np.array([-1.0, 2.0]))
    assert all(v.shape == (2,) for v in b)
    assert np.allclose([v[0] for v in b], tuner.infer(0.5, -1.0))
    c = tuner.infer(np.array(1.2), np.array(0.3))
    assert np.allclose([float(v) for v in c], tuner.infer(1.2, 0.3))
    with pytest.raises(ValueError):
        tuner.infer(float("nan"), 0.0)
    with pytest.raises(ValueError):
        tuner.infer(np.array([0.0, np.nan]), 0.0)


def test_inputs_are_clipped():
    tuner = GainTuner.paper()
    assert tuner.infer(10.0, -7.0) == tuner.infer(3.0, -3.0)
    assert np.allclose(np.ravel(tuner.infer(np.array([-99.0]), np.array([0.2]))), tuner.infer(-3.0, 0.2))


def test_at_a_rule_peak_the_output_is_that_rules_set_centroid():
    tuner = GainTuner.paper()
    # e = ZO, ec = ZO fires one rule at 1: Kp -> NS (peak -1), Ki -> PB (half triangle: centroid 3 - 1/3)
    dkp, dki, dkd = tuner.infer(0.0, 0.0)
    assert dkp == pytest.approx(-1.0) and dki == pytest.approx(3 - 1 / 3) and dkd == pytest.approx(-2.0)
    dkp, dki, dkd = tuner.infer(-3.0, -3.0)  # NB, NB: PB, NB, PB
    assert dkp == pytest.approx(3 - 1 / 3) and dki == pytest.approx(-3 + 1 / 3) and dkd == pytest.approx(3 - 1 / 3)


def test_odd_table_gives_an_odd_surface_and_constant_table_a_constant():
    def lab(k):
        return LABELS[min(max(k, 0), 6)]

    odd = [[lab(i + j - 3) for j in range(7)] for i in range(7)]  # the textbook antisymmetric table
    const = [["PS"] * 7 for _ in range(7)]
    tuner = GainTuner(odd, const, odd)
    x = np.linspace(-3, 3, 61)
    E, C = np.meshgrid(x, x)
    a = np.array(tuner.infer(E, C))
    b = np.array(tuner.infer(-E, -C))
    assert np.allclose(a[0], -b[0], atol=1e-12)
    assert np.allclose(a[1], 1.0, atol=1e-12)
    assert a[0].max() > 2.5 and a[0].min() < -2.5


def test_symmetries_the_paper_tables_imply():
    tuner = GainTuner.paper()
    x = np.linspace(-3, 3, 121)
    E, C = np.meshgrid(x, x, indexing="ij")
    kp, ki, kd = (np.asarray(v) for v in tuner.infer(E, C))
    kp_m, ki_m, kd_m = (np.asarray(v) for v in tuner.infer(-E, C))  # mirrored e
    kp_c, ki_c, kd_c = (np.asarray(v) for v in tuner.infer(E, -C))  # mirrored ec
    inner = np.abs(E) <= 1.0 + 1e-12
    # rows NS == PS and ZO palindromic in Kp and Kd: symmetric in e and in ec for |e| <= 1
    assert np.allclose(kp[inner], kp_m[inner]) and np.allclose(kp[inner], kp_c[inner])
    assert np.allclose(kd[inner], kd_m[inner]) and np.allclose(kd[inner], kd_c[inner])
    # Kp rows NM == PM too: symmetric in e for |e| <= 2
    mid = np.abs(E) <= 2.0 + 1e-12
    assert np.allclose(kp[mid], kp_m[mid])
    # Ki rows NB, NM, PM, PB are constant: no dependence on ec for |e| >= 2
    outer = np.abs(E) >= 2.0 - 1e-12
    assert np.allclose(ki[outer], ki_c[outer]) and np.allclose(ki[outer], ki_m[outer])
    assert np.all(ki[E <= -2.0 + 1e-12] < 0)


@settings(max_examples=300, deadline=None)
@given(st.floats(-5, 5), st.floats(-5, 5), st.floats(-0.01, 0.01), st.floats(-0.01, 0.01))
def test_outputs_bounded_and_continuous(e, ec, de, dc):
    tuner = GainTuner.paper()
    a = tuner.infer(e, ec)
    b = tuner.infer(e + de, ec + dc)
    for u, v in zip(a, b):
        assert -3.0 < u < 3.0
        assert abs(u - v) <= 25.0 * (abs(de) + abs(dc)) + 1e-12  # Lipschitz (slopes reach ~11 near set edges)
