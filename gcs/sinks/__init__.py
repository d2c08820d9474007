"""Observers of a flight: the Rerun view, the zenoh telemetry bridge, the terminal status.

Owns: turning the flight's topics into pictures, messages and lines, each behind a bounded drop-oldest
queue or a rate limit so a slow observer never slows the flight.
Must not: command the vehicle, change the flight, import `gcs.app`, or raise into the flight.
"""
