"""The mock's battery: a 4S-style LiPo whose voltage follows its state of charge and its load.

Owns: the open-circuit voltage curve, the always-on electronics draw, the consumed charge and the reported
`Battery` values. Must not: decide what a low battery means (thresholds and failsafe actions are each
personality's) or read parameters (the pack's cells, capacity and resistance are passed in).
"""

from __future__ import annotations

from collections.abc import Sequence
from itertools import pairwise
from typing import NamedTuple

from sitl_mock.autopilot.shared import NAN

# LiPo open-circuit voltage per cell against state of charge (typical curve).
LIPO_OCV = (
    (0.0, 3.27),
    (0.05, 3.61),
    (0.10, 3.69),
    (0.15, 3.71),
    (0.20, 3.73),
    (0.30, 3.77),
    (0.40, 3.79),
    (0.50, 3.82),
    (0.60, 3.87),
    (0.70, 3.92),
    (0.80, 3.97),
    (0.90, 4.07),
    (1.00, 4.20),
)
ELECTRONICS_A = 0.4  # flight controller + receiver + GPS draw, always on
DEFAULT_CAPACITY_MAH = 5000.0  # used when the capacity parameter is 0 (unset)


class Battery(NamedTuple):
    voltage_v: float
    current_a: float
    remaining_pct: float
    consumed_mah: float


def _interp(table: Sequence[tuple[float, float]], x: float) -> float:
    if x <= table[0][0]:
        return table[0][1]
    for (x0, y0), (x1, y1) in pairwise(table):
        if x <= x1:
            return y0 + (y1 - y0) * (x - x0) / (x1 - x0)
    return table[-1][1]


class BatteryModel:
    """Coulomb counting from full; `state` is what BATTERY_STATUS / SYS_STATUS report."""

    def __init__(self) -> None:
        self.consumed_mah = 0.0
        self.state = Battery(NAN, 0.0, 100.0, 0.0)

    def update(self, dt_s: float, motors_a: float, cells: int, capacity_mah: float, r_cell_ohm: float) -> None:
        current = ELECTRONICS_A + max(0.0, motors_a)
        self.consumed_mah += current * dt_s / 3.6
        cap = capacity_mah if capacity_mah > 0 else DEFAULT_CAPACITY_MAH
        soc = max(0.0, 1.0 - self.consumed_mah / cap)
        volt = cells * max(0.0, _interp(LIPO_OCV, soc) - current * r_cell_ohm)
        self.state = Battery(volt, current, round(100.0 * soc, 3), self.consumed_mah)
