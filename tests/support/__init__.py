"""Test support: helpers shared by the test tiers (never a test module importing another test module).

- `mock`: the in-process mock flight as async context managers, on any loop (use a virtual-time one):
  - `mock_link(autopilot="px4", seed=0, **mock_kwargs)` -> `(gcs_end, vehicle)`: a running
    `sitl_mock.runner.MockVehicle` on one end of a `gcs.core.loopback.loopback_pair()`; the vehicle's end is
    `gcs_end.peer`.
  - `session_on_mock(autopilot="px4", seed=0, *, config=None, start_mock=True, link_kwargs=None,
    **mock_kwargs)` -> `SessionRig`: our `MavlinkLink` + `VehicleSession` (tasks running) on the GCS end,
    then the mock on the other (`rig.vehicle`; with `start_mock=False`: `async with rig.mock(**kw) as v`).
  - `session_on(transport, config=None, **link_kwargs)` -> `SessionRig`: our link + session on any transport
    (a `FakeVehicle`'s loopback end, a `udpin:` URL).
  - `SessionRig`: `.link .session .vehicle .gcs_end .vehicle_end`, `.spawn(coro)` (a task cancelled at exit),
    `.events()` (a list collecting `(kind, t_s, text)`), `.mock(**overrides)` (another mock on the same link).
- `peer`: `GcsPeer` (an independent pymavlink client for the mock), `wait_armable`, `arm`, `local_pos`,
  `VEL_ONLY`, `POS_ONLY`, `PX4_OFFBOARD`, `PX4_LOITER`.
- `fakes`: `FakeVehicle`, a scripted autopilot (the test decides every answer).
- `procs`: `spawned(args, **popen_kwargs)` (a `with` block that ends and reaps the process), `end(proc)`,
  `finish(proc, timeout)`, `Processes` (behind the `processes` fixture).
- `extras`: the optional dependencies behind `@pytest.mark.needs(...)`.
- `harness`: `run_debug(coro_fn, speedup)` (asyncio debug mode, fails on held loops and asyncio warnings).
- `ports`: `free_port(kind)`.

Fixtures (tests/conftest.py): `autopilot` (runs a test on "px4" and "ardupilot"), `processes`, `udp_port`,
`tcp_port`.
"""

AUTOPILOTS = ("px4", "ardupilot")
"""The mock's two personalities; the `autopilot` fixture runs a test on each."""
