"""Hypothesis strategies shared by the control-law property tests: arbitrary telemetry and BCI commands."""

from __future__ import annotations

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
