"""Pluggable BCI command sources (LSL, keyboard, replay, simulated operator, zenoh).

Adapters only turn outside input into `gcs.core.types.BciCommand` values on the session clock; they never
command the vehicle.
"""
