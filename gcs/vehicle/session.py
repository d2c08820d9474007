"""One vehicle over one MAVLink link: typed state, telemetry requests, commands with ACKs, link-loss watch.

Owns: detecting the autopilot (PX4 / ArduPilot) from its HEARTBEAT, asking for telemetry (SET_MESSAGE_INTERVAL,
plus REQUEST_DATA_STREAM for ArduPilot, re-sent until the messages flow and again after an outage), decoding it
into `gcs.core.types.VehicleState` published on a `Topic` (drop-oldest fan-out, so slow readers never stall the link),
the command protocol (COMMAND_ACK matching, retries with the confirmation counter, IN_PROGRESS, timeouts,
`CommandError` with MAV_RESULT and the autopilot's STATUSTEXT reason), the mode/arm/takeoff/land verbs with their
per-autopilot quirks (mavlink-notes §2-§4), readiness and link-loss detection.
The vehicle is one component (compid 1 unless configured): other components sharing its sysid (Remote ID,
gimbal, companion) are ignored. Wanted streams are watched for rate (re-asked when another GCS lowers them);
samples older than the newest are dropped, and time_boot_ms stepping back > 5 s is a reboot (state cleared,
everything re-requested, a "rebooted" event).
Must not: stream setpoints (that is `gcs.flight.streamer`), decide flight policy (`gcs.flight.flight`), block, or read any clock
but the loop's.
"""
from __future__ import annotations

import asyncio
import contextlib
import dataclasses
import logging
import math
from collections import deque
from collections.abc import Callable
from dataclasses import dataclass, field
from typing import Any

from pymavlink.dialects.v20 import ardupilotmega as mavlink

from gcs.core.errors import FlightError
from gcs.link import codec
from gcs.link.codec import Autopilot
from gcs.link.mavlink_link import MavlinkLink
from gcs.core.topic import Topic
from gcs.core.types import Setpoint, SetpointFrame, VehicleState

log = logging.getLogger(__name__)

RESULT_NAMES = {0: "ACCEPTED", 1: "TEMPORARILY_REJECTED", 2: "DENIED", 3: "UNSUPPORTED", 4: "FAILED",
                5: "IN_PROGRESS", 6: "CANCELLED", 7: "COMMAND_LONG_ONLY", 8: "COMMAND_INT_ONLY",
                9: "UNSUPPORTED_MAV_FRAME"}
SEVERITY_WARNING = 4
LANDED_ON_GROUND, LANDED_IN_AIR, LANDED_TAKEOFF, LANDED_LANDING = 1, 2, 3, 4
REBOOT_BACKSTEP_MS = 5000      # time_boot_ms stepping back further than this means the autopilot restarted
ESTIMATOR_MAX_AGE_S = 3.0      # wait_ready trusts an EKF_STATUS_REPORT (ArduPilot) at most this old


class CommandError(FlightError):
    """A command the autopilot refused or never acknowledged. `result` is the MAV_RESULT (None: no ACK)."""

    def __init__(self, what: str, result: int | None, reason: str = "", detail: str = "") -> None:
        self.what = what
        self.result = result
        self.reason = reason
        self.detail = detail
        res = "no COMMAND_ACK" if result is None else RESULT_NAMES.get(result, str(result))
        text = f"{what} {detail or 'failed'} ({res})"      # detail reads as a predicate: "denied", "failed: ..."
        if reason:
            text += f": {reason}"
        super().__init__(text)


class LinkLostError(FlightError):
    """Commanding while the link is down."""


@dataclass(frozen=True, slots=True)
class SessionEvent:
    """Something the flight (or a UI) should hear about at once."""

    t_s: float
    kind: str              # link_lost | link_regained | mode | armed | statustext | autopilot | rebooted
    text: str
    data: dict = field(default_factory=dict)


@dataclass(frozen=True, slots=True)
class SessionConfig:
    link_timeout_s: float = 1.5          # silence before the link counts as lost
    ack_timeout_s: float = 0.5           # per try (MAVSDK's 0.5 s)
    retries: int = 8                     # extra tries after the first (MAVSDK 3; more to survive lossy radios)
    in_progress_timeout_s: float = 5.0   # wait after an IN_PROGRESS ack
    mode_confirm_s: float = 3.0          # a mode change must show in HEARTBEAT within this
    mode_attempts: int = 4
    telemetry_hz: float = 20.0           # LOCAL_POSITION_NED / ATTITUDE
    status_hz: float = 2.0               # SYS_STATUS, GPS, EXTENDED_SYS_STATE, estimator status
    stream_request_period_s: float = 2.0  # re-ask for missing telemetry this often
    # a wanted stream arriving below rate_floor x its rate over rate_window_s (allowing for measured loss) is
    # asked for again: another GCS on the vehicle (MAVProxy re-sends REQUEST_DATA_STREAM ALL 4 Hz every 15 s,
    # which resets ArduPilot's SET_MESSAGE_INTERVAL) silently lowers it. Re-requests back off 2x per failed
    # try up to rate_backoff_max_s (a radio that cannot carry the rate must not be nagged every window).
    rate_window_s: float = 2.0
    rate_floor: float = 0.7
    rate_backoff_max_s: float = 16.0
    # the vehicle is this component of the first system whose HEARTBEAT says autopilot (QGC and MAVSDK use
    # compid 1 too): a Remote ID module, gimbal or companion shares the autopilot's sysid and may even beat
    # with MAV_AUTOPILOT_ARDUPILOTMEGA; their traffic neither keeps the link alive nor feeds the state
    target_component: int = mavlink.MAV_COMP_ID_AUTOPILOT1
    # high-rate messages the GCS never reads; switched off on our link only (intervals are per link on PX4 and
    # ArduPilot), which saves most of the downlink on a telemetry radio. Empty = leave the vehicle's defaults.
    unused_streams: tuple[int, ...] = (mavlink.MAVLINK_MSG_ID_ATTITUDE_QUATERNION,
                                       mavlink.MAVLINK_MSG_ID_GLOBAL_POSITION_INT,
                                       mavlink.MAVLINK_MSG_ID_POSITION_TARGET_LOCAL_NED,
                                       mavlink.MAVLINK_MSG_ID_VFR_HUD)

    def __post_init__(self) -> None:
        for name in ("link_timeout_s", "ack_timeout_s", "in_progress_timeout_s", "mode_confirm_s", "telemetry_hz",
                     "status_hz", "stream_request_period_s", "rate_window_s", "rate_floor", "rate_backoff_max_s"):
            if not getattr(self, name) > 0:
                raise ValueError(f"{name} must be > 0, got {getattr(self, name)!r}")
        if not 1 <= self.target_component <= 255:
            raise ValueError(f"target_component must be 1..255, got {self.target_component!r}")
        if self.retries < 0 or self.mode_attempts < 1:
            raise ValueError("retries must be >= 0 and mode_attempts >= 1")


class VehicleSession:
    """The vehicle as seen through `link`. Run `run()` as a long-lived task; then use the async verbs."""

    def __init__(self, link: MavlinkLink, config: SessionConfig | None = None) -> None:
        self.link = link
        self.config = config or SessionConfig()
        self.states: Topic[VehicleState] = Topic("vehicle_state")
        self.events: Topic[SessionEvent] = Topic("session_events")
        self.autopilot: Autopilot | None = None
        self.target_system = 0
        self.target_component = 0
        self.vehicle_type = 0
        self.system_status = 0
        self.base_mode = 0
        self.custom_mode = 0
        self.mode = "UNKNOWN"
        self.armed = False
        self.heartbeats = 0
        self.last_heartbeat_s: float | None = None
        self.last_rx_s: float | None = None
        self.link_ok = False                 # heard from the vehicle within link_timeout_s
        self.link_losses = 0
        self.other_component_msgs = 0        # from the vehicle's sysid but not its autopilot: ignored
        self.commands_sent = 0
        self.commands_retried = 0
        self.statustexts: deque[tuple[float, int, str]] = deque(maxlen=64)
        # extra telemetry not in VehicleState (tell the lead if it should move there)
        self.sensors_present = 0
        self.sensors_health = 0
        self.estimator_flags: int | None = None
        self.home_local_ned_m: tuple[float, float, float] | None = None
        # The flight frame: VehicleState.pos_ned_m is the vehicle's LOCAL_POSITION_NED minus this origin, and
        # outgoing position setpoints get it added back (gcs.flight.streamer). The autopilot's local origin is the EKF
        # origin, not home: ArduPilot fixes it at the first GPS fix and never moves it, PX4's z drifts with the
        # baro; a vehicle carried after power-on sits metres away from it. `set_origin` (the Flight calls it on
        # the ground just before arming, where both autopilots set home) makes tracks, fence and altitudes
        # relative to the take-off point.
        self.origin_ned_m: tuple[float, float, float] = (0.0, 0.0, 0.0)
        self.position_fresh = asyncio.Event()   # set on every new LOCAL_POSITION_NED; readers clear it
        self._fields: dict[str, Any] = {}
        self._seen: dict[int, float] = {}       # msg id -> session time last received
        self._acks: dict[int, asyncio.Future] = {}
        self._cmd_locks: dict[int, asyncio.Lock] = {}
        self._heartbeat_waiters: list[asyncio.Future] = []
        self._wake = asyncio.Event()
        self._first_hb = asyncio.Event()
        self._streams_requested_s: float | None = None
        self._trimmed = False                  # unused streams switched off once (and again if they reappear)
        self._home_requested_s: float | None = None
        self._arrivals: dict[int, deque[float]] = {}      # wanted msg id -> arrival times within rate_window_s
        self._rate_asked_s: dict[int, float] = {}         # wanted msg id -> when its interval was last requested
        self._rate_backoff_s: dict[int, float] = {}       # wanted msg id -> wait before the next low-rate re-ask
        self.rate_rerequests = 0
        self._last_boot_ms: dict[int, int] = {}           # msg id -> newest time_boot_ms accepted
        self.reboots = 0
        self.stale_samples = 0                            # older than the newest (reordered/duplicated): dropped
        link.add_handler(self._on_message)

    # ---- state ------------------------------------------------------------------------------------------------
    def set_origin(self, local_ned_m: tuple[float, float, float]) -> None:
        """Make `local_ned_m` (the autopilot's local frame) the flight frame's origin (see `origin_ned_m`)."""
        o = tuple(float(v) for v in local_ned_m)
        if len(o) != 3 or not all(math.isfinite(v) for v in o):
            raise ValueError(f"origin must be a finite NED 3-vector, got {local_ned_m!r}")
        self.origin_ned_m = o  # type: ignore[assignment]
        self._publish(self._now())

    def local_position_ned_m(self) -> tuple[float, float, float]:
        """The newest position in the autopilot's own local frame (not shifted by the origin)."""
        return self._fields.get("pos_ned_m", (0.0, 0.0, 0.0))

    def to_vehicle_frame(self, sp: Setpoint) -> Setpoint:
        """A flight-frame setpoint in the autopilot's local frame (positions shifted; velocities are not)."""
        o = self.origin_ned_m
        if sp.pos_ned_m is None or o == (0.0, 0.0, 0.0) or sp.frame == SetpointFrame.BODY_NED:
            return sp
        p = sp.pos_ned_m
        return dataclasses.replace(sp, pos_ned_m=(p[0] + o[0], p[1] + o[1], p[2] + o[2]))

    def _now(self) -> float:
        return asyncio.get_running_loop().time()

    @property
    def state(self) -> VehicleState:
        """The newest state with `link_age_s`/`link_loss` as of now."""
        return self._build_state(self._now())

    def _build_state(self, now: float) -> VehicleState:
        f = self._fields
        age = now - self.last_rx_s if self.last_rx_s is not None else math.inf
        loss = self.link.loss_of(self.target_system, self.target_component) if self.target_system else 0.0
        p, o = f.get("pos_ned_m", (0.0, 0.0, 0.0)), self.origin_ned_m
        return VehicleState(
            t_s=f.get("t_s", now), time_boot_ms=f.get("time_boot_ms", 0),
            pos_ned_m=(p[0] - o[0], p[1] - o[1], p[2] - o[2]), vel_ned_m_s=f.get("vel_ned_m_s", (0.0, 0.0, 0.0)),
            roll_rad=f.get("roll_rad", 0.0), pitch_rad=f.get("pitch_rad", 0.0), yaw_rad=f.get("yaw_rad", 0.0),
            yaw_rate_rad_s=f.get("yaw_rate_rad_s", 0.0), armed=self.armed, mode=self.mode,
            custom_mode=self.custom_mode, landed_state=f.get("landed_state", 0),
            battery_v=f.get("battery_v", math.nan), battery_pct=f.get("battery_pct", math.nan),
            gps_fix=f.get("gps_fix", 0), satellites=f.get("satellites", 0),
            home_lat_lon_alt=f.get("home_lat_lon_alt"), link_age_s=age, link_loss=loss)

    def _publish(self, now: float) -> None:
        self.states.publish(self._build_state(now))

    def _event(self, kind: str, text: str, **data: Any) -> None:
        self.events.publish(SessionEvent(self._now(), kind, text, data))

    def seen_within(self, msg_id: int, age_s: float) -> bool:
        t = self._seen.get(msg_id)
        return t is not None and self._now() - t <= age_s

    # ---- receive ----------------------------------------------------------------------------------------------
    def _is_vehicle_heartbeat(self, msg: Any) -> bool:
        return (msg.get_srcComponent() == self.config.target_component
                and msg.autopilot != mavlink.MAV_AUTOPILOT_INVALID and msg.type not in (
                    mavlink.MAV_TYPE_GCS, mavlink.MAV_TYPE_GIMBAL, mavlink.MAV_TYPE_ADSB,
                    mavlink.MAV_TYPE_ONBOARD_CONTROLLER, mavlink.MAV_TYPE_ODID, mavlink.MAV_TYPE_CAMERA))

    def _on_message(self, msg: Any) -> None:
        mtype = msg.get_type()
        src = msg.get_srcSystem()
        if mtype == "HEARTBEAT" and not self.target_system and self._is_vehicle_heartbeat(msg):
            self.target_system, self.target_component = src, msg.get_srcComponent()
            self.autopilot = Autopilot.from_heartbeat(msg.autopilot)
            self.vehicle_type = msg.type
            log.info("vehicle %d/%d: %s (type %d)", src, self.target_component, self.autopilot.value, msg.type)
            self._event("autopilot", self.autopilot.value)
        if not self.target_system or src != self.target_system:
            return
        if msg.get_srcComponent() != self.target_component:
            self.other_component_msgs += 1
            if mtype == "STATUSTEXT":            # e.g. a Remote ID module's complaint: worth a log line, no more
                log.info("vehicle component %d: %s", msg.get_srcComponent(), codec.statustext_text(msg))
            return
        now = self._now()
        msg_id = msg.get_msgId()
        self._seen[msg_id] = now
        arrivals = self._arrivals.get(msg_id)
        if arrivals is not None:
            arrivals.append(now)
        self.last_rx_s = now
        if not self.link_ok:
            was_lost = self.link_losses > 0
            self.link_ok = True
            if was_lost:
                log.warning("link regained")
                self._event("link_regained", "link regained")
                self._streams_requested_s = None      # re-ask: the vehicle may have rebooted
            self._wake.set()
        handler = getattr(self, f"_on_{mtype.lower()}", None)
        if handler is not None:
            handler(msg, now)

    def _on_heartbeat(self, msg: Any, now: float) -> None:
        self.link.pin_sender()            # udpin: the vehicle's address, not whoever sent last
        self.heartbeats += 1
        self.last_heartbeat_s = now
        self.base_mode, self.system_status = msg.base_mode, msg.system_status
        armed = codec.is_armed(msg.base_mode)
        mode = codec.decode_mode(self.autopilot or Autopilot.GENERIC, msg.custom_mode)
        if mode != self.mode:
            log.info("mode %s -> %s", self.mode, mode)
            self._event("mode", mode, previous=self.mode)
        if armed != self.armed:
            log.info("%s", "armed" if armed else "disarmed")
            self._event("armed", "armed" if armed else "disarmed")
        self.custom_mode, self.mode, self.armed = msg.custom_mode, mode, armed
        self._first_hb.set()
        for fut in self._heartbeat_waiters:
            if not fut.done():
                fut.set_result(None)
        self._heartbeat_waiters.clear()
        self._publish(now)

    def _fresh_sample(self, msg: Any, now: float) -> bool:
        """False for a sample older than the newest one (a duplicate or reordered frame, e.g. via a redundant
        link): readers never see time go backwards. A drop of more than REBOOT_BACKSTEP_MS is a reboot."""
        msg_id, t_ms = msg.get_msgId(), msg.time_boot_ms
        last = self._last_boot_ms.get(msg_id)
        if last is not None and t_ms <= last:
            if last - t_ms <= REBOOT_BACKSTEP_MS:
                self.stale_samples += 1
                return False
            self._on_reboot(now, last, t_ms)
        self._last_boot_ms[msg_id] = t_ms
        return True

    def _on_reboot(self, now: float, last_ms: int, t_ms: int) -> None:
        """The autopilot restarted: what we knew about it (state, estimator, home, our stream requests) is gone.
        The flight-frame origin stays (it is the Flight's to move)."""
        self.reboots += 1
        log.warning("vehicle rebooted (time_boot_ms %d -> %d): state cleared, telemetry and home re-requested",
                    last_ms, t_ms)
        self._fields.clear()
        self._last_boot_ms.clear()
        self.estimator_flags = None
        self.home_local_ned_m = None
        self.sensors_present = self.sensors_health = 0
        for msg_id in list(self._seen):
            if msg_id != mavlink.MAVLINK_MSG_ID_HEARTBEAT:
                del self._seen[msg_id]
        self._arrivals.clear()
        self._rate_asked_s.clear()
        self._rate_backoff_s.clear()
        self._streams_requested_s = None
        self._home_requested_s = None
        self._trimmed = False
        self._event("rebooted", f"vehicle rebooted (time_boot_ms {last_ms} -> {t_ms})", last_ms=last_ms, t_ms=t_ms)
        self._wake.set()

    def _on_local_position_ned(self, msg: Any, now: float) -> None:
        if not self._fresh_sample(msg, now):
            return
        self._fields.update(t_s=now, time_boot_ms=msg.time_boot_ms, pos_ned_m=(msg.x, msg.y, msg.z),
                            vel_ned_m_s=(msg.vx, msg.vy, msg.vz))
        self.position_fresh.set()
        self._publish(now)

    def _on_attitude(self, msg: Any, now: float) -> None:
        if not self._fresh_sample(msg, now):
            return
        self._fields.update(roll_rad=msg.roll, pitch_rad=msg.pitch, yaw_rad=msg.yaw, yaw_rate_rad_s=msg.yawspeed)

    def _on_sys_status(self, msg: Any, now: float) -> None:
        self.sensors_present = msg.onboard_control_sensors_present
        self.sensors_health = msg.onboard_control_sensors_health
        if msg.voltage_battery not in (0, 0xFFFF):
            self._fields["battery_v"] = msg.voltage_battery / 1000.0
        if msg.battery_remaining >= 0:
            self._fields["battery_pct"] = float(msg.battery_remaining)

    def _on_gps_raw_int(self, msg: Any, now: float) -> None:
        self._fields.update(gps_fix=msg.fix_type, satellites=msg.satellites_visible)

    def _on_home_position(self, msg: Any, now: float) -> None:
        self._fields["home_lat_lon_alt"] = (msg.latitude / 1e7, msg.longitude / 1e7, msg.altitude / 1000.0)
        self.home_local_ned_m = (msg.x, msg.y, msg.z)

    def _on_extended_sys_state(self, msg: Any, now: float) -> None:
        self._fields["landed_state"] = msg.landed_state

    def _on_ekf_status_report(self, msg: Any, now: float) -> None:
        self.estimator_flags = msg.flags

    def _on_estimator_status(self, msg: Any, now: float) -> None:
        self.estimator_flags = msg.flags

    def _on_statustext(self, msg: Any, now: float) -> None:
        text = codec.statustext_text(msg)
        self.statustexts.append((now, msg.severity, text))
        (log.warning if msg.severity <= SEVERITY_WARNING else log.info)("vehicle: %s", text)
        self._event("statustext", text, severity=msg.severity)

    def _on_command_ack(self, msg: Any, now: float) -> None:
        tgt = getattr(msg, "target_system", 0)
        if tgt not in (0, self.link.sysid):
            return
        fut = self._acks.get(msg.command)
        if fut is not None and not fut.done():
            fut.set_result(msg)

    def reason_since(self, t0_s: float) -> str:
        """The autopilot's most telling STATUSTEXT since t0 (warnings first), '' if none."""
        recent = [(t, sev, txt) for t, sev, txt in self.statustexts if t >= t0_s - 0.5]
        warn = [r for r in recent if r[1] <= SEVERITY_WARNING]
        pick = (warn or recent)
        return pick[-1][2] if pick else ""

    # ---- long-lived task ---------------------------------------------------------------------------------------
    async def run(self) -> None:
        """Watch the link, (re)request telemetry and home. Cancel to stop."""
        loop = asyncio.get_running_loop()
        cfg = self.config
        while True:
            now = loop.time()
            if self.link_ok and self.last_rx_s is not None and now - self.last_rx_s >= cfg.link_timeout_s - 1e-6:
                self.link_ok = False
                self.link_losses += 1
                log.warning("link lost: no data from the vehicle for %.1f s", now - self.last_rx_s)
                self._event("link_lost", f"no data from the vehicle for {now - self.last_rx_s:.1f} s")
                self._publish(now)
            if self.link_ok:
                self._maintain_streams(now)
            # wake exactly when the link would time out, so loss is reported at once
            wake = now + 0.25
            if self.link_ok and self.last_rx_s is not None:
                wake = min(wake, self.last_rx_s + cfg.link_timeout_s)
            self._wake.clear()
            # asyncio.timeout, not wait_for: Python 3.11's wait_for swallows a cancellation that arrives
            # together with the awaited result, and a long-lived task must always stop when cancelled
            with contextlib.suppress(TimeoutError):
                async with asyncio.timeout(max(1e-3, wake - loop.time())):
                    await self._wake.wait()

    def _wanted_streams(self) -> list[tuple[int, float]]:
        c = self.config
        wanted = [(mavlink.MAVLINK_MSG_ID_LOCAL_POSITION_NED, c.telemetry_hz),
                  (mavlink.MAVLINK_MSG_ID_ATTITUDE, c.telemetry_hz),
                  (mavlink.MAVLINK_MSG_ID_SYS_STATUS, c.status_hz),
                  (mavlink.MAVLINK_MSG_ID_GPS_RAW_INT, c.status_hz),
                  (mavlink.MAVLINK_MSG_ID_EXTENDED_SYS_STATE, c.status_hz),
                  (mavlink.MAVLINK_MSG_ID_BATTERY_STATUS, 1.0)]
        if self.autopilot == Autopilot.ARDUPILOT:
            wanted.append((mavlink.MAVLINK_MSG_ID_EKF_STATUS_REPORT, c.status_hz))
        else:
            wanted.append((mavlink.MAVLINK_MSG_ID_ESTIMATOR_STATUS, c.status_hz))
        return wanted

    def _maintain_streams(self, now: float) -> None:
        """Ask for telemetry that is not flowing (fire-and-forget: re-sent every period until it arrives)."""
        period = self.config.stream_request_period_s
        if self._streams_requested_s is None or now - self._streams_requested_s >= period:
            missing = [(mid, hz) for mid, hz in self._wanted_streams()
                       if not self.seen_within(mid, max(3.0 / hz, 1.0) + period)]
            essential = (mavlink.MAVLINK_MSG_ID_LOCAL_POSITION_NED, mavlink.MAVLINK_MSG_ID_ATTITUDE,
                         mavlink.MAVLINK_MSG_ID_SYS_STATUS, mavlink.MAVLINK_MSG_ID_EKF_STATUS_REPORT)
            if missing and (self._streams_requested_s is None or any(m in essential for m, _ in missing)):
                self._request_streams(missing)
            elif self._streams_requested_s is None:
                self._request_streams(self._wanted_streams())
            self._streams_requested_s = now
        self._check_rates(now)
        if "home_lat_lon_alt" not in self._fields and (
                self._home_requested_s is None or now - self._home_requested_s >= period):
            self._send_command_long(mavlink.MAV_CMD_REQUEST_MESSAGE, mavlink.MAVLINK_MSG_ID_HOME_POSITION)
            self._home_requested_s = now

    def _check_rates(self, now: float) -> None:
        """Re-ask for wanted streams that flow, but too slowly (see SessionConfig.rate_window_s)."""
        cfg = self.config
        loss = self.link.loss_of(self.target_system, self.target_component)
        slow = []
        for msg_id, hz in self._wanted_streams():
            arrivals = self._arrivals.setdefault(msg_id, deque())
            window = max(cfg.rate_window_s, 10.0 / hz)     # >= 10 expected arrivals: counting is not noise
            while arrivals and now - arrivals[0] > window:
                arrivals.popleft()
            asked = self._rate_asked_s.get(msg_id)
            if asked is None or not arrivals:
                continue                 # never asked yet (the request is on its way) / missing: not a rate issue
            if len(arrivals) + 1 >= cfg.rate_floor * hz * window * (1.0 - loss):   # +1: window-edge quantization
                self._rate_backoff_s.pop(msg_id, None)
                continue
            wait = self._rate_backoff_s.get(msg_id, window)
            if now - asked >= max(wait, window):   # judged on a whole window since our last request
                slow.append((msg_id, hz, len(arrivals) / window))
                self._rate_backoff_s[msg_id] = min(2.0 * wait, cfg.rate_backoff_max_s)
        for msg_id, hz, got in slow:
            log.warning("%s arrives at %.1f Hz, asked for %.0f Hz (another GCS?): asking again",
                        mavlink.mavlink_map[msg_id].msgname if msg_id in mavlink.mavlink_map else msg_id, got, hz)
            self._send_command_long(mavlink.MAV_CMD_SET_MESSAGE_INTERVAL, msg_id, 1e6 / hz)
            self._rate_asked_s[msg_id] = now
            self.rate_rerequests += 1

    def _request_streams(self, streams: list[tuple[int, float]]) -> None:
        if self.autopilot == Autopilot.ARDUPILOT:
            # legacy groups first (ArduCopter streams nothing but HEARTBEAT until asked), then per-message rates
            groups = [(mavlink.MAV_DATA_STREAM_EXTENDED_STATUS, self.config.status_hz),
                      (mavlink.MAV_DATA_STREAM_POSITION, self.config.telemetry_hz),
                      (mavlink.MAV_DATA_STREAM_EXTRA1, self.config.telemetry_hz),
                      (mavlink.MAV_DATA_STREAM_EXTRA3, self.config.status_hz)]
            for stream_id, hz in groups:
                self.link.send(self.link.mav.request_data_stream_encode(
                    self.target_system, self.target_component, stream_id, max(1, int(round(hz))), 1))
        now = self._now()
        for msg_id, hz in streams:
            self._send_command_long(mavlink.MAV_CMD_SET_MESSAGE_INTERVAL, msg_id, 1e6 / hz)
            self._rate_asked_s[msg_id] = now
        for msg_id in self.config.unused_streams:
            if self.seen_within(msg_id, self.config.stream_request_period_s + 1.0) or not self._trimmed:
                self._send_command_long(mavlink.MAV_CMD_SET_MESSAGE_INTERVAL, msg_id, -1)
        self._trimmed = True

    # ---- commands ---------------------------------------------------------------------------------------------
    def _param(self, value: float | None) -> float:
        if value is not None:
            return float(value)
        return math.nan if self.autopilot == Autopilot.PX4 else 0.0   # MAVSDK's convention for unset params

    def _send_command_long(self, command: int, *params: float | None, confirmation: int = 0) -> None:
        p = [self._param(v) for v in params] + [self._param(None)] * (7 - len(params))
        self.commands_sent += 1
        self.link.send(self.link.mav.command_long_encode(
            self.target_system, self.target_component, command, confirmation, *p))

    async def command(self, command: int, *params: float | None, what: str = "",
                      done: Callable[[], bool] | None = None, retries: int | None = None,
                      timeout_s: float | None = None) -> Any:
        """Send COMMAND_LONG and wait for its ACK; returns the ACK (or None when `done()` confirmed it).

        Re-sent with confirmation+1 on every ACK timeout. After an IN_PROGRESS ack it waits up to
        `in_progress_timeout_s` for the final one. A refusal raises CommandError with the STATUSTEXT reason -
        unless it answers a re-send and `done()` shows the first copy already worked (PX4 rejects a duplicate).
        """
        what = what or f"command {command}"
        cfg = self.config
        retries = cfg.retries if retries is None else retries
        timeout_s = cfg.ack_timeout_s if timeout_s is None else timeout_s
        self._require_link(what)
        lock = self._cmd_locks.setdefault(command, asyncio.Lock())
        loop = asyncio.get_running_loop()
        async with lock:
            t0 = loop.time()
            for attempt in range(retries + 1):
                self._require_link(what)
                if attempt:
                    self.commands_retried += 1
                    log.debug("%s: no ACK, retry %d/%d", what, attempt, retries)
                fut = loop.create_future()
                self._acks[command] = fut
                self._send_command_long(command, *params, confirmation=min(attempt, 255))
                wait = timeout_s
                while True:
                    try:
                        async with asyncio.timeout(wait):
                            ack = await asyncio.shield(fut)
                    except TimeoutError:
                        ack = None
                        break
                    if ack.result == mavlink.MAV_RESULT_IN_PROGRESS:
                        fut = loop.create_future()
                        self._acks[command] = fut
                        wait = cfg.in_progress_timeout_s
                        continue
                    break
                self._acks.pop(command, None)
                if ack is None:
                    if done is not None and done():
                        return None
                    continue
                if ack.result == mavlink.MAV_RESULT_ACCEPTED:
                    return ack
                if attempt and done is not None and done():
                    return ack
                raise CommandError(what, ack.result, self.reason_since(t0))
            if done is not None and done():
                return None
            raise CommandError(what, None, self.reason_since(t0), f"failed after {retries + 1} tries")

    def _require_link(self, what: str) -> None:
        if not self.target_system:
            raise LinkLostError(f"{what}: no vehicle heartbeat yet")
        if not self.link_ok:
            raise LinkLostError(f"{what}: link lost")

    async def wait_heartbeat(self, timeout_s: float) -> Autopilot:
        """Wait for the first vehicle HEARTBEAT; FlightError naming the link if none arrives."""
        try:
            async with asyncio.timeout(timeout_s):
                await self._first_hb.wait()
        except TimeoutError:
            raise FlightError(f"no heartbeat from {self.link.transport.description} in {timeout_s:g} s") from None
        assert self.autopilot is not None
        return self.autopilot

    async def next_heartbeat(self, timeout_s: float) -> bool:
        """Wait for the next HEARTBEAT from the vehicle; False on timeout."""
        fut = asyncio.get_running_loop().create_future()
        self._heartbeat_waiters.append(fut)
        try:
            async with asyncio.timeout(timeout_s):
                await fut
            return True
        except TimeoutError:
            return False

    async def wait_until(self, predicate: Callable[[], bool], timeout_s: float, poll_s: float = 0.05) -> bool:
        """Poll `predicate` on the loop clock until true (True) or the timeout (False)."""
        loop = asyncio.get_running_loop()
        deadline = loop.time() + timeout_s
        while not predicate():
            if loop.time() >= deadline:
                return False
            await asyncio.sleep(poll_s)
        return True

    def _ready_problems(self, now: float) -> list[str]:
        problems = []
        if not self.seen_within(mavlink.MAVLINK_MSG_ID_LOCAL_POSITION_NED, 1.0):
            problems.append("no local position estimate")
        if "home_lat_lon_alt" not in self._fields:
            problems.append("home position not set")
        prearm = mavlink.MAV_SYS_STATUS_PREARM_CHECK
        if not self.seen_within(mavlink.MAVLINK_MSG_ID_SYS_STATUS, 3.0):
            problems.append("no SYS_STATUS")
        elif self.sensors_present & prearm and not self.sensors_health & prearm:
            problems.append("pre-arm checks failing")
        if self.autopilot == Autopilot.ARDUPILOT:
            flags = self.estimator_flags
            if flags is None:
                problems.append("no EKF_STATUS_REPORT")
            elif not self.seen_within(mavlink.MAVLINK_MSG_ID_EKF_STATUS_REPORT,
                                      max(ESTIMATOR_MAX_AGE_S, 3.0 / self.config.status_hz)):
                problems.append("EKF_STATUS_REPORT stale")
            elif not flags & mavlink.EKF_POS_HORIZ_ABS or flags & mavlink.EKF_CONST_POS_MODE:
                problems.append("EKF not using GPS yet")
        return problems

    async def wait_ready(self, timeout_s: float, prearm_grace_s: float = 10.0) -> None:
        """Wait for: position estimate, home, ArduPilot EKF using GPS, and armable (SYS_STATUS pre-arm bit).

        If everything but the pre-arm bit is fine for `prearm_grace_s`, return anyway: an arming attempt then
        brings back the autopilot's own reason (PX4 and the mock only say why when asked to arm).
        """
        loop = asyncio.get_running_loop()
        t0 = loop.time()
        deadline = t0 + timeout_s
        only_prearm_since: float | None = None
        while True:
            now = loop.time()
            problems = self._ready_problems(now)
            if not problems:
                return
            if problems == ["pre-arm checks failing"]:
                only_prearm_since = now if only_prearm_since is None else only_prearm_since
                if now - only_prearm_since >= prearm_grace_s:
                    log.warning("pre-arm checks still failing after %.0f s; arming will tell why", prearm_grace_s)
                    return
            else:
                only_prearm_since = None
            if now >= deadline:
                reason = self.reason_since(t0)
                raise FlightError(f"vehicle not ready after {timeout_s:g} s: {', '.join(problems)}"
                                  + (f" ({reason})" if reason else ""))
            await asyncio.sleep(0.1)

    # ---- verbs ------------------------------------------------------------------------------------------------
    def mode_name(self, role: str) -> str:
        """The mode this autopilot uses for a role: offboard, hold, land, rtl, takeoff."""
        return codec.ROLE_MODES.get(self.autopilot or Autopilot.PX4, codec.ROLE_MODES[Autopilot.PX4])[role]

    async def set_mode(self, name: str, force: bool = False) -> None:
        """Change mode and confirm it in HEARTBEAT (an ACK alone is not enough: ArduCopter overwrites early
        mode changes at the end of boot). Refuses to leave a landing unless `force`."""
        ap = self.autopilot or Autopilot.PX4
        try:
            target = codec.encode_mode(ap, name)
        except KeyError as exc:
            raise CommandError(f"set mode {name}", mavlink.MAV_RESULT_DENIED, detail=f"failed: {exc.args[0]}") from None
        if self.custom_mode == target and self.heartbeats:
            return
        if (not force and self.state.landed_state == LANDED_LANDING and self.mode == self.mode_name("land")):
            raise CommandError(f"set mode {name}", None, detail="refused: the vehicle is landing")
        p1, p2, p3 = codec.set_mode_params(ap, name, self.armed)
        loop = asyncio.get_running_loop()
        t0 = loop.time()
        for attempt in range(self.config.mode_attempts):
            await self.command(mavlink.MAV_CMD_DO_SET_MODE, p1, p2, p3, what=f"set mode {name}",
                               done=lambda: self.custom_mode == target)
            if await self.wait_until(lambda: self.custom_mode == target, self.config.mode_confirm_s):
                return
            log.warning("mode %s acknowledged but HEARTBEAT still says %s (attempt %d)", name, self.mode, attempt + 1)
        raise CommandError(f"set mode {name}", mavlink.MAV_RESULT_ACCEPTED, self.reason_since(t0),
                           f"acknowledged but the vehicle stayed in {self.mode}")

    async def arm(self, retry_for_s: float = 0.0) -> None:
        """Arm; while `retry_for_s` lasts, TEMPORARILY_REJECTED/DENIED/FAILED (boot-time checks) are retried
        once a second with the autopilot's reason logged. Confirmed in HEARTBEAT (re-sent if the ACK came but
        the HEARTBEAT does not say armed)."""
        loop = asyncio.get_running_loop()
        t0 = loop.time()
        deadline = t0 + retry_for_s
        unconfirmed = 0
        while True:
            try:
                await self.command(mavlink.MAV_CMD_COMPONENT_ARM_DISARM, 1, 0, what="arm", done=lambda: self.armed)
                if await self.wait_until(lambda: self.armed, self.config.mode_confirm_s):
                    return
                unconfirmed += 1
                if unconfirmed >= self.config.mode_attempts:
                    raise CommandError("arming", mavlink.MAV_RESULT_ACCEPTED, self.reason_since(t0),
                                       "acknowledged but the vehicle never reported armed")
                log.warning("arm acknowledged but HEARTBEAT does not say armed; re-sending")
            except CommandError as exc:
                retryable = exc.result in (mavlink.MAV_RESULT_TEMPORARILY_REJECTED, mavlink.MAV_RESULT_DENIED,
                                           mavlink.MAV_RESULT_FAILED)
                if not retryable or loop.time() + 1.0 > deadline:
                    raise CommandError("arming", exc.result, exc.reason,
                                       exc.detail or ("denied" if retryable else "")) from None
                log.warning("arming refused (%s)%s; retrying", RESULT_NAMES.get(exc.result or 0, exc.result),
                            f": {exc.reason}" if exc.reason else "")
                await asyncio.sleep(1.0)

    async def disarm(self, force: bool = False) -> None:
        await self.command(mavlink.MAV_CMD_COMPONENT_ARM_DISARM, 0, 21196 if force else 0, what="disarm",
                           done=lambda: not self.armed)
        if not await self.wait_until(lambda: not self.armed, self.config.mode_confirm_s):
            raise CommandError("disarm", mavlink.MAV_RESULT_ACCEPTED, detail="acknowledged but the vehicle is still armed")

    async def takeoff(self, altitude_m: float, timeout_s: float | None = None) -> None:
        """Climb to `altitude_m` above home and return once the climb has ended.

        ArduPilot: needs GUIDED and armed; p7 = metres above home. PX4: p7 is AMSL (home + altitude; NaN falls
        back to MIS_TAKEOFF_ALT); PX4 ignores horizontal offboard setpoints until the climb is over.
        """
        if not altitude_m > 0:
            raise ValueError(f"takeoff altitude must be > 0, got {altitude_m!r}")
        if self.autopilot == Autopilot.ARDUPILOT:
            if self.mode != "GUIDED":
                await self.set_mode("GUIDED")
            p7 = altitude_m
            params: tuple[float | None, ...] = (0, 0, 0, 0, 0, 0, p7)
        else:
            home = self._fields.get("home_lat_lon_alt")
            p7 = home[2] + altitude_m if home else None
            params = (None, None, None, None, None, None, p7)
        def climbing() -> bool:
            """The first copy worked: the vehicle left the ground (a re-sent takeoff is then refused)."""
            st = self.state
            return st.landed_state in (2, 3) or -st.pos_ned_m[2] > 0.3 or st.vel_ned_m_s[2] < -0.2

        await self.command(mavlink.MAV_CMD_NAV_TAKEOFF, *params, what=f"takeoff to {altitude_m:g} m",
                           done=climbing)
        timeout_s = timeout_s if timeout_s is not None else 20.0 + altitude_m / 0.5

        def climb_over() -> bool:
            s = self.state
            return -s.pos_ned_m[2] >= altitude_m - max(0.3, 0.05 * altitude_m) and abs(s.vel_ned_m_s[2]) < 0.3

        if not await self.wait_until(climb_over, timeout_s):
            raise CommandError(f"takeoff to {altitude_m:g} m", mavlink.MAV_RESULT_ACCEPTED,
                               self.reason_since(self._now() - timeout_s),
                               f"stalled: altitude {-self.state.pos_ned_m[2]:.1f} m after {timeout_s:g} s")
        if self.autopilot == Autopilot.PX4:
            await self.wait_until(lambda: self.mode != "AUTO.TAKEOFF", 5.0)

    async def land(self) -> None:
        if self.autopilot == Autopilot.PX4:
            target = codec.encode_mode(Autopilot.PX4, "AUTO.LAND")
            await self.command(mavlink.MAV_CMD_NAV_LAND, None, None, None, None, None, None, None, what="land",
                               done=lambda: self.custom_mode == target)
            if not await self.wait_until(lambda: self.custom_mode == target or not self.armed,
                                         self.config.mode_confirm_s):
                await self.set_mode("AUTO.LAND")
        else:
            await self.set_mode(self.mode_name("land"), force=True)

    async def rtl(self) -> None:
        await self.set_mode(self.mode_name("rtl"), force=True)

    async def hold(self) -> None:
        await self.set_mode(self.mode_name("hold"))

    async def wait_landed_disarmed(self, timeout_s: float) -> bool:
        return await self.wait_until(lambda: not self.armed, timeout_s)

    async def start_offboard(self, streamer: Any, min_stream_s: float = 1.0) -> None:
        """Enter OFFBOARD (PX4) / GUIDED (ArduPilot) with the setpoint stream already flowing.

        PX4 refuses OFFBOARD without proof of life, so the streamer must have been sending for `min_stream_s`
        (session time) before the mode change.
        """
        streamer.enable()
        if self.autopilot == Autopilot.PX4:
            loop = asyncio.get_running_loop()
            while streamer.streaming_for_s(loop.time()) < min_stream_s:
                self._require_link("start offboard")
                await asyncio.sleep(0.05)
        await self.set_mode(self.mode_name("offboard"))

    async def stop_offboard(self, streamer: Any) -> None:
        """Hold position in the autopilot's own hold mode, then stop streaming."""
        await self.hold()
        streamer.disable()

    def close(self) -> None:
        self.link.remove_handler(self._on_message)
        self.states.close()
        self.events.close()
