"""One target under atheris (libFuzzer): `python -m tests.fuzz.atheris_worker TARGET [libFuzzer flags] [CORPUS...]`.

Owns: instrumenting the packages under test and handing one target to `atheris.Fuzz`; the runner (`python -m
tests.fuzz`) starts one of these per target and reads libFuzzer's summary. A crash leaves its input in
`-artifact_prefix` (the runner points it at `tests/data/fuzz/<target>/`).
Must not: be imported by the suite (atheris is optional).
"""

from __future__ import annotations

import importlib
import logging
import sys

import atheris

from tests.fuzz import targets  # imports only pymavlink and gcs.core at the top

UNDER_TEST = (
    "bci_adapters.lsl_decode",
    "bci_adapters.registry",
    "bci_adapters.replay_format",
    "bci_adapters.zenoh_adapter",
    "gcs.app.config",
    "gcs.app.config_model",
    "gcs.flight.safety",
    "gcs.flight.streamer",
    "gcs.link.mavlink_link",
    "gcs.link.urls",
    "gcs.vehicle.session",
    "sitl_mock.endpoint",
    "sitl_mock.transports",
)
with atheris.instrument_imports(include=["gcs", "bci_adapters", "sitl_mock", "controllers"]):
    for module in UNDER_TEST:  # imported (and so instrumented) here, before the targets import them lazily
        importlib.import_module(module)


def main() -> None:
    logging.basicConfig(handlers=[logging.NullHandler()])  # the targets read the loggers they care about
    target = targets.TARGETS[sys.argv[1]]

    def one(data: bytes) -> None:
        targets.run_target(target, data)

    atheris.Setup([sys.argv[0], *sys.argv[2:]], one)
    atheris.Fuzz()


if __name__ == "__main__":
    main()
