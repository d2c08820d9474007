"""The fuzzy gain tuner of the paper: Mamdani inference of (dKp, dKi, dKd) from error e and its rate ec.

Owns the rule tables (the paper's tables 1-3, rows e, columns ec) and an exact, fast inference engine; it
does no I/O and keeps no state. Universe [-3, 3] for inputs and outputs; seven triangular sets NB..PB peaking
at -3..3 (NB and PB are half-triangles, so the sets form a partition of unity); AND = min, implication = min,
aggregation = max, centroid defuzzification; inputs are clipped to the universe.

Why it is exact and cheap: with a partition of unity at most 2 x 2 rules fire, so every output set k is
clipped at a height h_k (the max strength of the rules naming it). On each unit interval of the output
universe only two neighbouring sets overlap, and the union of two clipped ramps has a closed-form area and
moment. Summed over the universe:

    area   = sum_k A_k(h_k) - sum_m D(min(h_m, h_m+1, 1/2))
    moment = sum_k M_k(h_k) - sum_m D(min(h_m, h_m+1, 1/2)) * (midpoint of interval m)

with F(h) = h - h^2/2 (area of a clipped unit ramp), G(h) = h/2 - h^3/6 (its first moment), A_k = 2F, M_k =
2 c_k F for an interior set peaking at c_k, A = F, M = -(2F + G) for NB and M = 2F + G for PB, and D(c) =
c - c^2 the area of the overlap of two neighbouring clipped ramps. The centroid is moment / area; the area
is never zero (the strongest rule fires at >= 1/2). A sampled Mamdani engine (scikit-fuzzy) converges to the
same value as its universe is refined; tests/unit/controllers/test_fuzzy.py checks the two agree within 1e-3.
"""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np

LABELS: tuple[str, ...] = ("NB", "NM", "NS", "ZO", "PS", "PM", "PB")
UNIVERSE: tuple[float, float] = (-3.0, 3.0)
_INDEX = {name: i for i, name in enumerate(LABELS)}

# The paper's tables 1-3. Rows: e = NB..PB (top to bottom); columns: ec = NB..PB (left to right).
KP_RULES: tuple[tuple[str, ...], ...] = (
    ("PB", "PB", "PB", "PB", "PB", "PB", "PM"),
    ("PM", "PM", "PM", "PM", "PM", "PM", "PM"),
    ("PS", "PS", "PS", "PS", "PS", "PS", "PS"),
    ("PS", "ZO", "ZO", "NS", "ZO", "ZO", "PS"),
    ("PS", "PS", "PS", "PS", "PS", "PS", "PS"),
    ("PM", "PM", "PM", "PM", "PM", "PM", "PM"),
    ("PM", "PM", "PS", "PS", "PS", "PM", "PB"),
)
KI_RULES: tuple[tuple[str, ...], ...] = (
    ("NB", "NB", "NB", "NB", "NB", "NB", "NB"),
    ("NM", "NM", "NM", "NM", "NM", "NM", "NM"),
    ("NS", "ZO", "PM", "PM", "PM", "ZO", "NS"),
    ("ZO", "PS", "PM", "PB", "PM", "PS", "ZO"),
    ("PM", "ZO", "PM", "PM", "PM", "ZO", "NS"),
    ("NM", "NM", "NM", "NM", "NM", "NM", "NM"),
    ("NB", "NB", "NB", "NB", "NB", "NB", "NB"),
)
KD_RULES: tuple[tuple[str, ...], ...] = (
    ("PB", "PM", "PS", "PS", "PS", "PM", "PM"),
    ("NS", "NS", "NS", "NS", "NS", "NS", "PM"),
    ("PS", "NS", "NM", "PM", "NM", "NS", "PS"),
    ("PS", "NS", "NM", "NM", "NM", "NS", "PS"),
    ("PS", "NS", "NM", "PM", "NM", "NS", "PS"),
    ("PM", "NS", "NS", "NS", "NS", "NS", "NS"),
    ("PB", "PM", "PS", "PS", "PS", "PM", "PM"),
)


def memberships(x: float) -> tuple[float, ...]:
    """Membership of x (clipped to [-3, 3]) in NB..PB; the seven values sum to 1."""
    x = min(max(float(x), -3.0), 3.0)
    return tuple(max(0.0, 1.0 - abs(x - (k - 3))) for k in range(7))


def _cell(x: float) -> tuple[int, float]:
    """Lower set index i in 0..5 and the fraction f in [0, 1] of x between peaks i and i + 1."""
    if x != x:
        raise ValueError("fuzzy input is NaN")
    if x <= -3.0:
        return 0, 0.0
    if x >= 3.0:
        return 5, 1.0
    u = x + 3.0
    i = int(u)
    if i > 5:
        i = 5
    return i, u - i


def _plan(corner_sets: list[int]) -> tuple[tuple, tuple]:
    """How to defuzzify one cell of one table: the distinct output sets fired by its four corner rules.

    slots: (corners naming the set, area coefficient of F, moment coefficient of F, moment coefficient of G);
    pairs: (slot, slot of the next set up, midpoint of the unit interval between them) for neighbouring sets.
    """
    distinct = sorted(set(corner_sets))
    slots = []
    for k in distinct:
        corners = tuple(c for c in range(4) if corner_sets[c] == k)
        if k == 0:
            slots.append((corners, 1.0, -2.0, -1.0))  # NB: area F, moment -(2F + G)
        elif k == 6:
            slots.append((corners, 1.0, 2.0, 1.0))  # PB: area F, moment 2F + G
        else:
            slots.append((corners, 2.0, 2.0 * (k - 3), 0.0))  # interior: area 2F, moment 2 c_k F
    pairs = tuple(
        (a, b, distinct[a] - 2.5)
        for a in range(len(distinct))
        for b in range(len(distinct))
        if distinct[b] == distinct[a] + 1
    )
    return tuple(slots), pairs


class GainTuner:
    """Mamdani fuzzy inference of (dKp, dKi, dKd) on [-3, 3] from three 7 x 7 rule tables (rows e, cols ec)."""

    def __init__(
        self, kp_rules: Sequence[Sequence[str]], ki_rules: Sequence[Sequence[str]], kd_rules: Sequence[Sequence[str]]
    ) -> None:
        tables = []
        for name, table in (("kp", kp_rules), ("ki", ki_rules), ("kd", kd_rules)):
            rows = [tuple(r) for r in table]
            if len(rows) != 7 or any(len(r) != 7 for r in rows):
                raise ValueError(f"fuzzy {name} rule table must be 7 x 7")
            bad = sorted({c for r in rows for c in r if c not in _INDEX})
            if bad:
                raise ValueError(f"fuzzy {name} rule table: unknown label(s) {bad} (known: {', '.join(LABELS)})")
            tables.append(tuple(rows))
        self.rules: tuple[tuple[tuple[str, ...], ...], ...] = tuple(tables)
        self._idx = np.array([[[_INDEX[c] for c in r] for r in t] for t in tables], dtype=np.intp)  # (3, 7, 7)
        # per cell (i, j) of the input grid: the output set of each of the four corner rules, per table
        self._flat_corner = np.array(
            [
                [[t * 7 + self._idx[t, i + a, j + b] for t in range(3)] for a in (0, 1) for b in (0, 1)]
                for i in range(6)
                for j in range(6)
            ],
            dtype=np.intp,
        )  # (36 cells, 4, 3)
        self._plans = [
            [
                tuple(_plan([int(self._idx[t, i + a, j + b]) for a in (0, 1) for b in (0, 1)]) for t in range(3))
                for j in range(6)
            ]
            for i in range(6)
        ]

    @classmethod
    def paper(cls) -> GainTuner:
        """The tuner with the paper's tables 1-3."""
        return cls(KP_RULES, KI_RULES, KD_RULES)

    def infer(self, e, ec):
        """(dkp, dki, dkd) for inputs on [-3, 3] (clipped). Floats in, floats out; arrays broadcast."""
        if isinstance(e, (float, int)) and isinstance(ec, (float, int)):
            return self._infer_scalar(float(e), float(ec))
        return self._infer_array(np.asarray(e, dtype=float), np.asarray(ec, dtype=float))

    def _infer_scalar(self, e: float, ec: float) -> tuple[float, float, float]:
        i, fe = _cell(e)
        j, fc = _cell(ec)
        ge, gc = 1.0 - fe, 1.0 - fc
        w = (ge if ge < gc else gc, ge if ge < fc else fc, fe if fe < gc else gc, fe if fe < fc else fc)
        out = []
        for slots, pairs in self._plans[i][j]:
            hs = []
            num = 0.0
            den = 0.0
            for corners, area_f, moment_f, moment_g in slots:
                h = w[corners[0]]
                for c in corners[1:]:
                    if w[c] > h:
                        h = w[c]
                hs.append(h)
                f = h - 0.5 * h * h
                den += area_f * f
                num += moment_f * f
                if moment_g:
                    num += moment_g * (0.5 * h - h * h * h / 6.0)
            for a, b, mid in pairs:
                c = hs[a] if hs[a] < hs[b] else hs[b]
                if c > 0.5:
                    c = 0.5
                d = c - c * c
                num -= d * mid
                den -= d
            out.append(num / den)
        return out[0], out[1], out[2]

    def _infer_array(self, e: np.ndarray, ec: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        e, ec = np.broadcast_arrays(e, ec)
        shape = e.shape
        if np.isnan(e).any() or np.isnan(ec).any():
            raise ValueError("fuzzy input is NaN")
        x = np.clip(e.reshape(-1), -3.0, 3.0) + 3.0
        y = np.clip(ec.reshape(-1), -3.0, 3.0) + 3.0
        out = np.empty((x.size, 3))
        for a in range(0, x.size, _CHUNK):  # cache-sized blocks: ~2x faster than one big pass
            out[a : a + _CHUNK] = self._block(x[a : a + _CHUNK], y[a : a + _CHUNK])
        out = out.T.reshape((3, *shape))
        return out[0], out[1], out[2]

    def _block(self, x: np.ndarray, y: np.ndarray) -> np.ndarray:
        """(n, 3) outputs for shifted, clipped inputs x = e + 3, y = ec + 3 in [0, 6]."""
        i = np.minimum(x.astype(np.intp), 5)
        j = np.minimum(y.astype(np.intp), 5)
        fe = x - i
        fc = y - j
        ge = 1.0 - fe
        gc = 1.0 - fc
        n = x.size
        # heights h[n, table, set] = max strength of the rules naming the set (scatter-max over 4 corners)
        off = self._flat_corner[i * 6 + j]  # (n, 4, 3) offsets table*7 + set
        off += (np.arange(n) * 21)[:, None, None]
        flat = np.zeros(n * 21)
        flat[off[:, 0, :]] = np.minimum(ge, gc)[:, None]
        for corner, w in ((1, np.minimum(ge, fc)), (2, np.minimum(fe, gc)), (3, np.minimum(fe, fc))):
            ix = off[:, corner, :]
            flat[ix] = np.maximum(flat[ix], w[:, None])
        h = flat.reshape(n, 3, 7)
        f = h * (1.0 - 0.5 * h)  # F(h), area of a clipped unit ramp
        h0 = h[:, :, 0]
        h6 = h[:, :, 6]
        c = np.minimum(h[:, :, :-1], h[:, :, 1:])
        np.minimum(c, 0.5, out=c)
        d = c * (1.0 - c)  # D, overlap of neighbouring sets
        # moment: 2 c_k F for interior sets, -(2F + G) for NB, 2F + G for PB, G(h) = h/2 - h^3/6
        num = f @ _MOMENT_F - d @ _MID + 0.5 * (h6 - h0) - (h6**3 - h0**3) / 6.0
        den = f @ _AREA_F - d.sum(axis=-1)
        return num / den


_CHUNK = 2048
_MOMENT_F = np.array([-2.0, -4.0, -2.0, 0.0, 2.0, 4.0, 2.0])
_AREA_F = np.array([1.0, 2.0, 2.0, 2.0, 2.0, 2.0, 1.0])
_MID = np.arange(6) - 2.5
