"""brainpilot ground station, in layers: `core` → `link` → `vehicle` → `flight` → `sinks` → `app`.

Each layer imports only the layers below it (checked by import-linter, `make test`); `controllers/`,
`bci_adapters/` and `sitl_mock/` import only `gcs.core`. See docs/architecture.md.
"""
