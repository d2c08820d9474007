"""What the shared CONTRACTS promise, for tests that check it from several sides."""

from __future__ import annotations

# the flight summary's fields (CONTRACTS.md "brainpilot fly": summary JSON, at least these)
SUMMARY_FIELDS = (
    "completed",
    "exit_reason",
    "control",
    "track",
    "laps",
    "duration_s",
    "rms_cross_track_m",
    "max_cross_track_m",
    "rms_altitude_error_m",
    "setpoints_sent",
    "commands_retried",
    "fence_clamps",
    "link_losses",
    "bci_commands_received",
    "bci_authority_fraction",
    "switches",
)
# plus, per record of `brainpilot experiment runway`'s summary.json
EXPERIMENT_FIELDS = (*SUMMARY_FIELDS, "accuracy", "trial", "itr_bits_per_min")
