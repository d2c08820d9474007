"""Pluggable BCI command sources (LSL, keyboard, replay, simulated operator, zenoh).

Owns: turning outside input into `gcs.core.types.BciCommand` values on the session clock (`base` is the
contract; `registry` finds adapters by spec and entry point), label → intent mapping (`labels`) and command
hygiene (`hygiene`).
Must not: command the vehicle, block the event loop (threads only at the edge, handing data in with
`call_soon_threadsafe`), or import anything from brainpilot but `gcs.core`.
"""
