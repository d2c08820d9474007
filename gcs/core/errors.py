"""Errors that reach the user as one line and an exit code (docs/architecture.md: 2 = usage/input)."""


class UserError(Exception):
    """A user mistake (bad flag, malformed file or config): printed as one line, exit code 2."""

    exit_code = 2


class FlightError(Exception):
    """A flight that could not complete (no heartbeat, arming denied, link lost): exit code 1."""

    exit_code = 1
