"""The chaos soak: long shared-control flights on the in-process mock under randomly scheduled, seeded faults.

Owns: the fault model and its seeded schedule (`faults`), the flights of one seed with their fault injector and
invariant monitor (`run`), the JSON report and the plot (`report`), and the command line (`python -m tests.soak
--minutes 30 --seeds 20 --out DIR`; `make soak`). The suite's short version is tests/integration/test_soak_short.py.
Must not: change what a flight does (it only injects faults at the mock, the link and the BCI, and watches), read
the wall clock for anything but the report's timing, or weaken an invariant to make a seed pass.
"""
