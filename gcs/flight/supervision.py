"""The flight's policies while it runs: abort requests, signals, the link-loss policy and the tracking watch.

Owns: `Abort` (one reason, first one wins: SIGINT/SIGTERM, the UI, the BCI operator's land; awaiting a step
`until` an abort), the signal handlers (a second signal cancels hard), and `TrackSupervisor`, which watches
the tracking phase: it ends the flight on an abort, an autopilot reboot, the control task ending or failing,
or a takeover, and applies the link policy (`resume`: re-engage once the link is back; `abort`: land).
A takeover (`Takeover`) is the vehicle leaving the modes brainpilot put it in (`watch`: the take-off climb's,
then OFFBOARD / GUIDED) for a reason brainpilot did not ask for: the safety pilot's RC mode switch or sticks,
another ground station, the autopilot's own failsafe (also one that chose LAND/RTL or disarmed while the link
was down). It is seen on the HEARTBEAT itself (a link handler, not a poll): the setpoint stream stops on that
message, and from then on the flight sends no setpoint, mode, land, arm or disarm command — `stand_by` only
watches until the vehicle disarms or the operator quits. The summary's exit_reason starts with
`PILOT_TOOK_OVER`.
Must not: step the controller, encode MAVLink or clamp setpoints.
"""

from __future__ import annotations

import asyncio
import contextlib
import enum
import logging
import math
import signal
from collections.abc import AsyncIterator, Awaitable, Callable
from dataclasses import dataclass
from typing import Any

from gcs.core.errors import FlightError
from gcs.flight.control import ControlTask
from gcs.flight.metrics import FlightResult
from gcs.flight.streamer import SetpointStreamer
from gcs.flight.topics import FlightPhase
from gcs.link.codec import Autopilot

log = logging.getLogger(__name__)

KILLED = "killed by the operator"  # exit_reason of a kill (force disarm)
ESTOPPED = "e-stop by the operator"  # exit_reason of an e-stop (brake to a hover, then land)
PILOT_TOOK_OVER = "pilot took over"  # how a takeover's exit_reason starts (`brainpilot fly` exits 3)
_MODE_COMMANDS = (176, 11)  # MAV_CMD_DO_SET_MODE, and ArduPilot's ACK of a SET_MODE message (its msg id)
_OTHER_GCS_WINDOW_S = 2.0  # an ACK of a mode command to another sysid this recent names it
REBOOT_GRACE_S = 0.5  # a disarmed vehicle in another mode: this long to see whether it rebooted


@dataclass(frozen=True, slots=True)
class Takeover:
    """The vehicle left the mode brainpilot put it in, for a reason brainpilot did not ask for."""

    t_s: float  # session clock, when the HEARTBEAT showing it arrived
    left: str  # the mode brainpilot had put it in (OFFBOARD / GUIDED)
    mode: str  # the mode it is in now (the pilot's, another GCS's or a failsafe's)
    by: str  # who, as far as the link tells: the autopilot's STATUSTEXT, another GCS's sysid, or ''

    def describe(self) -> str:
        who = f" ({self.by})" if self.by else " (RC, another ground station or the autopilot's failsafe)"
        return f"{PILOT_TOOK_OVER}: vehicle switched from {self.left} to {self.mode} at {self.t_s:.1f} s{who}"


class PilotTakeover(FlightError):
    """The flight ends because the pilot (or the vehicle's failsafe) took over; nothing more is commanded."""


class LinkPolicy(enum.StrEnum):
    """After a link loss during the track: resume it once the link is back, or land."""

    RESUME = "resume"
    ABORT = "abort"


class SignalAction(enum.StrEnum):
    """What SIGINT/SIGTERM (and any abort) does with an airborne vehicle."""

    LAND = "land"
    HOLD = "hold"


class StopButton(enum.StrEnum):
    """The operator's stop buttons: e-stop (brake to a hover, then land) and kill (force disarm: it falls)."""

    ESTOP = "estop"
    KILL = "kill"


class Abort:
    """An abort request shared by the flight and whoever may end it early."""

    def __init__(self) -> None:
        self.reason: str | None = None
        self._event = asyncio.Event()
        self.stops: asyncio.Queue[tuple[StopButton, str]] = asyncio.Queue()  # the flight's stop task acts on them

    def press(self, button: StopButton | str, source: str = "keyboard") -> None:
        """A stop button pressed (the keyboard's e / K K): the flight acts on it at once (`Flight._stop_buttons`:
        a kill force-disarms, an e-stop brakes and lands; both ignored after a takeover: the pilot wins)."""
        button = StopButton(button)
        log.warning("%s pressed (%s)", "KILL" if button is StopButton.KILL else "E-STOP", source)
        self.stops.put_nowait((button, source))

    def request(self, reason: str) -> None:
        """End the flight early: the vehicle lands or holds per the signal action. The first reason wins."""
        if self.reason is None:
            log.info("abort requested: %s", reason)
            self.reason = reason
        self._event.set()

    def wake(self) -> None:
        """End the step awaited `until` now, without a reason (a takeover: the supervisor has said why)."""
        self._event.set()

    async def until(self, aw: Awaitable[Any]) -> Any:
        """Await `aw`, or raise FlightError (with the reason) as soon as an abort is requested."""
        task = asyncio.ensure_future(aw)
        stop = asyncio.ensure_future(self._event.wait())
        try:
            await asyncio.wait({task, stop}, return_when=asyncio.FIRST_COMPLETED)
        except BaseException:
            task.cancel()
            raise
        finally:
            stop.cancel()
        if not task.done():
            task.cancel()
            with contextlib.suppress(asyncio.CancelledError):
                await task
            raise FlightError(self.reason or "aborted")
        return task.result()

    @contextlib.asynccontextmanager
    async def interrupting(self) -> AsyncIterator[None]:
        """Run the body in the calling task (no extra task: the flight's timing is what it was without it),
        and turn an abort requested meanwhile into FlightError (with the reason): the body is cancelled."""
        task = asyncio.current_task()
        assert task is not None
        fired = False

        def fire(_: Any) -> None:
            nonlocal fired
            if not waiter.cancelled():
                fired = True
                task.cancel()

        waiter = asyncio.ensure_future(self._event.wait())
        waiter.add_done_callback(fire)
        try:
            yield
        except asyncio.CancelledError:
            if not fired:
                raise
            task.uncancel()
            raise FlightError(self.reason or "aborted") from None
        finally:
            waiter.remove_done_callback(fire)
            waiter.cancel()

    def install_signal_handlers(self) -> Callable[[], None]:
        """SIGINT/SIGTERM -> request (a second signal cancels the current task hard). Returns an uninstaller."""
        loop = asyncio.get_running_loop()
        main = asyncio.current_task()
        count = {"n": 0}

        def on_signal(signame: str) -> None:
            count["n"] += 1
            if count["n"] > 1 and main is not None:
                main.cancel()
            self.request(f"interrupted by {signame}")

        installed = []
        for sig in (signal.SIGINT, signal.SIGTERM):
            with contextlib.suppress(NotImplementedError, RuntimeError, ValueError):
                loop.add_signal_handler(sig, on_signal, sig.name)
                installed.append(sig)

        def uninstall() -> None:
            for sig in installed:
                with contextlib.suppress(Exception):
                    loop.remove_signal_handler(sig)

        return uninstall


class TrackSupervisor:
    """Watches the tracking phase (`run` returns when the track is done; raises FlightError to end early)."""

    def __init__(
        self,
        session,
        streamer: SetpointStreamer,
        control: ControlTask,
        abort: Abort,
        result: FlightResult,
        set_phase: Callable[[FlightPhase], None],
        link_policy: LinkPolicy,
        link_wait_s: float,
    ) -> None:
        self.session = session
        self.streamer = streamer
        self.control = control
        self.abort = abort
        self.result = result
        self.set_phase = set_phase
        self.link_policy = link_policy
        self.link_wait_s = link_wait_s
        self.takeover: Takeover | None = None
        self._allowed: frozenset[str] = frozenset()  # the modes brainpilot put the vehicle in, while watched
        self._watching: str | None = None  # the last of them the vehicle was seen in (None: not yet / no watch)
        self._other_gcs: tuple[float, int] | None = None  # (t, sysid) of a mode command's ACK to another GCS
        self._relinking = False  # the link was lost: judge the first HEARTBEAT after it comes back
        self._disarmed_at: float | None = None  # a HEARTBEAT showed the vehicle disarmed in another mode

    # ---- takeover -----------------------------------------------------------------------------------------
    def _on_message(self, msg: Any) -> None:
        """A link handler (after the session's, so the session's mode is this HEARTBEAT's)."""
        s = self.session
        mtype = msg.get_type()
        if mtype == "COMMAND_ACK":
            tgt = getattr(msg, "target_system", 0)
            if msg.command in _MODE_COMMANDS and tgt not in (0, s.link.sysid):
                self._other_gcs = (asyncio.get_running_loop().time(), int(tgt))
            return
        if not self._allowed or self.takeover is not None:
            return
        if (msg.get_srcSystem(), msg.get_srcComponent()) != (s.target_system, s.target_component):
            return
        if self._relinking:  # back after a loss: nothing is sent until a HEARTBEAT tells the mode
            if mtype != "HEARTBEAT":
                self.streamer.disable()
                return
            self._relinking = False
            if not s.armed:
                self.take_over(f"link lost; vehicle disarmed meanwhile (mode {s.mode})")
            elif s.mode in (s.mode_name("land"), s.mode_name("rtl")):
                self.take_over(f"link lost; the vehicle's failsafe switched to {s.mode}")
            elif s.mode in self._allowed:
                self.streamer.enable()
            elif self._resumable(s.mode):
                self.streamer.disable()  # the link policy decides: resume re-engages, abort lands
            else:  # a mode the pilot may have chosen meanwhile: never re-engaged automatically
                self.take_over(f"link lost; vehicle in {s.mode} when it came back")
        elif mtype == "HEARTBEAT" and s.mode in self._allowed:
            self._watching = s.mode
        elif mtype == "HEARTBEAT" and self._watching is not None:  # it was in one of them, and left
            if s.armed:
                self.take_over(f"vehicle left {self._watching}")
            elif self._disarmed_at is None:  # a disarm or a reboot (its time_boot_ms may come next): the
                self.streamer.disable()  # stream stops now; `_run` tells which within REBOOT_GRACE_S
                self._disarmed_at = asyncio.get_running_loop().time()

    def take_over(self, why: str, left: str | None = None) -> Takeover:
        """Record a takeover and stop commanding at once (the stream first). Idempotent. `left`: the mode
        brainpilot had put the vehicle in (default: the watched one, else OFFBOARD/GUIDED)."""
        if self.takeover is not None:
            return self.takeover
        s = self.session
        self.streamer.disable()
        self.control.stop()
        now_s = asyncio.get_running_loop().time()
        if self._other_gcs is not None and now_s - self._other_gcs[0] <= _OTHER_GCS_WINDOW_S:
            by = f"a mode command from another ground station, sysid {self._other_gcs[1]}"
        else:
            by = s.reason_since(now_s - 3.0)
        self.takeover = Takeover(now_s, left or self._watching or s.mode_name("offboard"), s.mode, by)
        self.result.exit_reason = self.takeover.describe()
        log.warning(
            "%s: %s. brainpilot sends no more setpoints, mode, land, arm or disarm commands; link, telemetry "
            "and logs stay up until the vehicle disarms or you quit (Ctrl-C)",
            self.result.exit_reason,
            why,
        )
        self.set_phase(FlightPhase.PILOT)
        self.abort.wake()  # a step awaited `until` an abort (takeoff, engaging offboard) ends now
        return self.takeover

    def watch(self, *modes: str) -> None:
        """From now on the vehicle flies in `modes`, the ones brainpilot asks for (and the autopilot's own steps
        between them, e.g. PX4's AUTO.TAKEOFF -> AUTO.LOITER): once it has been in one of them, a HEARTBEAT
        with any other mode is a takeover. No modes: stop watching."""
        link = self.session.link
        if modes and not self._allowed:
            link.add_handler(self._on_message)
        elif not modes and self._allowed:
            link.remove_handler(self._on_message)
        self._allowed = frozenset(modes)
        s = self.session
        self._watching = s.mode if s.heartbeats and s.mode in self._allowed else None

    def raise_if_taken_over(self) -> None:
        if self.takeover is not None:
            raise PilotTakeover(self.takeover.describe())

    async def stand_by(self) -> None:
        """After a takeover: command nothing; return once the vehicle is disarmed or the operator quits."""
        s = self.session
        self.streamer.disable()
        await s.wait_until(lambda: not s.armed or self.abort.reason is not None, math.inf, poll_s=0.1)
        if s.armed:
            self.result.exit_reason += f"; operator quit ({self.abort.reason}) with the vehicle armed in {s.mode}"
            log.warning("quitting with the vehicle armed in %s under the pilot: nothing was sent", s.mode)
        else:
            log.warning("vehicle disarmed in %s under the pilot", s.mode)

    async def run(self, control_task: asyncio.Task) -> None:
        offboard = self.session.mode_name("offboard")
        self.watch(offboard)
        try:
            await self._run(control_task, offboard)
        finally:
            self.watch()

    async def _run(self, control_task: asyncio.Task, offboard: str) -> None:
        s = self.session
        loop = asyncio.get_running_loop()
        reboots = s.reboots
        while True:
            if self.takeover is not None:
                raise PilotTakeover(self.takeover.describe())
            if self.abort.reason is not None:
                raise FlightError(self.abort.reason)
            if s.reboots != reboots:
                raise FlightError("the autopilot rebooted during the flight (time_boot_ms went back)")
            if self._disarmed_at is not None and loop.time() - self._disarmed_at >= REBOOT_GRACE_S:
                raise PilotTakeover(self.take_over(f"vehicle disarmed in {s.mode}").describe())
            if control_task.done():
                if control_task.cancelled():
                    raise FlightError("control loop stopped")
                exc = control_task.exception()
                if exc is not None:
                    raise FlightError(f"control loop failed: {exc!r}")
                return  # track done / duration reached
            if not s.link_ok:
                await self._on_link_loss()
                continue
            if s.mode != offboard and self._disarmed_at is None:  # the handler saw it first: a backstop
                if s.armed:
                    raise PilotTakeover(self.take_over(f"vehicle left {offboard}").describe())
                self.streamer.disable()
                self._disarmed_at = loop.time()
            await asyncio.sleep(0.05)

    def _resumable(self, mode: str) -> bool:
        """After a link loss, the one mode besides OFFBOARD that 'resume' re-engages from: PX4's Hold, where its
        offboard-loss failsafe puts a vehicle without RC (and leaves it for OFFBOARD again on setpoints). Any
        other mode (Position, LOITER, a manual mode, RTL, LAND) may be the safety pilot's: a takeover."""
        s = self.session
        return s.autopilot == Autopilot.PX4 and mode == s.mode_name("hold")

    async def _on_link_loss(self) -> None:
        s = self.session
        loop = asyncio.get_running_loop()
        t_lost = loop.time()
        self.set_phase(FlightPhase.LINK_LOST)
        log.warning("link lost during the flight: setpoints stopped, the vehicle's failsafe is in charge")
        self._relinking = True
        if self.link_policy is LinkPolicy.ABORT:
            self.result.exit_reason = "link lost"
        if not await s.wait_until(lambda: s.link_ok or self.abort.reason is not None, self.link_wait_s):
            raise FlightError(f"link lost and not back after {self.link_wait_s:g} s")
        if not s.link_ok:
            raise FlightError(self.abort.reason or "link lost")
        log.warning("link back after %.1f s", loop.time() - t_lost)
        await s.next_heartbeat(3.0)  # re-sync mode and arming from a fresh HEARTBEAT (judged by _on_message)
        self._relinking = False
        if self.takeover is not None:  # disarmed meanwhile, or the failsafe chose LAND/RTL: it stands
            raise PilotTakeover(self.takeover.describe())
        if self.link_policy is LinkPolicy.ABORT:
            raise FlightError("link lost")
        if not s.armed or not (s.mode == s.mode_name("offboard") or self._resumable(s.mode)):  # backstop
            raise PilotTakeover(self.take_over(f"link lost; vehicle in {s.mode}, armed={s.armed}").describe())
        if s.mode != s.mode_name("offboard"):
            log.warning("re-engaging %s (was %s) per link policy 'resume'", s.mode_name("offboard"), s.mode)
            try:  # a takeover meanwhile ends it at once (Abort.wake): never wait on a mode it will not enter
                await self.abort.until(s.start_offboard(self.streamer))
            except FlightError:
                self.raise_if_taken_over()
                raise
            self.control.reset(s.state)  # bumpless re-engagement
        else:
            self.streamer.enable()
        self.set_phase(FlightPhase.TRACK)
