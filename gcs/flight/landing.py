"""Landing that always happens: the fallback chain `Flight._end_safely` runs to put an armed vehicle down.

Owns: `LandingConfig`, `LandingPath` (which step landed it: the summary's `landing`), and `Lander`, the chain:
1. `land_command`: MAV_CMD_NAV_LAND (both autopilots), confirmed in HEARTBEAT (the land mode, or disarmed);
2. `land_mode`: if LAND was refused, never acknowledged or not confirmed, a mode change to the autopilot's
   land mode (PX4 AUTO.LAND, ArduCopter LAND) with DO_SET_MODE, and if that goes unanswered with the SET_MODE
   message, confirmed in HEARTBEAT;
3. `gcs_descent`: if the vehicle is still in OFFBOARD/GUIDED, a descent by setpoints (through the safety
   envelope, its altitude floor lifted) at `descent_m_s`, holding the horizontal position where it began,
   until the landed state says ground (EXTENDED_SYS_STATE ON_GROUND, or altitude and vertical speed near
   zero for `still_s`), then a normal disarm (the autopilot's own auto-disarm counts as well).
The setpoint stream keeps flowing (a position hold) while steps 1 and 2 wait, so OFFBOARD/GUIDED holds; it
stops only once the vehicle is in its land mode or disarmed. It never returns with the vehicle armed, airborne,
in OFFBOARD/GUIDED and not streamed, unless the link is gone (the vehicle's failsafe is then in charge) or the
vehicle left OFFBOARD/GUIDED or its land mode for a mode brainpilot did not ask for (the pilot or a failsafe:
never fought; `LandingOutcome.left_for` names it).
Must not: encode MAVLink (the session's verbs do), clamp setpoints itself (the streamer's envelope does), or
decide whether to land at all (`gcs.flight.flight` does; signal_action=hold never gets here).
"""

from __future__ import annotations

import asyncio
import contextlib
import enum
import logging
import math
from dataclasses import dataclass

from gcs.core.types import Setpoint
from gcs.flight.safety import SafetyEnvelope
from gcs.flight.streamer import SetpointStreamer
from gcs.vehicle.session import LANDED_ON_GROUND, CommandError, LinkLostError, ModeRole, VehicleSession

log = logging.getLogger(__name__)


class LandingPath(enum.StrEnum):
    """Which step of the chain put the vehicle down (the summary's `landing`)."""

    LAND_COMMAND = "land_command"
    LAND_MODE = "land_mode"
    GCS_DESCENT = "gcs_descent"
    NONE = "none"  # not landed by brainpilot (hold, the link gone, the pilot took over, never airborne)


@dataclass(frozen=True, slots=True)
class LandingConfig:
    land_timeout_s: float = 90.0  # in the land mode: touchdown and disarm within this after the last progress_m down
    progress_m: float = 0.5  # a descent by this much in the land mode restarts the land_timeout_s wait
    descent_m_s: float = 0.6  # the GCS descent's vertical speed (PX4 MPC_LAND_SPEED 0.7, ArduCopter LAND_SPEED 0.5)
    lead_m: float = 1.0  # the descent's position setpoint leads the vehicle down by at most this
    rate_hz: float = 10.0  # descent setpoints submitted this often (the streamer sends at its own rate)
    ground_alt_m: float = 0.3  # "near the ground" (flight frame: above the take-off point) ...
    ground_vz_m_s: float = 0.15  # ... and vertical speed below this ...
    still_s: float = 2.0  # ... for this long counts as landed when no EXTENDED_SYS_STATE says so
    disarm_every_s: float = 2.0  # on the ground: ask to disarm this often until it is
    descent_margin_s: float = 30.0  # descent budget: altitude / speed + this (at least land_timeout_s)
    link_wait_s: float = 30.0  # a loss during the descent: wait this long for the link

    def __post_init__(self) -> None:
        for name in ("land_timeout_s", "progress_m", "descent_m_s", "lead_m", "rate_hz", "still_s", "disarm_every_s"):
            if not getattr(self, name) > 0:
                raise ValueError(f"{name} must be > 0, got {getattr(self, name)!r}")


@dataclass(slots=True)
class LandingOutcome:
    path: LandingPath
    disarmed: bool
    note: str = ""  # why it did not end disarmed (for the exit reason), '' when it did
    left_for: str | None = None  # the vehicle left `left_from`, armed, for this mode: the pilot took over
    left_from: str = ""  # the mode brainpilot had put it in (the land mode, or OFFBOARD/GUIDED for the descent)


class Lander:
    """Runs the landing chain once: `await Lander(session, streamer, envelope, config).land()`."""

    def __init__(
        self,
        session: VehicleSession,
        streamer: SetpointStreamer,
        envelope: SafetyEnvelope,
        config: LandingConfig | None = None,
    ) -> None:
        self.session = session
        self.streamer = streamer
        self.envelope = envelope
        self.config = config or LandingConfig()
        self._asked = LandingPath.NONE  # the last step that asked the vehicle to land

    async def land(self) -> LandingOutcome:
        """Put the armed vehicle down; the outcome names the path. A link that drops while a command is under
        way (a loaded machine, a radio fade) is waited for `link_wait_s`, then the chain starts again from
        what the vehicle is doing; if it stays gone, the vehicle's failsafe is in charge."""
        s, cfg = self.session, self.config
        for _ in range(3):
            try:
                return await self._chain()
            except LinkLostError as exc:
                log.warning("landing: %s; waiting up to %g s for the link", exc, cfg.link_wait_s)
                if not await s.wait_until(lambda: s.link_ok, cfg.link_wait_s):
                    break
                await s.next_heartbeat(3.0)
                if not s.armed:
                    return self._landed(self._asked)
        self.streamer.disable()
        return LandingOutcome(
            LandingPath.NONE, False, f"link lost while landing; vehicle left to its failsafe in {s.mode}"
        )

    async def _chain(self) -> LandingOutcome:
        s = self.session
        if s.in_mode(ModeRole.LAND):  # already landing (a restart after a link loss, the autopilot's failsafe)
            return await self._wait_disarmed(self._asked)
        self._asked = LandingPath.LAND_COMMAND
        land_mode = s.mode_name(ModeRole.LAND)
        try:
            await s.land_command()
            log.info("landing: LAND accepted, vehicle in %s", s.mode)
            return await self._wait_disarmed(LandingPath.LAND_COMMAND)
        except CommandError as exc:
            log.warning("landing: %s; falling back to a mode change to %s", exc, land_mode)
        if not s.armed:
            return self._landed(LandingPath.LAND_COMMAND)
        self._asked = LandingPath.LAND_MODE
        if await self._land_mode(land_mode):
            log.info("landing: vehicle in %s by a mode change (LAND failed)", s.mode)
            return await self._wait_disarmed(LandingPath.LAND_MODE)
        if not s.armed:
            return self._landed(LandingPath.LAND_MODE)
        return await self._descend()

    async def _land_mode(self, land_mode: str) -> bool:
        s = self.session
        try:
            await s.set_mode(land_mode, force=True)
            return True
        except CommandError as exc:
            if s.in_mode(ModeRole.LAND):
                return True
            if exc.result is not None:  # answered: the autopilot refuses the land mode
                log.warning("landing: %s", exc)
                return False
            log.warning("landing: %s; trying the SET_MODE message", exc)
        if await s.set_mode_by_message(land_mode):
            return True
        log.warning("landing: SET_MODE %s not confirmed in HEARTBEAT either (vehicle in %s)", land_mode, s.mode)
        return False

    async def _wait_disarmed(self, path: LandingPath) -> LandingOutcome:
        """In the land mode: the autopilot flies the descent, nothing to stream; wait for the disarm, up to
        `land_timeout_s` after the vehicle last descended by `progress_m` (a landing from high up, or a vehicle
        whose clock runs slower than ours, is waited for as long as it comes down). A link lost meanwhile is
        a LinkLostError (`land` waits for it), never a stale "still armed"."""
        s, cfg = self.session, self.config
        self.streamer.disable()
        land_mode = s.mode_name(ModeRole.LAND)
        loop = asyncio.get_running_loop()
        deadline = loop.time() + cfg.land_timeout_s
        lowest_m = -s.state.pos_ned_m[2]
        while s.armed and s.in_mode(ModeRole.LAND):
            alt_m = -s.state.pos_ned_m[2]
            if alt_m < lowest_m - cfg.progress_m:  # still coming down: the wait starts again from here
                lowest_m = alt_m
                deadline = loop.time() + cfg.land_timeout_s
            if loop.time() >= deadline:
                break
            await asyncio.sleep(0.05)  # the session's wait_until poll
        if not s.link_ok:
            raise LinkLostError(f"waiting for the disarm in {land_mode}: link lost")
        if s.armed and not s.in_mode(ModeRole.LAND):  # brainpilot asked for nothing else: the pilot, never fought
            return LandingOutcome(
                LandingPath.NONE,
                False,
                f"vehicle left {land_mode} for {s.mode} while landing",
                left_for=s.mode,
                left_from=land_mode,
            )
        if s.armed:
            return LandingOutcome(
                path,
                False,
                f"vehicle still armed in {land_mode}, {-s.state.pos_ned_m[2]:.1f} m up, not descending for "
                f"{cfg.land_timeout_s:g} s",
            )
        return self._landed(path)

    def _landed(self, path: LandingPath) -> LandingOutcome:
        self.streamer.disable()
        log.info("landing: landed and disarmed (%s)", path.value)
        return LandingOutcome(path, True)

    # ---- the GCS descent --------------------------------------------------------------------------------------
    async def _descend(self) -> LandingOutcome:
        s, cfg = self.session, self.config
        offboard = s.mode_name(ModeRole.OFFBOARD)
        path = self._asked = LandingPath.GCS_DESCENT
        if not s.in_mode(ModeRole.OFFBOARD):
            self.streamer.disable()
            return LandingOutcome(
                LandingPath.NONE,
                False,
                f"LAND and the mode change to {s.mode_name('land')} failed and the vehicle is in {s.mode}, "
                f"not {offboard}: a descent by setpoints is impossible; the autopilot is in charge",
            )
        loop = asyncio.get_running_loop()
        st = s.state
        x0, y0, d = st.pos_ned_m
        yaw = st.yaw_rad
        ref_d = d
        budget_s = max(cfg.land_timeout_s, max(0.0, -d) / cfg.descent_m_s + cfg.descent_margin_s)
        log.warning(
            "landing: LAND and the mode change to %s both failed: GCS descent at %.1f m/s from %.1f m, holding "
            "(%.1f, %.1f)",
            s.mode_name("land"),
            cfg.descent_m_s,
            -d,
            x0,
            y0,
        )
        self.envelope.landing = True
        self.streamer.enable()
        t0 = last = loop.time()
        still_since: float | None = None
        next_disarm = -math.inf
        dt = 1.0 / cfg.rate_hz
        try:
            while True:
                now = loop.time()
                if not s.armed:
                    return self._landed(path)
                if not s.link_ok:
                    if not await s.wait_until(lambda: s.link_ok, cfg.link_wait_s):
                        return LandingOutcome(
                            LandingPath.NONE,
                            False,
                            f"link lost during the GCS descent; vehicle left to its failsafe in {s.mode}",
                        )
                    await s.next_heartbeat(3.0)
                    last = loop.time()
                    continue
                if s.in_mode(ModeRole.LAND):  # a late land command or mode change took effect after all
                    log.info("landing: vehicle entered %s during the GCS descent", s.mode)
                    return await self._wait_disarmed(LandingPath.LAND_MODE)
                if not s.in_mode(ModeRole.OFFBOARD):
                    self.streamer.disable()
                    return LandingOutcome(
                        LandingPath.NONE,
                        False,
                        f"vehicle left {offboard} during the GCS descent (now {s.mode}): not fought",
                        left_for=s.mode if s.armed else None,
                        left_from=offboard,
                    )
                if now - t0 > budget_s:
                    return await self._give_up(budget_s)
                st = s.state
                vd = st.vel_ned_m_s[2]
                ground = st.landed_state == LANDED_ON_GROUND
                if -st.pos_ned_m[2] < cfg.ground_alt_m and abs(vd) < cfg.ground_vz_m_s:
                    still_since = now if still_since is None else still_since
                    ground = ground or now - still_since >= cfg.still_s
                else:
                    still_since = None
                ref_d = min(ref_d + cfg.descent_m_s * (now - last), st.pos_ned_m[2] + cfg.lead_m)
                last = now
                self.streamer.submit(
                    Setpoint(
                        t_s=now,
                        pos_ned_m=(x0, y0, ref_d),
                        vel_ned_m_s=(0.0, 0.0, 0.0 if ground else cfg.descent_m_s),
                        yaw_rad=yaw,
                    )
                )
                if ground and now >= next_disarm:
                    next_disarm = now + cfg.disarm_every_s
                    log.info(
                        "landing: on the ground (%s): disarming",
                        "landed state" if st.landed_state == LANDED_ON_GROUND else "still",
                    )
                    with contextlib.suppress(CommandError):
                        await s.disarm()
                    continue
                await asyncio.sleep(dt)
        finally:
            self.envelope.landing = False

    async def _give_up(self, budget_s: float) -> LandingOutcome:
        """The descent did not reach the ground in its budget: hold in the autopilot's own hold mode (not left in
        OFFBOARD/GUIDED unstreamed); if even that fails the stream keeps holding until the flight ends."""
        s = self.session
        self.streamer.hold_position()
        note = f"GCS descent did not reach the ground in {budget_s:.0f} s"
        with contextlib.suppress(CommandError, LinkLostError):
            await s.hold()
            self.streamer.disable()
            return LandingOutcome(LandingPath.NONE, False, f"{note}; vehicle holding in {s.mode}")
        return LandingOutcome(LandingPath.NONE, False, f"{note}; still streaming a hold in {s.mode}")
