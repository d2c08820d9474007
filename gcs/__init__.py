"""brainpilot ground station: MAVLink link, vehicle session, setpoint streaming, safety, flight wiring.

Only this package wires components together; `controllers/` stays pure and `bci_adapters/` only produces
commands.
"""
