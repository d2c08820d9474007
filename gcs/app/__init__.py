"""The applications: `brainpilot` commands, configuration, logging setup and reports.

Owns: flags and the config file (`config`), `fly`, `preflight`, `param`, `kill`, `experiment`, `demo`, the
console entry point (`cli`), logging setup (`logsetup`) and experiment reports (`report`).
Must not: contain flight or control logic (that lives in `gcs.flight` and `controllers`).
"""
