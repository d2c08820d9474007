"""Fuzz targets for every input brainpilot reads (issue 13 item 3).

Owns: `targets` (one function per input, taking bytes and asserting its invariant), the bounded run of the suite
(`test_fuzz_bounded.py`, hypothesis, deterministic) and the runner `python -m tests.fuzz` (`make fuzz`: atheris
when installed, else hypothesis). Regression inputs live in `tests/data/fuzz/<target>/`.
Must not: open sockets, read files outside `tests/data`, or depend on wall-clock speed.
"""
