"""The flight's policies while it runs: abort requests, signals, the link-loss policy and the tracking watch.

Owns: `Abort` (one reason, first one wins: SIGINT/SIGTERM, the UI, the BCI operator's land; awaiting a step
`until` an abort), the signal handlers (a second signal cancels hard), and `TrackSupervisor`, which watches
the tracking phase: it ends the flight on an abort, an autopilot reboot, the control task ending or failing,
or the vehicle leaving offboard/GUIDED (the pilot or a failsafe took over: never fight it), and applies the
link policy (`resume`: re-engage once the link is back; `abort`: land).
Must not: step the controller, encode MAVLink or clamp setpoints.
"""

from __future__ import annotations

import asyncio
import contextlib
import enum
import logging
import signal
from collections.abc import Awaitable, Callable
from typing import Any

from gcs.core.errors import FlightError
from gcs.flight.control import ControlTask
from gcs.flight.metrics import FlightResult
from gcs.flight.streamer import SetpointStreamer
from gcs.flight.topics import FlightPhase

log = logging.getLogger(__name__)


class LinkPolicy(enum.StrEnum):
    """After a link loss during the track: resume it once the link is back, or land."""

    RESUME = "resume"
    ABORT = "abort"


class SignalAction(enum.StrEnum):
    """What SIGINT/SIGTERM (and any abort) does with an airborne vehicle."""

    LAND = "land"
    HOLD = "hold"


class Abort:
    """An abort request shared by the flight and whoever may end it early."""

    def __init__(self) -> None:
        self.reason: str | None = None
        self._event = asyncio.Event()

    def request(self, reason: str) -> None:
        """End the flight early: the vehicle lands or holds per the signal action. The first reason wins."""
        if self.reason is None:
            log.info("abort requested: %s", reason)
            self.reason = reason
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

    async def run(self, control_task: asyncio.Task) -> None:
        s = self.session
        loop = asyncio.get_running_loop()
        offboard = s.mode_name("offboard")
        reboots = s.reboots
        while True:
            if self.abort.reason is not None:
                raise FlightError(self.abort.reason)
            if s.reboots != reboots:
                raise FlightError("the autopilot rebooted during the flight (time_boot_ms went back)")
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
            if s.mode != offboard:
                # the pilot or a failsafe took over: never fight it
                raise FlightError(f"vehicle left {offboard} (now {s.mode}){self._reason_suffix(loop.time() - 3)}")
            await asyncio.sleep(0.05)

    def _reason_suffix(self, t0: float) -> str:
        reason = self.session.reason_since(t0)
        return f": {reason}" if reason else ""

    async def _on_link_loss(self) -> None:
        s = self.session
        loop = asyncio.get_running_loop()
        t_lost = loop.time()
        self.set_phase(FlightPhase.LINK_LOST)
        log.warning("link lost during the flight: setpoints stopped, the vehicle's failsafe is in charge")
        if self.link_policy is LinkPolicy.ABORT:
            self.result.exit_reason = "link lost"
        if not await s.wait_until(lambda: s.link_ok or self.abort.reason is not None, self.link_wait_s):
            raise FlightError(f"link lost and not back after {self.link_wait_s:g} s")
        if not s.link_ok:
            raise FlightError(self.abort.reason or "link lost")
        log.warning("link back after %.1f s", loop.time() - t_lost)
        await s.next_heartbeat(3.0)  # re-sync mode and arming from a fresh HEARTBEAT
        if self.link_policy is LinkPolicy.ABORT:
            raise FlightError("link lost")
        if not s.armed:
            raise FlightError(f"link lost; vehicle disarmed meanwhile (mode {s.mode})")
        if s.mode in (s.mode_name("land"), s.mode_name("rtl")):
            raise FlightError(f"link lost; vehicle's failsafe switched to {s.mode}")
        if s.mode != s.mode_name("offboard"):
            log.warning("re-engaging %s (was %s) per link policy 'resume'", s.mode_name("offboard"), s.mode)
            await s.start_offboard(self.streamer)
            self.control.reset(s.state)  # bumpless re-engagement
        self.set_phase(FlightPhase.TRACK)
