"""Tracking: the experiment's table (RMS / max cross-track, altitude error, lap time per control mode).

Method: `gcs.app.experiment.build_matrix` + `run_matrix`, i.e. `brainpilot experiment runway --trials 1` for every
mode (brain, shared, blend at BCI accuracy 0.8; auto, fixed, autopilot), calm air, seed 0: one lap of the
paper's runway per mode on the bundled mock, GCS and mock in one process on `VirtualTimeLoop` (lock-step,
deterministic for its seed), over two worker processes. Figures are simulated, so they do not depend on the
machine's load; the wall time does. One trial per mode, so no spread across trials: `brainpilot experiment
runway --trials N` gives mean ± sd.
"""

from __future__ import annotations

import math
import time

from benchmarks.common import write
from gcs.app.experiment import ALL_CONTROLS, build_matrix, run_matrix
from gcs.app.report import METRICS, SERIES_KEYS, format_table, group_rows


def main() -> None:
    specs = build_matrix(list(ALL_CONTROLS), [0.8], 1, 0, keep_series=False)
    t0 = time.perf_counter()
    runs = run_matrix(specs, jobs=2)
    wall = time.perf_counter() - t0
    rows = group_rows(runs)
    table = format_table(rows)
    print("\n".join("   " + line for line in table.splitlines()))
    print(f"   {len(runs)} flights in {wall:.1f} s wall")
    keys = [
        "control",
        "accuracy",
        "completed",
        "flight_completed",
        "exit_reason",
        "rms_cross_track_m",
        "max_cross_track_m",
        "rms_altitude_error_m",
        "lap_time_s",
        "bci_authority_fraction",
        "switches",
        "switches_per_min",
        "itr_bits_per_min",
        "setpoints_sent",
        "wall_s",
    ]
    records = [{k: r.get(k) for k in keys} for r in runs]
    clean = [{k: (None if isinstance(v, float) and math.isnan(v) else v) for k, v in row.items()} for row in rows]
    write(
        "tracking",
        {
            "method": __doc__.split("Method: ")[1].strip(),
            "metrics": [m[0] for m in METRICS],
            "rows": clean,
            "runs": records,
            "table_md": table,
            "wall_s": wall,
            "series_keys_dropped": list(SERIES_KEYS),
        },
    )


if __name__ == "__main__":
    main()
