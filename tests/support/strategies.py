"""Hypothesis strategies shared by the control-law property tests (arbitrary telemetry and BCI commands), and the
limits every law's output keeps on them."""

from __future__ import annotations

import math
from collections.abc import Iterator
from typing import Any

from hypothesis import strategies as st

from gcs.core.types import BciCommand, Intent

vec3 = st.tuples(st.floats(-400, 400), st.floats(-400, 400), st.floats(-50, 5))  # a position, NED m
vel3 = st.tuples(st.floats(-20, 20), st.floats(-20, 20), st.floats(-5, 5))  # a velocity, NED m/s
cmds = st.one_of(  # no command, or any decoded one
    st.none(),
    st.builds(
        BciCommand,
        t_s=st.floats(0, 1000),
        intent=st.sampled_from(list(Intent)),
        confidence=st.floats(0, 1),
        source=st.just("test"),
    ),
)
# one telemetry sample fed to a law: (t_s, pos, vel, yaw_rad, command)
samples = st.lists(st.tuples(st.floats(0, 300), vec3, vel3, st.floats(-4, 4), cmds), min_size=1, max_size=30)


def outputs_within_limits(law: Any, ticks: list, gen: Any, dt: float) -> Iterator[Any]:
    """Step `law` through `samples`' ticks, asserting each output's velocity is finite and within the config's
    speed limits and its alpha in [0, 1]; yields each output for the caller's own checks."""
    cfg = law.config
    s = law.initial_state()
    for t, pos, vel, yaw, bci in ticks:
        s, out = law.step(s, gen.at(t), pos, vel, yaw, bci, dt)
        v = out.vel_ned_m_s
        assert v is not None and all(math.isfinite(x) for x in v)
        assert math.hypot(v[0], v[1]) <= cfg.max_speed_xy_m_s + 1e-9 and abs(v[2]) <= cfg.max_speed_z_m_s + 1e-9
        assert 0.0 <= out.authority.alpha <= 1.0
        yield out
