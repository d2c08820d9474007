"""`make bench`: speed and memory figures measured side by side (not part of `make test`).

Owns: the benchmark rigs and their printed/JSON results. Must not: be imported by brainpilot's packages
(an import-linter contract) or assert wall-clock targets in tests.
"""
