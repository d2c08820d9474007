"""The fuzz targets: one function per input brainpilot reads, each taking `bytes` and asserting its invariant.

Every target interprets its bytes the same way whichever engine drives it (atheris, hypothesis, a seed replay):
structured targets read a recipe from them with `Draw` (which message, which hostile value in which field), so a
crash found by one engine replays in the others from the same bytes (`tests/data/fuzz/<target>/`).

Invariants (each target's docstring has the details): no exception but the documented ones (`UserError` with a
one-line message, `RecordError`/`ValueError` where the API says so), bounded work (inputs are bounded by the
engines; nothing here loops on input), and on the MAVLink intake no non-finite or out-of-envelope setpoint ever
leaves the GCS towards the vehicle.
"""

from __future__ import annotations

import asyncio
import functools
import logging
import math
import struct
from collections.abc import Callable, Iterator, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from pymavlink.dialects.v20 import ardupilotmega as M

from gcs.core.errors import UserError

DATA = Path(__file__).resolve().parents[1] / "data"
REGRESSIONS = DATA / "fuzz"

# ---- reading a recipe from bytes ------------------------------------------------------------------------------

HOSTILE_FLOATS = (
    math.nan,
    math.inf,
    -math.inf,
    1e30,
    -1e30,
    3.4e38,
    -3.4e38,
    0.0,
    -0.0,
    1e-45,
    1.0,
    -1.0,
    21196.0,
    65535.0,
)
_INT_RANGES = {
    "uint8_t": (0, 2**8 - 1),
    "int8_t": (-(2**7), 2**7 - 1),
    "uint16_t": (0, 2**16 - 1),
    "int16_t": (-(2**15), 2**15 - 1),
    "uint32_t": (0, 2**32 - 1),
    "int32_t": (-(2**31), 2**31 - 1),
    "uint64_t": (0, 2**64 - 1),
    "int64_t": (-(2**63), 2**63 - 1),
    "uint8_t_mavlink_version": (0, 2**8 - 1),
}


class Draw:
    """Consumes bytes as a recipe; reading past the end gives zeros (so every input is a valid recipe)."""

    def __init__(self, data: bytes) -> None:
        self.data = data
        self.i = 0

    def u8(self) -> int:
        if self.i >= len(self.data):
            return 0
        self.i += 1
        return self.data[self.i - 1]

    def take(self, n: int) -> bytes:
        out = self.data[self.i : self.i + n]
        self.i += len(out)
        return out + bytes(n - len(out))

    def below(self, n: int) -> int:
        return (self.u8() | self.u8() << 8) % n if n > 1 else 0

    def choice(self, seq: Sequence[Any]) -> Any:
        return seq[self.below(len(seq))]

    def flag(self, one_in: int = 2) -> bool:
        return self.u8() % one_in == 0

    def rest(self) -> bytes:
        out = self.data[self.i :]
        self.i = len(self.data)
        return out

    def hostile_float(self) -> float:
        k = self.u8()
        if k < 128:
            return HOSTILE_FLOATS[k % len(HOSTILE_FLOATS)]
        if k < 192:  # any float32 bit pattern (NaNs with payloads, denormals)
            return float(struct.unpack("<f", self.take(4))[0])
        return (self.u8() - 128) * 0.5 + (self.u8() - 128) / 256.0  # small, plausible values

    def hostile_int(self, ctype: str) -> int:
        lo, hi = _INT_RANGES.get(ctype, (0, 255))
        k = self.u8() % 8
        if k == 0:
            return lo
        if k == 1:
            return hi
        if k == 2:
            return 0
        if k == 3:
            return min(max(1, lo), hi)
        width = (hi - lo).bit_length()
        return lo + int.from_bytes(self.take((width + 7) // 8), "little") % (hi - lo + 1)


def hostile_message(d: Draw, cls: Any, fixed: dict[str, Any] | None = None) -> Any:
    """An instance of pymavlink message class `cls` with every field drawn hostile (or taken from `fixed`)."""
    fixed = fixed or {}
    values = []
    for name, ctype, length in zip(cls.fieldnames, cls.fieldtypes, _lengths(cls)):
        if name in fixed and not (d.flag(8)):
            values.append(fixed[name])
            continue
        if ctype == "char":
            n = d.below(length + 1) if length else 1
            values.append(d.take(n))
        elif ctype in ("float", "double"):
            values.append([d.hostile_float() for _ in range(length)] if length else d.hostile_float())
        else:
            values.append([d.hostile_int(ctype) for _ in range(length)] if length else d.hostile_int(ctype))
    return cls(*values)


def _lengths(cls: Any) -> list[int]:
    """Array length per field in `fieldnames` order (0 = scalar)."""
    by_wire = dict(zip(cls.ordered_fieldnames, cls.array_lengths))
    return [by_wire[n] for n in cls.fieldnames]


def pack(msg: Any, sysid: int, compid: int, seq: int) -> bytes:
    """A frame with a valid CRC for `msg` from (sysid, compid)."""
    mav = M.MAVLink(None, srcSystem=sysid, srcComponent=compid)
    mav.seq = seq % 256
    return bytes(msg.pack(mav))


def mutate(d: Draw, frame: bytes) -> bytes:
    """Mostly the frame as is; sometimes truncated, a byte flipped, or split off a prefix of junk."""
    k = d.u8() % 16
    if k == 0 and frame:
        return frame[: d.below(len(frame))]
    if k == 1 and frame:
        b = bytearray(frame)
        b[d.below(len(b))] ^= d.u8() | 1
        return bytes(b)
    if k == 2:
        return d.take(d.below(8)) + frame
    return frame


ALL_MESSAGES = tuple(sorted(M.mavlink_map.values(), key=lambda c: c.id))


def _classes(*names: str) -> tuple[Any, ...]:
    return tuple(getattr(M, f"MAVLink_{n.lower()}_message") for n in names)


class _Errors(logging.Handler):
    """Collects records at `level`+ from one logger: a handler that failed and was caught (and logged) is a crash
    the fuzzer must see, not a line in a log."""

    def __init__(self, logger: str, level: int, needle: str = "") -> None:
        super().__init__(level)
        self.needle = needle
        self.records: list[str] = []
        logging.getLogger(logger).addHandler(self)

    def emit(self, record: logging.LogRecord) -> None:
        text = record.getMessage()
        if self.needle in text:
            exc = f" {record.exc_info[1]!r}" if record.exc_info else ""
            self.records.append(text + exc)

    def check(self) -> None:
        if self.records:
            found, self.records = self.records, []
            raise AssertionError(f"a handler failed: {found[0]}")


def _finite(*values: float) -> bool:
    return all(math.isfinite(v) for v in values)


# ---- the GCS's MAVLink intake ---------------------------------------------------------------------------------

VEHICLE_SYSID, VEHICLE_COMPID = 1, 1
GCS_MESSAGES = _classes(
    "HEARTBEAT",
    "LOCAL_POSITION_NED",
    "ATTITUDE",
    "SYS_STATUS",
    "GPS_RAW_INT",
    "HOME_POSITION",
    "EXTENDED_SYS_STATE",
    "EKF_STATUS_REPORT",
    "ESTIMATOR_STATUS",
    "STATUSTEXT",
    "COMMAND_ACK",
    "PARAM_VALUE",
    "MESSAGE_INTERVAL",
    "AUTOPILOT_VERSION",
    "GLOBAL_POSITION_INT",
    "POSITION_TARGET_LOCAL_NED",
    "TIMESYNC",
)


class _SinkTransport:
    """A transport that keeps what the GCS sends (the fuzz target reads it back)."""

    description = "fuzz"
    connected = True

    def __init__(self) -> None:
        self.sent: list[bytes] = []

    async def open(self) -> None:
        return None

    def send(self, data: bytes) -> None:
        self.sent.append(bytes(data))

    def set_receiver(self, callback: Any) -> None:
        return None

    def close(self) -> None:
        return None


class GcsRig:
    """Our link + session + envelope + streamer on a virtual-time loop, fed frames directly (no transport)."""

    def __init__(self, autopilot: int = M.MAV_AUTOPILOT_PX4) -> None:
        from gcs.core.clock import VirtualTimeLoop

        self.loop = VirtualTimeLoop()
        self.errors = _Errors("gcs.link.mavlink_link", logging.ERROR)
        self.autopilot = autopilot
        self.loop.run_until_complete(self._setup())
        self.reader = M.MAVLink(None)
        self.reader.robust_parsing = True
        self.seq = 0

    async def _setup(self) -> None:
        from gcs.flight.safety import SafetyEnvelope
        from gcs.flight.streamer import SetpointStreamer
        from gcs.link.mavlink_link import MavlinkLink
        from gcs.vehicle.session import VehicleSession

        self.transport = _SinkTransport()
        self.link = MavlinkLink(self.transport)
        self.link._loop = asyncio.get_running_loop()
        self.session = VehicleSession(self.link)
        self.envelope = SafetyEnvelope()
        self.streamer = SetpointStreamer(self.session, self.envelope)
        hb = M.MAVLink_heartbeat_message(M.MAV_TYPE_QUADROTOR, self.autopilot, 0, 0, M.MAV_STATE_STANDBY, 3)
        self.link._on_bytes(pack(hb, VEHICLE_SYSID, VEHICLE_COMPID, 0))
        self.streamer.enable()

    def close(self) -> None:
        self.session.close()
        logging.getLogger("gcs.link.mavlink_link").removeHandler(self.errors)
        self.loop.close()

    def case(self, data: bytes) -> None:
        self.loop.run_until_complete(self._case(Draw(data)))

    async def _case(self, d: Draw) -> None:
        from gcs.core.types import Setpoint, SetpointFrame

        loop = asyncio.get_running_loop()
        for _ in range(1 + d.below(4)):
            kind = d.u8() % 8
            if kind == 0:  # raw bytes straight into the parser
                self.link._on_bytes(d.take(d.below(300)))
                continue
            cls = d.choice(ALL_MESSAGES) if kind == 1 else d.choice(GCS_MESSAGES)
            msg = hostile_message(d, cls)
            if d.flag(8):
                sysid, compid = d.hostile_int("uint8_t"), d.hostile_int("uint8_t")
            else:
                sysid, compid = VEHICLE_SYSID, VEHICLE_COMPID
            self.seq += 1 + (d.u8() if d.flag(16) else 0)
            frame = pack(msg, sysid, compid, self.seq)
            frame = mutate(d, frame)
            if d.flag(8) and len(frame) > 1:  # split as a stream transport would
                cut = 1 + d.below(len(frame) - 1)
                self.link._on_bytes(frame[:cut])
                self.link._on_bytes(frame[cut:])
            else:
                self.link._on_bytes(frame)
        self.errors.check()
        await asyncio.sleep(d.u8() / 1000.0)
        state = self.session.state
        check_vehicle_state(state)
        # a setpoint the controller might compute from this state (positions/velocities around it, hostile too)
        now = loop.time()
        pos = tuple(p + d.hostile_float() for p in state.pos_ned_m) if d.flag() else None
        vel = tuple(d.hostile_float() for _ in range(3)) if d.flag() or pos is None else None
        frame = SetpointFrame.BODY_NED if (pos is None and d.flag(4)) else SetpointFrame.LOCAL_NED
        yaw = d.hostile_float() if d.flag() else None
        rate = d.hostile_float() if yaw is None and d.flag() else None
        if d.flag(4):
            self.streamer.submit(
                Setpoint(t_s=now, pos_ned_m=pos, vel_ned_m_s=vel, yaw_rad=yaw, yaw_rate_rad_s=rate, frame=frame)
            )  # type: ignore[arg-type]
        self.transport.sent.clear()
        if self.session.link_ok:
            self.streamer._tick(now)
        self.check_sent()

    def check_sent(self) -> None:
        """Every SET_POSITION_TARGET_LOCAL_NED that left is finite, inside the fence and within the speed limits."""
        cfg = self.envelope.config
        origin = self.session.origin_ned_m
        for frame in self.transport.sent:
            for msg in self.reader.parse_buffer(frame) or []:
                if msg.get_type() != "SET_POSITION_TARGET_LOCAL_NED":
                    continue
                fields = (msg.x, msg.y, msg.z, msg.vx, msg.vy, msg.vz, msg.afx, msg.afy, msg.afz, msg.yaw, msg.yaw_rate)
                assert _finite(*fields), f"non-finite setpoint left the GCS: {msg}"
                if not msg.type_mask & 1:
                    n, e, down = msg.x - origin[0], msg.y - origin[1], msg.z - origin[2]
                    assert math.hypot(n, e) <= cfg.fence_radius_m + 1e-6, f"setpoint outside the fence: {msg}"
                    assert cfg.min_alt_m - 1e-6 <= -down <= cfg.max_alt_m + 1e-6, f"setpoint altitude: {msg}"
                if not msg.type_mask & 8:
                    assert math.hypot(msg.vx, msg.vy) <= cfg.max_speed_xy_m_s + 1e-6, f"setpoint speed: {msg}"
                    assert -cfg.max_speed_up_m_s - 1e-6 <= msg.vz <= cfg.max_speed_down_m_s + 1e-6, f"vz: {msg}"


def check_vehicle_state(state: Any) -> None:
    """What the session decoded is finite (a hostile sample is rejected, never published)."""
    assert _finite(*state.pos_ned_m, *state.vel_ned_m_s), f"non-finite position/velocity in {state}"
    assert _finite(state.roll_rad, state.pitch_rad, state.yaw_rad, state.yaw_rate_rad_s), f"attitude in {state}"
    if state.home_lat_lon_alt is not None:
        assert _finite(*state.home_lat_lon_alt), f"home in {state}"


_gcs_rigs: dict[int, GcsRig] = {}


def gcs_mavlink(data: bytes) -> None:
    """The GCS's MAVLink intake: random bytes and hostile valid-CRC frames (NaN/inf/1e30 fields, wrong ids,
    unknown modes) into `MavlinkLink._on_bytes` → `VehicleSession`; no handler fails, the state stays finite, and
    every setpoint the streamer sends afterwards is finite and inside the envelope. PX4 or ArduPilot by the first
    byte; the rig persists between cases (state builds up), `reset()` starts afresh."""
    autopilot = M.MAV_AUTOPILOT_PX4 if not data or data[0] % 2 == 0 else M.MAV_AUTOPILOT_ARDUPILOTMEGA
    rig = _gcs_rigs.get(autopilot)
    if rig is None:
        rig = _gcs_rigs[autopilot] = GcsRig(autopilot)
    rig.case(data[1:])


# ---- the safety envelope on hostile states and setpoints -----------------------------------------------------


def envelope(data: bytes) -> None:
    """`SafetyEnvelope.apply` / `hold_setpoint` on a hostile `VehicleState` and `Setpoint` (NaN/inf/1e30 anywhere,
    either fence, e-stop, landing): the result is always sendable (`codec.setpoint_fields` accepts the hold) and
    what it commands is inside the fence, the altitude band and the speed limits."""
    from gcs.core.types import Setpoint, SetpointFrame, VehicleState
    from gcs.flight.safety import SafetyConfig, SafetyEnvelope
    from gcs.link import codec

    d = Draw(data)
    cfg = SafetyConfig(fence=d.choice(("cylinder", "box", "none")))
    env = SafetyEnvelope(cfg)
    env.landing = d.flag(4)
    if d.flag(8):
        env.estop = d.choice(("hold", "land"))
    hf = d.hostile_float
    state = VehicleState(t_s=0.0, pos_ned_m=(hf(), hf(), hf()), vel_ned_m_s=(hf(), hf(), hf()), yaw_rad=hf())
    vec = lambda: (hf(), hf(), hf()) if d.flag() else None  # noqa: E731
    sp = Setpoint(
        t_s=0.0,
        pos_ned_m=vec(),
        vel_ned_m_s=vec(),
        acc_ned_m_s2=vec(),
        yaw_rad=hf() if d.flag() else None,
        yaw_rate_rad_s=hf() if d.flag() else None,
        frame=SetpointFrame.BODY_NED if d.flag(4) else SetpointFrame.LOCAL_NED,
    )
    ap = d.choice((codec.Autopilot.PX4, codec.Autopilot.ARDUPILOT))
    for out in (env.apply(sp, state), env.hold_setpoint(0.0, state)):
        try:
            codec.setpoint_fields(out, ap, 0, 1, 1)
        except codec.SetpointError:
            if out.pos_ned_m is None and out.vel_ned_m_s is None and out.acc_ned_m_s2 is None:
                continue  # nothing commanded (an empty setpoint in): the streamer sends its hold instead
            raise
        _check_in_envelope(out, cfg, env.landing)
    codec.setpoint_fields(env.hold_setpoint(0.0, state), ap, 0, 1, 1)  # the streamer's fallback always sends


def _check_in_envelope(sp: Any, cfg: Any, landing: bool) -> None:
    if sp.pos_ned_m is not None:
        n, e, down = sp.pos_ned_m
        if cfg.fence == "cylinder":
            assert math.hypot(n, e) <= cfg.fence_radius_m + 1e-6, sp
        elif cfg.fence == "box":
            assert cfg.fence_north_m[0] <= n <= cfg.fence_north_m[1] and cfg.fence_east_m[0] <= e <= cfg.fence_east_m[1]
        assert -down <= cfg.max_alt_m + 1e-6 and (landing or -down >= cfg.min_alt_m - 1e-6), sp
    if sp.vel_ned_m_s is not None:
        vn, ve, vd = sp.vel_ned_m_s
        assert math.hypot(vn, ve) <= cfg.max_speed_xy_m_s + 1e-6, sp
        assert -cfg.max_speed_up_m_s - 1e-6 <= vd <= cfg.max_speed_down_m_s + 1e-6, sp


def bounded_float(d: Draw, bound: float) -> float:
    """A hostile float that the GCS's telemetry would let through (finite, |x| <= bound)."""
    x = d.hostile_float()
    return min(max(x, -bound), bound) if math.isfinite(x) else 0.0


@functools.cache
def _law(mode: str) -> Any:
    from controllers.shared import ControlLaw

    return ControlLaw(mode)


def control_law(data: bytes) -> None:
    """`controllers.shared.ControlLaw.step` in every control mode on what telemetry can let through (finite
    positions up to 1e6 m, velocities up to 1e3 m/s, any heading within 4 pi; `gcs.vehicle.telemetry` drops the
    rest), hostile references, BCI commands and dt, for a few steps: every output is finite, the law's state
    stays finite, and the safety envelope turns it into a sendable setpoint inside its limits."""
    from controllers.shared import MODES
    from controllers.trajectory import Reference
    from gcs.core.types import BciCommand, Intent, Setpoint, VehicleState
    from gcs.flight.safety import SafetyEnvelope
    from gcs.link import codec
    from gcs.vehicle.telemetry import MAX_ANGLE_RAD, MAX_LOCAL_POSITION_M, MAX_SPEED_M_S

    d = Draw(data)
    law = _law(d.choice(MODES))  # `step` is pure: one law per mode serves every case
    env = SafetyEnvelope()
    st = law.initial_state(bounded_float(d, MAX_ANGLE_RAD))
    for step in range(1 + d.below(3)):
        pos = tuple(bounded_float(d, MAX_LOCAL_POSITION_M) for _ in range(3))
        vel = tuple(bounded_float(d, MAX_SPEED_M_S) for _ in range(3))
        yaw = bounded_float(d, MAX_ANGLE_RAD)
        ref = Reference(
            t_s=st.t_s,
            pos_ned_m=tuple(bounded_float(d, 1e4) for _ in range(3)),  # type: ignore[arg-type]
            vel_ned_m_s=tuple(bounded_float(d, 20.0) for _ in range(3)),  # type: ignore[arg-type]
            acc_ned_m_s2=(0.0, 0.0, 0.0),
            yaw_rad=bounded_float(d, MAX_ANGLE_RAD),
            s_m=abs(bounded_float(d, 1e4)),
            lap=0,
            done=d.flag(8),
        )
        bci = None
        if d.flag():
            conf = d.u8() / 255.0
            bci = BciCommand(t_s=st.t_s, intent=d.choice(tuple(Intent)), confidence=conf, source="fuzz")
        dt = d.choice((1e-3, 0.02, 0.05, 0.5, 5.0))
        st, out = law.step(st, ref, pos, vel, yaw, bci, dt, fence_margin_m=d.choice((None, 0.0, -5.0, 100.0)))  # type: ignore[arg-type]
        for name in ("pos_ned_m", "vel_ned_m_s", "acc_ned_m_s2"):
            vec = getattr(out, name)
            assert vec is None or _finite(*vec), f"step {step}: {name} = {vec}"
        for name in ("yaw_rad", "yaw_rate_rad_s"):
            val = getattr(out, name)
            assert val is None or _finite(val), f"step {step}: {name} = {val}"
        assert _finite(*st.applied_vel_ned_m_s, st.t_s), st
        state = VehicleState(t_s=st.t_s, pos_ned_m=pos, vel_ned_m_s=vel, yaw_rad=yaw)  # type: ignore[arg-type]
        sp = Setpoint(
            t_s=st.t_s,
            pos_ned_m=out.pos_ned_m,
            vel_ned_m_s=out.vel_ned_m_s,
            acc_ned_m_s2=out.acc_ned_m_s2,
            yaw_rad=out.yaw_rad,
            yaw_rate_rad_s=out.yaw_rate_rad_s,
        )
        safe = env.apply(sp, state)
        if safe.pos_ned_m is None and safe.vel_ned_m_s is None and safe.acc_ned_m_s2 is None:
            safe = env.hold_setpoint(st.t_s, state)
        codec.setpoint_fields(safe, codec.Autopilot.ARDUPILOT, 0, 1, 1)
        _check_in_envelope(safe, env.config, env.landing)


# ---- the mock's MAVLink intake --------------------------------------------------------------------------------

MOCK_MESSAGES = _classes(
    "COMMAND_LONG",
    "COMMAND_INT",
    "SET_MODE",
    "SET_POSITION_TARGET_LOCAL_NED",
    "SET_POSITION_TARGET_GLOBAL_INT",
    "PARAM_SET",
    "PARAM_REQUEST_READ",
    "PARAM_REQUEST_LIST",
    "MISSION_REQUEST_LIST",
    "MISSION_CLEAR_ALL",
    "MISSION_COUNT",
    "REQUEST_DATA_STREAM",
    "HEARTBEAT",
    "TIMESYNC",
    "PING",
)
MOCK_COMMANDS = (
    M.MAV_CMD_COMPONENT_ARM_DISARM,
    M.MAV_CMD_DO_SET_MODE,
    M.MAV_CMD_NAV_TAKEOFF,
    M.MAV_CMD_NAV_LAND,
    M.MAV_CMD_NAV_RETURN_TO_LAUNCH,
    M.MAV_CMD_REQUEST_MESSAGE,
    M.MAV_CMD_SET_MESSAGE_INTERVAL,
    M.MAV_CMD_DO_REPOSITION,
    M.MAV_CMD_DO_CHANGE_SPEED,
    M.MAV_CMD_CONDITION_YAW,
    M.MAV_CMD_DO_SET_HOME,
    M.MAV_CMD_PREFLIGHT_REBOOT_SHUTDOWN,
    M.MAV_CMD_REQUEST_AUTOPILOT_CAPABILITIES,
    M.MAV_CMD_DO_FLIGHTTERMINATION,
    M.MAV_CMD_GET_HOME_POSITION,
    M.MAV_CMD_NAV_LOITER_UNLIM,
    M.MAV_CMD_MISSION_START,
    M.MAV_CMD_DO_PAUSE_CONTINUE,
)


class MockRig:
    """The mock's sim, autopilot and endpoint stepped by hand (no loop): frames in, a few physics steps."""

    def __init__(self, personality: str) -> None:
        from sitl_mock.autopilot import MockAutopilot
        from sitl_mock.endpoint import MavlinkEndpoint
        from sitl_mock.params import ParamTable
        from sitl_mock.runner import DEFAULT_HOMES
        from sitl_mock.sim import Simulator
        from sitl_mock.transports import VehicleTransport

        class Sink(VehicleTransport):
            kind = "fuzz"
            datagram = True

            def _send_now(self, data: bytes) -> None:
                return None

        self.personality = personality
        self.errors = _Errors("sitl_mock.endpoint.core", logging.WARNING, "error handling")
        self.sim = Simulator(physics_hz=250, seed=0)
        self.params = ParamTable(personality)
        self.autopilot = MockAutopilot(personality, self.sim, self.params, DEFAULT_HOMES[personality], boot_s=0.0)
        self.endpoint = MavlinkEndpoint(personality, self.sim, self.autopilot, self.params)
        self.transport = Sink()
        self.link = self.endpoint.attach(self.transport)
        self.names = [spec.name for spec in self.params._specs]
        self.seq = 0
        self.steps = 0
        self.flying = False

    def _send(self, msg: Any) -> None:
        self.seq += 1
        self.transport._received(pack(msg, 245, 190, self.seq), None)

    def _run_for(self, seconds: float, stream: Any = None) -> None:
        for i in range(int(seconds * 250)):
            if i % 12 == 0:
                self._send(M.MAVLink_heartbeat_message(M.MAV_TYPE_GCS, M.MAV_AUTOPILOT_INVALID, 0, 0, 4, 3))
                if stream is not None:
                    self._send(stream)
            self.autopilot.tick(self.sim.t_s)
            self.sim.step(1)
            self.endpoint.service(self.sim.t_s)

    def take_off(self) -> None:
        """Arm and climb with valid commands, then hand over to the fuzzer with the vehicle in the mode that obeys
        setpoints (PX4 OFFBOARD, ArduCopter GUIDED): hostile setpoints then reach the controller."""
        cmd = lambda c, *p: M.MAVLink_command_long_message(1, 1, c, 0, *p, *([0.0] * (7 - len(p))))  # noqa: E731
        hold = M.MAVLink_set_position_target_local_ned_message(
            0, 1, 1, M.MAV_FRAME_LOCAL_NED, 0b1001_1111_1000, 0.0, 0.0, -10.0, 0, 0, 0, 0, 0, 0, 0.0, 0.0
        )
        self._run_for(1.0)
        if self.personality == "ardupilot":
            self._send(cmd(M.MAV_CMD_DO_SET_MODE, 1.0, 4.0))
        self._send(cmd(M.MAV_CMD_COMPONENT_ARM_DISARM, 1.0))
        self._run_for(0.2)
        self._send(cmd(M.MAV_CMD_NAV_TAKEOFF, 0, 0, 0, 0, 0, 0, 10.0 if self.personality == "ardupilot" else math.nan))
        self._run_for(12.0, stream=hold)
        if self.personality == "px4":
            self._send(cmd(M.MAV_CMD_DO_SET_MODE, 1.0, 6.0, 0.0))
            self._run_for(1.0, stream=hold)
        self.flying = self.autopilot.armed and -self.sim.state_tuple[2] > 2.0

    def close(self) -> None:
        logging.getLogger("sitl_mock.endpoint.core").removeHandler(self.errors)

    def case(self, data: bytes) -> None:
        d = Draw(data)
        for _ in range(1 + d.below(4)):
            kind = d.u8() % 8
            if kind == 0:
                self.transport._received(d.take(d.below(300)), None)
                continue
            cls = d.choice(MOCK_MESSAGES)
            fixed: dict[str, Any] = {"target_system": 1, "target_component": 1}
            if cls in (M.MAVLink_command_long_message, M.MAVLink_command_int_message):
                fixed["command"] = d.choice(MOCK_COMMANDS)
            if cls is M.MAVLink_param_set_message or cls is M.MAVLink_param_request_read_message:
                fixed["param_id"] = d.choice(self.names).encode()
                fixed["param_index"] = -1
            if cls is M.MAVLink_set_mode_message:
                fixed["base_mode"] = M.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED
            msg = hostile_message(d, cls, fixed)
            self.seq += 1
            frame = mutate(d, pack(msg, 245, 190, self.seq))
            self.transport._received(frame, None)
        self.errors.check()
        for _ in range(1 + d.below(8)):
            self.autopilot.tick(self.sim.t_s)
            self.sim.step(1)
            self.endpoint.service(self.sim.t_s)
            self.steps += 1
        self.errors.check()
        x = self.sim.state_tuple
        assert _finite(*x), f"mock state went non-finite: {x}"
        for name in self.names:
            assert _finite(self.params.get(name)), f"parameter {name} = {self.params.get(name)}"


_mock_rigs: dict[int, MockRig] = {}
MOCK_RESET_STEPS = 250 * 120  # a fresh vehicle every 2 simulated minutes (crashed or flown away: start over)


def mock_mavlink(data: bytes) -> None:
    """The mock's MAVLink intake (`MavlinkEndpoint.receive`): hostile COMMAND_LONG/INT, SET_POSITION_TARGET_*,
    SET_MODE, PARAM_SET, MISSION_*, stream requests, random bytes; no handler fails (the endpoint catches and logs
    a failing handler: that counts as a crash here), the vehicle's state and every parameter stay finite. The first
    byte picks PX4 or ArduPilot, on the ground or flying (taken off with valid commands, in OFFBOARD / GUIDED)."""
    key = (data[0] if data else 0) % 4
    personality, flying = ("px4", "ardupilot")[key % 2], key >= 2
    rig = _mock_rigs.get(key)
    if rig is None or rig.steps > MOCK_RESET_STEPS:
        if rig is not None:
            rig.close()
        rig = _mock_rigs[key] = MockRig(personality)
        if flying:
            rig.take_off()
            assert rig.flying, f"{personality}: the valid take-off did not work"
    rig.case(data[1:])


def reset() -> None:
    """Forget the persistent rigs (a regression replay starts from a fresh vehicle)."""
    for rig in _gcs_rigs.values():
        rig.close()
    for mrig in _mock_rigs.values():
        mrig.close()
    _gcs_rigs.clear()
    _mock_rigs.clear()


# ---- files, config, specs, payloads ---------------------------------------------------------------------------


def _one_line(exc: BaseException) -> None:
    text = str(exc)
    assert text and "\n" not in text and "\r" not in text, f"not one line: {text!r}"


def replay(data: bytes) -> None:
    """`bci_adapters.replay_format.loads` (both formats: the first byte picks a CSV or JSONL header, or none):
    a ReplayFile or a one-line UserError."""
    from bci_adapters.replay_format import CSV_HEADER, JSONL_HEADER, loads

    head = (data[:1] or b"\x00")[0] % 4
    body = data[1:]
    prefix = {0: "", 1: CSV_HEADER + "\n", 2: JSONL_HEADER + "\n", 3: ""}[head]
    try:
        loads(prefix.encode() + body, "fuzz.replay")
    except UserError as exc:
        _one_line(exc)


def config_toml(data: bytes) -> None:
    """`gcs.app.config.loads_config` on any bytes: a Config or a one-line UserError."""
    from gcs.app.config import loads_config

    try:
        loads_config(data, "fuzz.toml")
    except UserError as exc:
        _one_line(exc)


BCI_KINDS = ("lsl", "keyboard", "replay", "sim", "zenoh", "nosuch")


def bci_spec(data: bytes) -> None:
    """`--bci SPEC` for every adapter kind, as `registry.open_adapter` does it (`parse_spec`, the entry point's
    class, `from_spec`: validated, not opened; the class lookup is cached, entry-point discovery costs ms): an
    adapter or a one-line UserError. A replay spec names a file under tests/data/replay_bad."""
    from bci_adapters.base import AdapterContext
    from bci_adapters.registry import parse_spec

    d = Draw(data)
    kind = d.choice(BCI_KINDS)
    args = d.rest().decode("utf-8", "replace")
    if kind == "replay":
        # keep paths inside tests/data (a fuzzer must not read /dev/zero): the file part is a known name
        name = d.choice(_replay_files())
        args = f"{DATA / 'replay_bad' / name}{',' if args else ''}{args.replace('/', '_')}"
    try:
        name, rest = parse_spec(f"{kind}:{args}")
        _adapter_class(name).from_spec(rest, AdapterContext())
    except UserError as exc:
        _one_line(exc)


@functools.cache
def _replay_files() -> tuple[str, ...]:
    return tuple(sorted(p.name for p in (DATA / "replay_bad").iterdir()))


@functools.cache
def _adapter_class(name: str) -> Any:
    from bci_adapters.registry import adapter_class

    return adapter_class(name)


def connect_url(data: bytes) -> None:
    """`--connect URL` (`gcs.link.urls.vehicle_url` / `parse_url`) and the mock's `--mavlink URL`
    (`sitl_mock.transports.parse_vehicle_url`): an Endpoint or a one-line UserError."""
    from gcs.link.urls import parse_url, vehicle_url
    from sitl_mock.transports import parse_vehicle_url

    d = Draw(data)
    prefix = d.choice(("", "udpin:", "udpout:", "udp:", "tcp:", "tcpin:", "serial://", "udp://", "tcp://", "/dev/"))
    text = prefix + d.rest().decode("utf-8", "replace")
    for parse in (parse_url, vehicle_url, parse_vehicle_url):
        try:
            parse(text)
        except UserError as exc:
            _one_line(exc)


def zenoh_payload(data: bytes) -> None:
    """`bci_adapters.zenoh_adapter.decode_payload` on any bytes: a record or a RecordError (the adapter drops and
    counts it)."""
    from bci_adapters.replay_format import RecordError
    from bci_adapters.zenoh_adapter import decode_payload

    try:
        out = decode_payload(data)
    except RecordError:
        return
    entry = out["entry"]
    assert _finite(entry.t_s, entry.confidence) and 0.0 <= entry.confidence <= 1.0, entry


def lsl_sample(data: bytes) -> None:
    """`bci_adapters.lsl_decode.SampleDecoder` for strings, ints and float channels (markers, codes,
    probabilities) on hostile samples: a (label, confidence, probabilities) or ValueError (dropped, counted)."""
    import pylsl

    from bci_adapters.lsl_decode import SampleDecoder

    d = Draw(data)
    fmt = d.choice((pylsl.cf_string, pylsl.cf_int32, pylsl.cf_int64, pylsl.cf_float32, pylsl.cf_double64))
    channels = 1 + d.below(4)
    classes = ("forward", "left", "right", "hover")[:channels] if channels > 1 or d.flag(4) else None
    dec = SampleDecoder(fmt, channels, [], classes, None, 0.0)
    sample: list[Any] = []
    for _ in range(channels if not d.flag(8) else d.below(6)):
        if fmt == pylsl.cf_string:
            sample.append(d.take(d.below(200)).decode("utf-8", "replace"))
        elif fmt in (pylsl.cf_int32, pylsl.cf_int64):
            sample.append(d.hostile_int("int64_t"))
        else:
            sample.append(d.hostile_float())
    try:
        label, conf, probs = dec(sample)
    except ValueError:
        return
    assert isinstance(label, str) and _finite(conf), (label, conf)
    if probs is not None:
        assert all(_finite(p) for _, p in probs), probs


@dataclass(frozen=True)
class Target:
    name: str
    run: Callable[[bytes], None]
    max_len: int = 4096  # inputs longer than this are cut (bounded work)


TARGETS: dict[str, Target] = {
    t.name: t
    for t in (
        Target("gcs_mavlink", gcs_mavlink, 1024),
        Target("envelope", envelope, 256),
        Target("control_law", control_law, 512),
        Target("mock_mavlink", mock_mavlink, 1024),
        Target("replay", replay),
        Target("config_toml", config_toml),
        Target("bci_spec", bci_spec, 512),
        Target("connect_url", connect_url, 512),
        Target("zenoh_payload", zenoh_payload),
        Target("lsl_sample", lsl_sample, 1024),
    )
}


def run_target(target: Target, data: bytes) -> None:
    target.run(data[: target.max_len])


def regressions(name: str) -> Iterator[Path]:
    """The regression inputs saved for target `name` (one file each)."""
    folder = REGRESSIONS / name
    if folder.is_dir():
        yield from sorted(p for p in folder.iterdir() if p.is_file())


def seeds(name: str) -> list[bytes]:
    """Starting inputs: the target's regressions, plus the existing malformed-input corpora where they fit."""
    out = [p.read_bytes() for p in regressions(name)]
    if name in ("replay",):
        out += [b"\x03" + p.read_bytes() for p in sorted((DATA / "replay_bad").iterdir())]
    if name == "zenoh_payload":
        out += [b'{"t_s": 0.5, "label": "forward", "confidence": 0.9}', b'{"label": "left"}']
    if name == "config_toml":
        example = Path(__file__).resolve().parents[2] / "docs" / "brainpilot.example.toml"
        if example.is_file():
            out.append(example.read_bytes())
    return out
