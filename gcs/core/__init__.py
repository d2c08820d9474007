"""The foundation every other package stands on: value types, errors, clocks, topics, the loopback pipe.

Owns: frozen value types with units and frames in their names (`types`), the error hierarchy (`errors`),
time chosen by choosing the event loop (`clock`), `Topic[T]` fan-out (`topic`), the in-memory datagram pipe
(`loopback`), angle/quaternion helpers (`angles`) and the parsed-connection-URL record (`endpoint`).
Must not: import anything from brainpilot outside `gcs.core`, do I/O beyond the loopback pipe, or depend
on more than the standard library and numpy.
"""
