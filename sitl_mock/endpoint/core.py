"""The mock's MAVLink endpoint loop: links in, messages dispatched, heartbeats and due telemetry out.

Owns: `MavlinkEndpoint` — attaching transports (a `Link` each, with the personality's default streams),
robust parsing and dispatch of incoming messages to their handlers (link-level HEARTBEAT, PING, TIMESYNC and
RADIO_STATUS — its radio's txbuf slows that link's streams, ArduPilot's law — here; commands, modes and
setpoints in `InboundCommands`; parameters and missions in `ParamService` / `MissionService`), sending
(per-link sequence numbers, STATUSTEXT chunking, COMMAND_ACKs), and `service`, the per-physics-step schedule of
heartbeats, streams, paced parameter lists and queued STATUSTEXTs.
Must not: model physics or mode logic (sim/autopilot do), read a clock (every entry point takes `now_s`, the
vehicle's seconds since boot), or block.
"""

from __future__ import annotations

import logging
import math
from collections.abc import Callable

from pymavlink.dialects.v20 import ardupilotmega as M

from sitl_mock.endpoint.commands import InboundCommands
from sitl_mock.endpoint.faults import CommandFaults
from sitl_mock.endpoint.link import COMPID, SYSID, Link
from sitl_mock.endpoint.profiles import ARDUPILOT, PX4, WIRE_PROFILES
from sitl_mock.endpoint.services import MissionService, ParamService
from sitl_mock.endpoint.signing import VehicleSigning
from sitl_mock.endpoint.telemetry import Telemetry
from sitl_mock.transports import VehicleTransport

log = logging.getLogger(__name__)

PARAM_LIST_RATE_HZ = 1000.0  # PARAM_VALUE pacing for PARAM_REQUEST_LIST, vehicle seconds
STATUSTEXT_LEN = 50


class MavlinkEndpoint:
    """Speaks MAVLink 2 for one vehicle over any number of transports.

    Call `receive` from the transports (wired by `attach`), and `service(now_s)` after every physics step:
    it sends heartbeats, due telemetry, paced parameter lists and queued STATUSTEXTs. `now_s` is the vehicle
    clock (seconds since boot, = `sim.t_s`); `time_boot_ms` is derived from it.
    """

    def __init__(
        self,
        personality: str,
        sim,
        autopilot,
        params,
        *,
        unix_epoch_s: float = 1.7e9,
        uid: int = 1,
        local_offset_ned_m: tuple[float, float, float] = (0.0, 0.0, 0.0),
        command_faults: CommandFaults | None = None,
        signing: VehicleSigning | None = None,
    ) -> None:
        if personality not in (PX4, ARDUPILOT):
            raise ValueError(f"personality must be px4 or ardupilot, got {personality!r}")
        off = tuple(float(v) for v in local_offset_ned_m)
        if len(off) != 3 or not all(math.isfinite(v) for v in off):
            raise ValueError(f"local_offset_ned_m must be a finite NED 3-vector, got {local_offset_ned_m!r}")
        # Where the vehicle sits in its own local frame relative to the simulation's origin: the real local
        # frame is the EKF origin (ArduPilot: first GPS fix, never moved; PX4: baro-drifting z), so a vehicle
        # carried after power-on reports LOCAL_POSITION_NED metres from 0 on the ground. Applied here, at the
        # MAVLink boundary only: local positions out (+offset), LOCAL_NED position targets in (-offset).
        self.local_offset_ned_m: tuple[float, float, float] = off  # narrowed to 3 by the len() check above
        self.personality = personality
        self.command_faults = command_faults if command_faults is not None else CommandFaults()
        self.signing = signing if signing is not None else VehicleSigning(personality)
        self.wire = WIRE_PROFILES[personality]
        self.sim = sim
        self.autopilot = autopilot
        self.params = params
        self.links: list[Link] = []
        self.now_s = 0.0
        self._next_any_s = 0.0  # earliest due time over all links (fast path in service)
        self.statustexts_sent: list[tuple[int, str]] = []
        self._statustext_id = 0
        self._warned: dict[str, float] = {}
        self.telemetry = Telemetry(
            self.wire,
            sim,
            autopilot,
            unix_epoch_s=unix_epoch_s,
            uid=uid & 0xFFFFFFFFFFFFFFFF,
            local_offset_ned_m=off,
            warn=self.warn_once,
        )
        self._last_home: tuple = ()  # () = not looked at yet
        self.commands = InboundCommands(self)
        self.param_service = ParamService(self)
        self.missions = missions = MissionService(self)
        self._handlers: dict[str, Callable[[Link, object], None]] = {
            "HEARTBEAT": self._on_heartbeat,
            "COMMAND_LONG": self.commands.on_command_long,
            "COMMAND_INT": self.commands.on_command_int,
            "SET_MODE": self.commands.on_set_mode,
            "SET_POSITION_TARGET_LOCAL_NED": self.commands.on_position_target_local_ned,
            "SET_POSITION_TARGET_GLOBAL_INT": self.commands.on_position_target_global_int,
            "REQUEST_DATA_STREAM": self.commands.on_request_data_stream,
            "TIMESYNC": self._on_timesync,
            "PARAM_REQUEST_LIST": self.param_service.on_request_list,
            "PARAM_REQUEST_READ": self.param_service.on_request_read,
            "PARAM_SET": self.param_service.on_set,
            "MISSION_REQUEST_LIST": missions.on_request_list,
            "MISSION_CLEAR_ALL": missions.on_clear_all,
            "MISSION_COUNT": missions.on_count,
            "MISSION_ITEM_INT": missions.on_item,
            "MISSION_ITEM": missions.on_item,
            "MISSION_REQUEST_INT": missions.on_request,
            "MISSION_REQUEST": missions.on_request,
            "PING": self._on_ping,
            "SETUP_SIGNING": self._on_setup_signing,
            "RADIO_STATUS": self._on_radio_status,
        }

    # ------------------------------------------------------------------ links
    def attach(self, transport: VehicleTransport) -> Link:
        """Add a transport; PX4 profile chosen per link (NORMAL+SITL on port 14550, ONBOARD otherwise)."""
        mav = M.MAVLink(None, srcSystem=SYSID, srcComponent=COMPID)
        port = getattr(getattr(transport, "spec", None), "port", 0)
        link = Link(transport=transport, mav=mav, profile=self.wire.stream_rates(port), index=len(self.links))
        self.signing.attach_encoder(mav)
        link.on_new_parser = lambda parser, index: self.signing.attach_parser(parser, index, self.params)
        if self.wire.streams_by_default:
            link.silent_until_heartbeat = transport.kind == "serial"
            # PX4 SITL streams at once on UDP; on TCP/serial it starts when it hears a heartbeat.
            if transport.datagram:
                self._start_default_streams(link, self.now_s)
        link.next_heartbeat_s = self.now_s
        transport.set_receiver(lambda data, source: self.receive(link, data, source))
        if hasattr(transport, "on_client_gone"):
            transport.on_client_gone = lambda source: link.parsers.pop(source, None)
        self.links.append(link)
        self._next_any_s = self.now_s
        return link

    def _start_default_streams(self, link: Link, now_s: float) -> None:
        if link.streaming:
            return
        link.streaming = True
        for msg_id, hz in link.profile.items():
            if msg_id not in link.intervals_s:
                link.set_stream(msg_id, 1.0 / hz, now_s)
        self.reschedule(now_s)

    def reschedule(self, now_s: float) -> None:
        """Something may be due at `now_s` (a stream or queue changed)."""
        self._next_any_s = min(self._next_any_s, now_s)

    # ------------------------------------------------------------------ output
    def send(self, link: Link, msg) -> None:
        if link.silent_until_heartbeat and not link.heard_peer:
            return
        try:
            data = msg.pack(link.mav)
        except Exception as exc:  # noqa: BLE001 - a value out of range for its field must not kill the link
            self.warn_once(f"pack:{msg.get_type()}", f"cannot pack {msg.get_type()}: {exc}")
            return
        # Advance the per-link sequence number as pymavlink's `MAVLink.send` does (pack() alone does not), so
        # the receiver's loss estimate from gaps in `seq` means something.
        mav = link.mav
        mav.seq = (mav.seq + 1) % 256
        mav.total_packets_sent += 1
        mav.total_bytes_sent += len(data)
        link.transport.send(data)

    def broadcast(self, msg) -> None:
        for link in self.links:
            self.send(link, msg)

    def statustext(self, severity: int, text: str) -> None:
        """Send a STATUSTEXT on every link; long texts are chunked (id + chunk_seq) like MAVLink 2 asks."""
        self.statustexts_sent.append((severity, text))
        raw = text.encode("utf-8", "replace")
        if len(raw) <= STATUSTEXT_LEN:
            self.broadcast(M.MAVLink_statustext_message(severity, raw, 0, 0))
            return
        self._statustext_id = self._statustext_id % 65535 + 1
        chunks = [raw[i : i + STATUSTEXT_LEN] for i in range(0, len(raw), STATUSTEXT_LEN)]
        for seq, chunk in enumerate(chunks):
            self.broadcast(M.MAVLink_statustext_message(severity, chunk, self._statustext_id, seq))
        if len(chunks[-1]) == STATUSTEXT_LEN:  # a full last chunk needs an empty terminator
            self.broadcast(M.MAVLink_statustext_message(severity, b"", self._statustext_id, len(chunks)))

    def warn_once(self, key: str, text: str, every_s: float = 5.0) -> None:
        last = self._warned.get(key)
        if last is None or self.now_s - last >= every_s:
            self._warned[key] = self.now_s
            log.debug(text)

    def ack(self, link: Link, command: int, result: int, msg, progress: int = 0) -> None:
        src = msg.get_srcSystem(), msg.get_srcComponent()
        self.send(link, M.MAVLink_command_ack_message(command, result, progress, 0, src[0], src[1]))

    def drain_statustexts(self) -> None:
        """Send the STATUSTEXTs the autopilot has queued."""
        try:
            texts = self.autopilot.pop_statustexts()
        except Exception:  # noqa: BLE001 - no texts this round rather than a dead endpoint
            return
        for severity, text in texts:
            self.statustext(int(severity), str(text))

    # ------------------------------------------------------------------ input
    def receive(self, link: Link, data: bytes, source: object) -> None:
        """Bytes from a transport: parse (robustly), dispatch each message. Never raises."""
        parser = link.parser(source)
        try:
            msgs = parser.parse_buffer(data) or []
        except Exception:  # noqa: BLE001 - pymavlink raises on some malformed input despite robust mode
            link.bad_frames += 1
            parser.buf = bytearray()
            parser.buf_index = 0
            msgs = []
        for msg in msgs:
            self.handle(link, msg)

    def _on_setup_signing(self, link: Link, msg) -> None:
        """SETUP_SIGNING addressed to us: store the key (all zeros: signing off). No ACK exists for it. It only
        gets here if it passed the signing policy (a secure link, a valid signature, or no key required)."""
        if msg.target_system not in (0, SYSID):
            return
        key = bytes(msg.secret_key)
        self.signing.set_key(key, self.params, int(msg.initial_timestamp))
        self.statustext(6, "Signing key set" if any(key) else "Signing disabled")

    def handle(self, link: Link, msg) -> None:
        mtype = msg.get_type()
        if mtype == "BAD_DATA":
            link.bad_frames += 1
            return
        if msg.get_srcSystem() == SYSID and msg.get_srcComponent() == COMPID:
            return  # our own echo (e.g. a GCS forwarding everything)
        link.frames_in += 1
        handler = self._handlers.get(mtype)
        if handler is None:
            return  # unknown/unused messages are ignored, as autopilots do
        try:
            handler(link, msg)
        except Exception as exc:  # noqa: BLE001 - bad input must never crash or stall the endpoint
            log.warning("error handling %s: %r", mtype, exc)
            self.warn_once(f"handler:{mtype}", f"{mtype}: {exc!r}")

    def _on_heartbeat(self, link: Link, msg) -> None:
        link.heard_peer = True
        if self.wire.streams_by_default:
            self._start_default_streams(link, self.now_s)
        if msg.type == M.MAV_TYPE_GCS or msg.autopilot == M.MAV_AUTOPILOT_INVALID:
            self.autopilot.gcs_heartbeat(msg.get_srcSystem(), self.now_s)

    def _on_radio_status(self, link: Link, msg) -> None:
        """Our telemetry radio's report: slow this link's streams as its buffer fills, ArduPilot's law (GCS_MAVLink
        handle_radio_status, notes §9; PX4 scales its rate multiplicatively to the same effect)."""
        s, txbuf = link.radio_slowdown_s, int(msg.txbuf)
        if txbuf < 20 and s < 2.0:
            s += 0.060
        elif txbuf < 50 and s < 2.0:
            s += 0.020
        elif txbuf > 95 and s > 0.200:
            s -= 0.040
        elif txbuf > 90 and s > 0.0:
            s -= 0.020
        link.radio_slowdown_s = min(2.0, max(0.0, round(s, 6)))

    def _on_ping(self, link: Link, msg) -> None:
        if msg.target_system == 0 and msg.target_component == 0:  # a request (not a reply to someone)
            self.send(link, M.MAVLink_ping_message(msg.time_usec, msg.seq, msg.get_srcSystem(), msg.get_srcComponent()))

    def _on_timesync(self, link: Link, msg) -> None:
        if msg.tc1 == 0:  # a request: tc1 = our ns clock, ts1 mirrored [notes §6]
            self.send(link, M.MAVLink_timesync_message(int(self.now_s * 1e9) + 1, msg.ts1))

    # ------------------------------------------------------------------ schedule
    def service(self, now_s: float) -> None:
        """Send whatever is due at vehicle time `now_s` (cheap when nothing is)."""
        self.now_s = now_s
        self.drain_statustexts()
        if now_s < self._next_any_s:
            return
        self.telemetry.new_round()
        next_any = math.inf
        beat = any(now_s >= link.next_heartbeat_s for link in self.links)
        if beat and self.wire.home_on_change:
            self._home_on_change(now_s)
        for link in self.links:
            if now_s >= link.next_heartbeat_s:
                self.send(link, self.telemetry.heartbeat(now_s))
                link.next_heartbeat_s += 1.0
                if link.next_heartbeat_s <= now_s:
                    link.next_heartbeat_s = now_s + 1.0
            next_any = min(next_any, link.next_heartbeat_s)
            for msg_id, due in list(link.next_due_s.items()):
                if now_s >= due:
                    m = self.telemetry.cached(msg_id, now_s)
                    if m is not None:
                        self.send(link, m)
                    interval = link.intervals_s[msg_id] + link.radio_slowdown_s
                    due += interval
                    if due <= now_s:  # fell behind (coarse steps): don't burst, re-phase
                        due = now_s + interval
                    link.next_due_s[msg_id] = due
                next_any = min(next_any, link.next_due_s[msg_id])
            if link.param_queue:
                # paced: PARAM_LIST_RATE_HZ per vehicle second, at least one per service call
                budget = max(1, int((now_s - link.param_next_s) * PARAM_LIST_RATE_HZ) + 1)
                for _ in range(min(budget, len(link.param_queue))):
                    self.send(link, self.param_service.message(link.param_queue.popleft()))
                link.param_next_s = now_s + 1.0 / PARAM_LIST_RATE_HZ
                if link.param_queue:
                    next_any = min(next_any, link.param_next_s)
        self._next_any_s = next_any

    def _home_on_change(self, now_s: float) -> None:
        """ArduPilot sends HOME_POSITION whenever home is set or moved (checked at the heartbeat rate)."""
        home = self.autopilot.home
        if home != self._last_home:
            first = self._last_home == ()
            self._last_home = home
            if not first:  # home at boot is only sent on request
                self.broadcast(self.telemetry.home_position(now_s))
