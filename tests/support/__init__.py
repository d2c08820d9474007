"""Test support: helpers shared by the test tiers (never a test module importing another test module).

Replacing a hand-built setup:
- `a, b = loopback_pair()` + `async with MockVehicle(ap, [b], seed=s, **kw) as v:`
  -> `async with mock_link(ap, s, **kw) as (a, v):`
- `MavlinkLink(end)` + `VehicleSession(link, cfg)` + open, tasks, cancel, close
  -> `async with session_on(end, cfg) as rig:`
- both of those on one loopback pair -> `async with session_on_mock(ap, s, config=cfg, **kw) as rig:`
- a loopback pair + `MockVehicle` + `build_flight(FlightConfig(connect=a, **cfg_kw), control, bci=, tasks=)` +
  `await flight.run()` -> `result, flight, vehicle = await fly_on_mock(cfg_kw, ap, s, control=, bci=, tasks=,
  during=, params=, **kw)`
- `MavlinkLink(loopback_pair()[0])` that is never opened (a unit fed frames directly) -> `idle_link()`
- `@pytest.mark.parametrize("autopilot", ["px4", "ardupilot"])` -> a test argument named `autopilot`
- module-level `pytest.importorskip("pylsl")` -> `pytestmark = pytest.mark.needs("lsl")`
- `proc = subprocess.Popen(...)` + try/finally kill -> `with spawned([...], ...) as proc:`
- `from sitl_mock.runner import SimProcess` -> `from tests.support.procs import SimProcess`

Modules:
- `mock`: the in-process mock flight as async context managers, on any loop (use a virtual-time one):
  - `mock_link(autopilot="px4", seed=0, *, vehicle_end=None, **mock_kwargs)` -> `(gcs_end, vehicle)`: a running
    `sitl_mock.runner.MockVehicle` on one end of a `gcs.core.loopback.loopback_pair()`; the vehicle's end is
    `gcs_end.peer` (`vehicle_end=gcs_end.peer` of an earlier one: another autopilot on that link, a reboot).
  - `fly_on_mock(config_kwargs, autopilot="px4", seed=0, *, control=None, bci=None, tasks=(), during=None,
    params=None, **mock_kwargs)` -> `(result, flight, vehicle)`: one whole `gcs.flight.build.build_flight`
    flight against the mock; `params` are set on the mock first, `during(flight, vehicle)` runs as one more
    flight task (to act on the flight or the vehicle mid-flight).
  - `session_on_mock(autopilot="px4", seed=0, *, config=None, start_mock=True, link_kwargs=None,
    **mock_kwargs)` -> `SessionRig`: our `MavlinkLink` + `VehicleSession` (tasks running) on the GCS end,
    then the mock on the other (`rig.vehicle`; with `start_mock=False`: `async with rig.mock(**kw) as v`).
  - `session_on(transport, config=None, **link_kwargs)` -> `SessionRig`: our link + session on any transport
    (a `FakeVehicle`'s loopback end, a `udpin:` URL).
  - `SessionRig`: `.link .session .vehicle .gcs_end .vehicle_end`, `.spawn(coro)` (a task cancelled at exit),
    `.events()` (a list collecting `(kind, t_s, text)`), `.mock(**overrides)` (another mock on the same link).
- `peer`: `GcsPeer` (an independent pymavlink client for the mock), `wait_armable`, `arm`, `local_pos`,
  `VEL_ONLY`, `POS_ONLY`, `PX4_OFFBOARD`, `PX4_LOITER`.
- `fakes`: `FakeVehicle`, a scripted autopilot (the test decides every answer); `fake_link(**fake_kwargs)` ->
  `(gcs_end, fake)`, one running on a loopback pair (`async with fake_link() as (end, fake), session_on(end)`);
  `idle_link(**link_kwargs)`: our `MavlinkLink` on an end nobody answers, never opened.
- `procs`: `SimProcess` (drop-in for `sitl_mock.runner.SimProcess` that also closes the child's stdout pipe:
  import it from here), `spawned(args, **popen_kwargs)` (a `with` block that ends and reaps the process),
  `end(proc, kill=False)`, `finish(proc, timeout, input)` (communicate; killed if it overruns),
  `Processes` (behind the `processes` fixture), `load_scaled(timeout_s)` (a wall-clock hang guard for a child
  process, stretched by the machine's load per CPU, 1x-8x: use it for every subprocess or pytest timeout).
- `extras`: the optional dependencies behind `@pytest.mark.needs(...)`.
- `harness`: `run_debug(coro_fn, speedup)` (asyncio debug mode, fails on held loops and asyncio warnings; a
  callback holds the loop when it computes or sleeps 50 ms, not when the machine deschedules it: its docstring).
- `ports`: `free_port(kind)`.

Fixtures (tests/conftest.py): `autopilot` (runs a test on "px4" and "ardupilot"), `processes`, `udp_port`,
`tcp_port`.
"""

AUTOPILOTS = ("px4", "ardupilot")
"""The mock's two personalities; the `autopilot` fixture runs a test on each."""
