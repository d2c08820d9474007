"""The mock's COMMAND_LONG / COMMAND_INT handling: one handler per MAV_CMD, shared or the personality's.

Owns: the command table (the handlers both personalities share — ARM_DISARM, DO_SET_MODE, NAV_LOITER_UNLIM,
DO_REPOSITION's coordinates, DO_CHANGE_SPEED, DO_SET_HOME, DO_FLIGHTTERMINATION, the flight commands the
mock does not fly — merged with `FirmwarePersonality.command_handlers`) and the re-acknowledgement of a
retransmitted NAV_TAKEOFF. Must not: encode the COMMAND_ACK (the endpoint does) or decide personality
rules itself.
"""

from __future__ import annotations

from typing import TYPE_CHECKING

from pymavlink.dialects.v20 import ardupilotmega as M

from sitl_mock.autopilot.personality import CommandHandler
from sitl_mock.autopilot.shared import ACCEPTED, DENIED, FORCE_ARM_MAGIC, UNSUPPORTED, fin

if TYPE_CHECKING:
    from sitl_mock.autopilot.core import MockAutopilot

DUPLICATE_WINDOW_S = 1.0  # identical command within this after an ACCEPTED one: re-ack, no re-run
_NOT_FLOWN = (M.MAV_CMD_DO_ORBIT, M.MAV_CMD_NAV_WAYPOINT, M.MAV_CMD_DO_SET_ROI_LOCATION, M.MAV_CMD_NAV_FOLLOW)


class Commands:
    """The command handlers of one `MockAutopilot`."""

    def __init__(self, ap: MockAutopilot) -> None:
        self.ap = ap
        self._last: tuple[tuple, float, int | None] | None = None
        self._handlers: dict[int, CommandHandler] = {
            M.MAV_CMD_COMPONENT_ARM_DISARM: self._arm_disarm,
            M.MAV_CMD_DO_SET_MODE: self._do_set_mode,
            M.MAV_CMD_NAV_LOITER_UNLIM: self._loiter_unlim,
            M.MAV_CMD_DO_REPOSITION: self._reposition,
            M.MAV_CMD_DO_CHANGE_SPEED: self._change_speed,
            M.MAV_CMD_DO_SET_HOME: self._set_home,
            M.MAV_CMD_DO_FLIGHTTERMINATION: self._flight_termination,
            **{c: self._not_flown for c in _NOT_FLOWN},
            **ap.firmware.command_handlers(),
        }

    def handle(self, command: int, frame: int | None, p: tuple, now_s: float) -> int | None:
        """MAV_RESULT, or None if `command` is not a flight command."""
        # A retransmission (lost ACK) of a takeoff that is now running is acknowledged the same way. Other
        # commands are idempotent by nature (arm when armed, the mode we are in, LAND while landing: ACCEPTED).
        key = (command, frame, tuple(repr(float(v)) for v in p))
        last = self._last
        if (
            command == M.MAV_CMD_NAV_TAKEOFF
            and last is not None
            and last[0] == key
            and now_s - last[1] <= DUPLICATE_WINDOW_S
            and self.ap.nav.takeoff is not None
        ):
            return last[2]
        params = tuple(float(v) for v in p)
        handler = self._handlers.get(command)
        result = handler(frame, params, now_s) if handler is not None else None
        if result == ACCEPTED:
            self._last = (key, now_s, result)
        return result

    # ------------------------------------------------------------------------------------- handlers
    def _arm_disarm(self, frame: int | None, p: tuple[float, ...], now_s: float) -> int:
        p1, p2 = p[0], p[1]
        if not fin(p1) or round(p1) not in (0, 1):
            self.ap.firmware.on_bad_arm_param(p1)
            return UNSUPPORTED
        force = fin(p2) and round(p2) == FORCE_ARM_MAGIC
        if round(p1) == 1:
            return self.ap.arm(now_s, force)
        return self.ap.disarm(now_s, "external command", force=force)

    def _do_set_mode(self, frame: int | None, p: tuple[float, ...], now_s: float) -> int:
        if not fin(p[0]):
            return DENIED
        base = int(p[0])
        return self.ap.set_mode(base, self.ap.firmware.custom_mode_of_command(p[1], p[2]), now_s)

    def _loiter_unlim(self, frame: int | None, p: tuple[float, ...], now_s: float) -> int:
        return self.ap.request_mode(self.ap.firmware.loiter_mode, now_s, "NAV_LOITER_UNLIM")

    def _reposition(self, frame: int | None, p: tuple[float, ...], now_s: float) -> int:
        ap = self.ap
        speed, flags, _, yaw_deg, lat, lon, alt = p
        change_mode = bool(fin(flags) and (int(flags) & 1))
        if frame is None:  # COMMAND_LONG: degrees as floats
            lat_int, lon_int = lat * 1e7, lon * 1e7
            frame = M.MAV_FRAME_GLOBAL
        else:
            lat_int, lon_int = lat, lon
        st = ap.state()
        cur = st.pos_ned_m
        if fin(lat_int) and fin(lon_int) and not (lat_int == 0 and lon_int == 0):
            n, e, _ = ap.global_to_local(lat_int, lon_int, 0.0)
        else:
            n, e = cur[0], cur[1]
        if fin(alt):
            rel = frame in (M.MAV_FRAME_GLOBAL_RELATIVE_ALT, M.MAV_FRAME_GLOBAL_RELATIVE_ALT_INT)
            d = (ap.home_local[2] - alt) if rel else (ap.origin_lat_lon_alt[2] - alt)
        else:
            d = cur[2]
        return ap.firmware.reposition(change_mode, (n, e, d), speed, yaw_deg, st, now_s)

    def _change_speed(self, frame: int | None, p: tuple[float, ...], now_s: float) -> int:
        p2 = p[1]
        if not (fin(p2) and p2 > 0):
            return ACCEPTED if (fin(p2) and p2 == -1) else DENIED
        self.ap.cruise_override_m_s = p2
        return ACCEPTED

    def _set_home(self, frame: int | None, p: tuple[float, ...], now_s: float) -> int:
        use_current, lat, lon, alt = p[0], p[4], p[5], p[6]
        ap = self.ap
        if fin(use_current) and use_current > 0.5:
            ap.home_local = tuple(float(v) for v in ap.state().pos_ned_m)  # type: ignore[assignment]  # pos_ned_m is a 3-vector
            return ACCEPTED
        if not (fin(lat) and fin(lon) and fin(alt)):
            return DENIED
        if frame is None:
            lat, lon = lat * 1e7, lon * 1e7
        ap.home_local = ap.global_to_local(lat, lon, alt)
        return ACCEPTED

    def _flight_termination(self, frame: int | None, p: tuple[float, ...], now_s: float) -> int:
        p1 = p[0]
        if not fin(p1):
            return DENIED
        if p1 > 0.5:
            self.ap.event("flight termination")
            self.ap.disarm(now_s, "flight termination", force=True)
        return ACCEPTED

    def _not_flown(self, frame: int | None, p: tuple[float, ...], now_s: float) -> int:
        return UNSUPPORTED  # real flight commands this mock does not fly
