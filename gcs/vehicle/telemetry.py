"""The vehicle's telemetry decoded into `gcs.core.types.VehicleState`, published on a `Topic` (drop-oldest fan-out,
so slow readers never stall the link).

Owns: decoding HEARTBEAT (mode, armed, announced on change), LOCAL_POSITION_NED, ATTITUDE, SYS_STATUS,
GPS_RAW_INT, HOME_POSITION, EXTENDED_SYS_STATE and the estimator status (EKF_STATUS_REPORT on ArduPilot,
ESTIMATOR_STATUS on PX4); the extra telemetry not in VehicleState (sensor bits, estimator flags, home in local
NED); dropping samples with NaN/inf or implausible values (`rejected_samples`: corrupt or hostile frames never
reach the state) and samples older than the newest (readers never see time go backwards), and reboot detection
(time_boot_ms stepping back > REBOOT_BACKSTEP_MS: what was known is cleared, telemetry re-requested, announced);
heartbeat waiters; building the state (positions in the flight frame, link age and loss as of now).
Must not: send anything, block, or read any clock but the loop's.
"""

from __future__ import annotations

import asyncio
import logging
import math
from collections.abc import Callable
from typing import Any

from gcs.core.topic import Topic
from gcs.core.types import Vec3, VehicleState
from gcs.link import codec
from gcs.link.codec import Autopilot
from gcs.vehicle.events import EventKind, SessionEvent, announce
from gcs.vehicle.frames import FlightFrame
from gcs.vehicle.streams import Streams
from gcs.vehicle.watch import LinkWatch

log = logging.getLogger(__name__)

REBOOT_BACKSTEP_MS = 5000  # time_boot_ms stepping back further than this means the autopilot restarted
# Plausibility bounds of a sample: beyond them (or NaN/inf) it is a corrupt or hostile frame, dropped and counted
# (`rejected_samples`), so nothing downstream (controllers, the safety envelope, the summary) ever sees it.
MAX_LOCAL_POSITION_M = 1e6  # 1000 km from the local origin
MAX_SPEED_M_S = 1e3
MAX_ANGLE_RAD = 4 * math.pi  # attitudes are reported in -pi..pi; a little slack for wrap-around
MAX_ANGULAR_RATE_RAD_S = 1e3

Handler = Callable[[Any, float], None]


class Telemetry:
    """What the vehicle reported, newest first. `handlers` maps message types to their decoders."""

    def __init__(
        self,
        watch: LinkWatch,
        frame: FlightFrame,
        streams: Streams,
        states: Topic[VehicleState],
        events: Topic[SessionEvent],
    ) -> None:
        self._watch = watch
        self._frame = frame
        self._streams = streams
        self._states = states
        self._events = events
        self.system_status = 0
        self.base_mode = 0
        self.custom_mode = 0
        self.mode = "UNKNOWN"
        self.armed = False
        self.heartbeats = 0
        self.last_heartbeat_s: float | None = None
        self.first_heartbeat = asyncio.Event()
        # extra telemetry not in VehicleState (tell the lead if it should move there)
        self.sensors_present = 0
        self.sensors_health = 0
        self.estimator_flags: int | None = None
        self.home_local_ned_m: Vec3 | None = None
        self.position_fresh = asyncio.Event()  # set on every new LOCAL_POSITION_NED; readers clear it
        self.reboots = 0
        self.stale_samples = 0  # older than the newest (reordered/duplicated): dropped
        self.rejected_samples = 0  # non-finite or implausible values (corrupt/hostile frames): dropped
        self._fields: dict[str, Any] = {}
        self._last_boot_ms: dict[int, int] = {}  # msg id -> newest time_boot_ms accepted
        self._heartbeat_waiters: list[asyncio.Future] = []
        self.handlers: dict[str, Handler] = {
            "HEARTBEAT": self._on_heartbeat,
            "LOCAL_POSITION_NED": self._on_local_position_ned,
            "ATTITUDE": self._on_attitude,
            "SYS_STATUS": self._on_sys_status,
            "GPS_RAW_INT": self._on_gps_raw_int,
            "HOME_POSITION": self._on_home_position,
            "EXTENDED_SYS_STATE": self._on_extended_sys_state,
            "EKF_STATUS_REPORT": self._on_estimator_flags,
            "ESTIMATOR_STATUS": self._on_estimator_flags,
        }

    # ---- state ------------------------------------------------------------------------------------------------
    @property
    def home_known(self) -> bool:
        return "home_lat_lon_alt" in self._fields

    @property
    def home_lat_lon_alt(self) -> tuple[float, float, float] | None:
        return self._fields.get("home_lat_lon_alt")

    def local_position_ned_m(self) -> Vec3:
        """The newest position in the autopilot's own local frame (not shifted by the origin)."""
        return self._fields.get("pos_ned_m", (0.0, 0.0, 0.0))

    def state_at(self, now_s: float) -> VehicleState:
        """The newest state with `link_age_s`/`link_loss` as of `now_s`, positions in the flight frame."""
        f = self._fields
        last_rx = self._watch.last_rx_s
        age = now_s - last_rx if last_rx is not None else math.inf
        return VehicleState(
            t_s=f.get("t_s", now_s),
            time_boot_ms=f.get("time_boot_ms", 0),
            pos_ned_m=self._frame.to_flight_frame(f.get("pos_ned_m", (0.0, 0.0, 0.0))),
            vel_ned_m_s=f.get("vel_ned_m_s", (0.0, 0.0, 0.0)),
            roll_rad=f.get("roll_rad", 0.0),
            pitch_rad=f.get("pitch_rad", 0.0),
            yaw_rad=f.get("yaw_rad", 0.0),
            yaw_rate_rad_s=f.get("yaw_rate_rad_s", 0.0),
            armed=self.armed,
            mode=self.mode,
            custom_mode=self.custom_mode,
            landed_state=f.get("landed_state", 0),
            battery_v=f.get("battery_v", math.nan),
            battery_pct=f.get("battery_pct", math.nan),
            gps_fix=f.get("gps_fix", 0),
            satellites=f.get("satellites", 0),
            home_lat_lon_alt=f.get("home_lat_lon_alt"),
            link_age_s=age,
            link_loss=self._watch.loss(),
        )

    def publish(self, now_s: float) -> None:
        self._states.publish(self.state_at(now_s))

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

    # ---- decoders -----------------------------------------------------------------------------------------------
    def _on_heartbeat(self, msg: Any, now_s: float) -> None:
        self._watch.pin_sender()
        self.heartbeats += 1
        self.last_heartbeat_s = now_s
        self.base_mode, self.system_status = msg.base_mode, msg.system_status
        armed = codec.is_armed(msg.base_mode)
        mode = codec.decode_mode(self._watch.autopilot or Autopilot.GENERIC, msg.custom_mode)
        if mode != self.mode:
            log.info("mode %s -> %s", self.mode, mode)
            announce(self._events, EventKind.MODE, mode, previous=self.mode)
        if armed != self.armed:
            log.info("%s", "armed" if armed else "disarmed")
            announce(self._events, EventKind.ARMED, "armed" if armed else "disarmed")
        self.custom_mode, self.mode, self.armed = msg.custom_mode, mode, armed
        self.first_heartbeat.set()
        for fut in self._heartbeat_waiters:
            if not fut.done():
                fut.set_result(None)
        self._heartbeat_waiters.clear()
        self.publish(now_s)

    def _fresh_sample(self, msg: Any, now_s: float) -> bool:
        """False for a sample older than the newest one (a duplicate or reordered frame, e.g. via a redundant
        link): readers never see time go backwards. A drop of more than REBOOT_BACKSTEP_MS is a reboot."""
        msg_id, t_ms = msg.get_msgId(), msg.time_boot_ms
        last = self._last_boot_ms.get(msg_id)
        if last is not None and t_ms <= last:
            if last - t_ms <= REBOOT_BACKSTEP_MS:
                self.stale_samples += 1
                return False
            self._on_reboot(last, t_ms)
        self._last_boot_ms[msg_id] = t_ms
        return True

    def _on_reboot(self, last_ms: int, t_ms: int) -> None:
        """The autopilot restarted: what we knew about it (state, estimator, home, our stream requests) is gone.
        The flight-frame origin stays (it is the Flight's to move)."""
        self.reboots += 1
        log.warning(
            "vehicle rebooted (time_boot_ms %d -> %d): state cleared, telemetry and home re-requested", last_ms, t_ms
        )
        self._fields.clear()
        self._last_boot_ms.clear()
        # PX4 and ArduPilot always boot disarmed: until the new autopilot's first HEARTBEAT (1 Hz) says so, the
        # old "armed" would have the flight land a vehicle on the ground by streaming setpoints (found by the soak)
        self.armed = False
        self.estimator_flags = None
        self.home_local_ned_m = None
        self.sensors_present = self.sensors_health = 0
        self._watch.forget_telemetry()
        self._streams.forget()
        announce(
            self._events,
            EventKind.REBOOTED,
            f"vehicle rebooted (time_boot_ms {last_ms} -> {t_ms})",
            last_ms=last_ms,
            t_ms=t_ms,
        )
        self._watch.wake()

    def _plausible(self, msg: Any, *bounded: tuple[float, tuple[float, ...]]) -> bool:
        """False (counted, logged once) when a value is NaN/inf or beyond its bound: (bound, values) pairs."""
        if all(all(math.isfinite(v) and abs(v) <= bound for v in values) for bound, values in bounded):
            return True
        self.rejected_samples += 1
        if self.rejected_samples == 1:
            log.warning("implausible %s dropped (%s); further ones are counted, not logged", msg.get_type(), msg)
        return False

    def _on_local_position_ned(self, msg: Any, now_s: float) -> None:
        if not self._plausible(
            msg, (MAX_LOCAL_POSITION_M, (msg.x, msg.y, msg.z)), (MAX_SPEED_M_S, (msg.vx, msg.vy, msg.vz))
        ):
            return
        if not self._fresh_sample(msg, now_s):
            return
        self._fields.update(
            t_s=now_s,
            time_boot_ms=msg.time_boot_ms,
            pos_ned_m=(msg.x, msg.y, msg.z),
            vel_ned_m_s=(msg.vx, msg.vy, msg.vz),
        )
        self.position_fresh.set()
        self.publish(now_s)

    def _on_attitude(self, msg: Any, now_s: float) -> None:
        if not self._plausible(
            msg, (MAX_ANGLE_RAD, (msg.roll, msg.pitch, msg.yaw)), (MAX_ANGULAR_RATE_RAD_S, (msg.yawspeed,))
        ):
            return
        if not self._fresh_sample(msg, now_s):
            return
        self._fields.update(roll_rad=msg.roll, pitch_rad=msg.pitch, yaw_rad=msg.yaw, yaw_rate_rad_s=msg.yawspeed)

    def _on_sys_status(self, msg: Any, now_s: float) -> None:
        self.sensors_present = msg.onboard_control_sensors_present
        self.sensors_health = msg.onboard_control_sensors_health
        if msg.voltage_battery not in (0, 0xFFFF):
            self._fields["battery_v"] = msg.voltage_battery / 1000.0
        if msg.battery_remaining >= 0:
            self._fields["battery_pct"] = float(msg.battery_remaining)

    def _on_gps_raw_int(self, msg: Any, now_s: float) -> None:
        self._fields.update(gps_fix=msg.fix_type, satellites=msg.satellites_visible)

    def _on_home_position(self, msg: Any, now_s: float) -> None:
        lat, lon = msg.latitude / 1e7, msg.longitude / 1e7
        if not self._plausible(msg, (MAX_LOCAL_POSITION_M, (msg.x, msg.y, msg.z)), (90.0, (lat,)), (180.0, (lon,))):
            return
        self._fields["home_lat_lon_alt"] = (lat, lon, msg.altitude / 1000.0)
        self.home_local_ned_m = (msg.x, msg.y, msg.z)

    def _on_extended_sys_state(self, msg: Any, now_s: float) -> None:
        self._fields["landed_state"] = msg.landed_state

    def _on_estimator_flags(self, msg: Any, now_s: float) -> None:
        """EKF_STATUS_REPORT (ArduPilot) or ESTIMATOR_STATUS (PX4): both carry the estimator's flags."""
        self.estimator_flags = msg.flags
