"""Link sharing (`fly --out URL`): the vehicle's traffic forwarded to other programs and theirs back, as
mavlink-router does, so QGroundControl or MAVProxy can watch the one radio brainpilot holds.

Owns: `LinkShare` (one `OutLink` per `--out` URL on our own transports: udpout, udpin, tcp client, tcpin
server, serial); forwarding both ways with every frame's bytes as received (system ids kept; a signed vehicle
frame passes with its signature); the policy for a client's frames (`OutPolicy`): `watch` (the default) lets
through only what reads while brainpilot flies (`WATCH_MESSAGES`, `WATCH_COMMANDS`: heartbeats, parameter
reads, mission downloads, message requests) and refuses the rest (anything that changes the vehicle:
COMMAND_LONG/INT but those requests, SET_MODE, SET_POSITION_TARGET_*, PARAM_SET, mission uploads,
REQUEST_DATA_STREAM, RC overrides, MAVFTP, SETUP_SIGNING, ...), `full` lets everything through; the counts per
URL (`OutStats`: frames each way, forwarded, refused by message, over the budget, unsigned dropped); a
client's uplink held to its share of the uplink budget (`budget_b_s`, a one-second token bucket) when there
is a budget.
Signing: with a key on the vehicle link, a client's signed frames pass as they are (a client holding the key
signs its own) and its unsigned frames are dropped and counted: brainpilot never signs what it did not write
(that would vouch with our key for whoever can reach the --out port) and an unsigned frame would be refused
by the vehicle anyway.
Must not: decide when brainpilot flies (`flying` is given), re-sign or alter a frame, or block the loop.
"""

from __future__ import annotations

import asyncio
import functools
import logging
from collections import Counter
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from enum import StrEnum
from typing import Any

from pymavlink.dialects.v20 import ardupilotmega as mavlink

from gcs.core.errors import UserError
from gcs.core.loopback import LoopbackEnd
from gcs.link.transport import Transport, make_transport
from gcs.link.urls import Endpoint, parse_url

log = logging.getLogger(__name__)

OUT_BUDGET_B_S = 64.0  # each client's share of a link budget: a 21 B heartbeat a second and a request or two

# what a watching client may send while brainpilot flies: reads, which change nothing on the vehicle
WATCH_MESSAGES = frozenset(
    {
        mavlink.MAVLINK_MSG_ID_HEARTBEAT,
        mavlink.MAVLINK_MSG_ID_PARAM_REQUEST_READ,
        mavlink.MAVLINK_MSG_ID_PARAM_REQUEST_LIST,
        mavlink.MAVLINK_MSG_ID_MISSION_REQUEST_LIST,  # a download: REQUEST_LIST, REQUEST(_INT) per item, ACK
        mavlink.MAVLINK_MSG_ID_MISSION_REQUEST,
        mavlink.MAVLINK_MSG_ID_MISSION_REQUEST_INT,
        mavlink.MAVLINK_MSG_ID_MISSION_ACK,
    }
)
WATCH_COMMANDS = frozenset(
    {
        mavlink.MAV_CMD_REQUEST_MESSAGE,  # 512: one message sent once (AUTOPILOT_VERSION, HOME_POSITION, ...)
        mavlink.MAV_CMD_REQUEST_PROTOCOL_VERSION,  # 519
        mavlink.MAV_CMD_REQUEST_AUTOPILOT_CAPABILITIES,  # 520
        mavlink.MAV_CMD_GET_HOME_POSITION,  # 410
    }
)
_COMMANDS = (mavlink.MAVLINK_MSG_ID_COMMAND_LONG, mavlink.MAVLINK_MSG_ID_COMMAND_INT)
_SIGNED = 0x01  # MAVLink 2 incompat_flags: the frame carries a signature


class OutPolicy(StrEnum):
    """What a client on `--out` may send to the vehicle while brainpilot flies."""

    WATCH = "watch"  # reads only (WATCH_MESSAGES, WATCH_COMMANDS); everything else refused and counted
    FULL = "full"  # everything (the client may command the vehicle: brainpilot's takeover watch still applies)


def parse_out(url: str) -> Endpoint:
    """An `--out URL` (the connection URL forms, `tcpin:H:P` included: a TCP server), or a one-line UserError."""
    try:
        return parse_url(url)
    except UserError as exc:
        raise UserError(str(exc).replace("--connect", "--out", 1)) from None


@dataclass(slots=True)
class OutStats:
    """One `--out` URL's counts (the summary's `out` block)."""

    to_client: int = 0  # vehicle frames forwarded to the client
    from_client: int = 0  # frames the client sent
    forwarded: int = 0  # of those, passed on to the vehicle
    refused: int = 0  # refused by the policy while brainpilot flew
    refused_by_message: Counter[str] = field(default_factory=Counter)
    over_budget: int = 0  # dropped: beyond the client's share of the uplink budget
    unsigned_dropped: int = 0  # dropped: unsigned on a signed link
    bytes_from_client_forwarded: int = 0
    client_sysids: set[int] = field(default_factory=set)

    def as_dict(self) -> dict[str, Any]:
        return {
            "to_client": self.to_client,
            "from_client": self.from_client,
            "forwarded": self.forwarded,
            "refused": self.refused,
            "refused_by_message": dict(sorted(self.refused_by_message.items())),
            "over_budget": self.over_budget,
            "unsigned_dropped": self.unsigned_dropped,
            "bytes_forwarded": self.bytes_from_client_forwarded,
            "client_sysids": sorted(self.client_sysids),
        }


class OutLink:
    """One client: its transport, its own parser (a client's bytes never touch the vehicle link's parser),
    its counts and its budget. `target`: an `--out` URL, or a loopback end (in-process clients: tests)."""

    def __init__(self, target: str | LoopbackEnd, budget_b_s: float | None) -> None:
        if isinstance(target, str):
            self.url = target
            self.transport: Transport = make_transport(parse_out(target), serve=True)
        else:
            self.transport = make_transport(target)
            self.url = self.transport.description
        self.parser = mavlink.MAVLink(None)
        self.parser.robust_parsing = True
        self.stats = OutStats()
        self.budget_b_s = budget_b_s
        self._tokens = budget_b_s or 0.0
        self._refill_t: float | None = None
        self._warned: set[str] = set()

    def take(self, n: int, now_s: float) -> bool:
        """Whether `n` more bytes fit this client's budget now (always, without one)."""
        if self.budget_b_s is None:
            return True
        if self._refill_t is not None:
            self._tokens = min(self.budget_b_s, self._tokens + (now_s - self._refill_t) * self.budget_b_s)
        self._refill_t = now_s
        if n > self._tokens:
            return False
        self._tokens -= n
        return True

    def warn_once(self, key: str, text: str, *args: object) -> None:
        if key not in self._warned:
            self._warned.add(key)
            log.warning(text, *args)


class LinkShare:
    """Every `--out` client of one vehicle link. `await open()` after the link is open; `close()` at the end.

    `link`: the `gcs.link.mavlink_link.MavlinkLink` to the vehicle (frames from the vehicle come from its
    handlers, already de-duplicated; frames to the vehicle go out through `link.forward`). `flying()`: whether
    brainpilot is flying the vehicle now (the watch policy applies only then; after the pilot took over, or
    before and after a flight, a client's frames pass)."""

    def __init__(
        self,
        link: Any,
        targets: Sequence[str | LoopbackEnd],
        policy: OutPolicy | str = OutPolicy.WATCH,
        budget_b_s: float | None = None,
        flying: Callable[[], bool] = lambda: True,
    ) -> None:
        self.link = link
        self.policy = OutPolicy(policy)
        self.flying = flying
        self.outs = [OutLink(target, budget_b_s) for target in targets]
        self._opened: list[OutLink] = []

    async def open(self) -> None:
        for out in self.outs:
            out.transport.set_receiver(functools.partial(self._from_client, out))
            try:
                await out.transport.open()
            except UserError as exc:
                self.close()
                raise UserError(str(exc).replace("--connect", "--out", 1)) from None
            self._opened.append(out)
            log.info("--out %s: sharing the vehicle link (%s)", out.url, self.policy)
        self.link.add_handler(self._from_vehicle)

    def close(self) -> None:
        self.link.remove_handler(self._from_vehicle)
        for out in self._opened:
            out.transport.close()
        self._opened.clear()

    def summary(self) -> dict[str, dict[str, Any]]:
        return {out.url: {"policy": str(self.policy), **out.stats.as_dict()} for out in self.outs}

    # -- vehicle → clients ----------------------------------------------------------------------------------------
    def _from_vehicle(self, msg: Any) -> None:
        frame = bytes(msg.get_msgbuf())
        for out in self._opened:
            if out.transport.connected:
                out.transport.send(frame)
                out.stats.to_client += 1

    # -- client → vehicle -----------------------------------------------------------------------------------------
    def _from_client(self, out: OutLink, data: bytes) -> None:
        try:
            msgs = out.parser.parse_buffer(data) or []
        except mavlink.MAVError as exc:
            log.debug("--out %s: parse error: %s", out.url, exc)
            return
        now = asyncio.get_running_loop().time()
        for msg in msgs:
            if msg.get_type() == "BAD_DATA":
                continue
            self._client_frame(out, msg, now)

    def _client_frame(self, out: OutLink, msg: Any, now_s: float) -> None:
        st = out.stats
        st.from_client += 1
        sysid = msg.get_srcSystem()
        st.client_sysids.add(sysid)
        if sysid == self.link.sysid:
            out.warn_once(
                "sysid",
                "--out %s: the client uses brainpilot's sysid %d: replies cannot tell you apart",
                out.url,
                sysid,
            )
        frame = bytes(msg.get_msgbuf())
        if self.link.signing is not None and not (frame[0] == 0xFD and frame[2] & _SIGNED):
            st.unsigned_dropped += 1
            out.warn_once(
                "unsigned",
                "--out %s: unsigned frames dropped: the link is signed and brainpilot signs only its own "
                "(give the client the key)",
                out.url,
            )
            return
        if not self.allowed(msg):
            name = _name(msg)
            st.refused += 1
            st.refused_by_message[name] += 1
            out.warn_once(
                f"refused {name}",
                "--out %s: refused %s from %d/%d while brainpilot flies (--out-policy full lets it through)",
                out.url,
                name,
                sysid,
                msg.get_srcComponent(),
            )
            return
        if not out.take(len(frame), now_s):
            st.over_budget += 1
            out.warn_once(
                "budget",
                "--out %s: the client's uplink exceeds its %g B/s share of the budget",
                out.url,
                out.budget_b_s,
            )
            return
        st.forwarded += 1
        st.bytes_from_client_forwarded += len(frame)
        self.link.forward(frame)

    def allowed(self, msg: Any) -> bool:
        """Whether the policy lets `msg` through now."""
        if self.policy is OutPolicy.FULL or not self.flying():
            return True
        msg_id = msg.get_msgId()
        if msg_id in _COMMANDS:
            return int(msg.command) in WATCH_COMMANDS
        return msg_id in WATCH_MESSAGES


def _name(msg: Any) -> str:
    """SET_MODE, or COMMAND_LONG:400 (the command number: what was refused)."""
    if msg.get_msgId() in _COMMANDS:
        return f"{msg.get_type()}:{int(msg.command)}"
    return str(msg.get_type())
