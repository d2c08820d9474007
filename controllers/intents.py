"""What BCI commands mean in flight: the default vocabulary mapped onto velocity intents, and `BrainPilot`,
the pure integrator that turns a stream of discrete commands into a velocity command every tick.

Semantics (all rates configurable in `IntentConfig`):
- forward: cruise at `cruise_speed_m_s` along the pilot's heading;
- left / right: turn the heading at `turn_rate_rad_s` while moving forward at cruise speed;
- up / down: climb / descend at `climb_rate_m_s`, horizontal motion unchanged;
- hover (and land, which is a GCS mode, not a setpoint): stop, decelerating at `accel_m_s2`;
- yaw_left / yaw_right (optional): turn on the spot (speed goes to 0 while the heading turns).
A command acts for `hold_s` after it arrives (a decoder emits one per period); after that the pilot cruises
straight at its current heading (`idle`), and with no command for `stop_after_s` it hovers. A command is new
when its `t_s` differs from the previous one (the GCS may hand the same fresh command over several ticks).
`BrainPilot.preview` predicts where the pilot's commands take the vehicle over a short horizon (the acting
command runs out its hold, then the idle intent; the vehicle follows the commanded velocity with a first-order
lag), for the arbiter that judges the brain's command by where it leads (`controllers.arbiter.SwitchJudge`).
Pure: no clock, no I/O; time advances only through `dt_s`.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, replace

from controllers.fuzzy_pid import VelocityCommand
from gcs.core.angles import wrap_pi
from gcs.core.types import BciCommand, Intent, Vec3

PREVIEW_STEP_S = 0.25  # the preview's integration step


@dataclass(frozen=True, slots=True)
class Preview:
    """Where the brain's commands lead: the vehicle's position, velocity and the pilot's heading at the horizon."""

    pos_ned_m: Vec3
    vel_ned_m_s: Vec3
    heading_rad: float


TURNS = {Intent.LEFT: -1.0, Intent.RIGHT: 1.0, Intent.YAW_LEFT: -1.0, Intent.YAW_RIGHT: 1.0}


@dataclass(frozen=True, slots=True)
class IntentConfig:
    cruise_speed_m_s: float = 3.0
    turn_rate_rad_s: float = math.radians(10.0)
    climb_rate_m_s: float = 0.5
    accel_m_s2: float = 1.0  # how fast the commanded speed changes
    hold_s: float = 1.0  # how long one command acts
    idle: Intent = Intent.FORWARD  # what the pilot does when no command acts
    stop_after_s: float = 5.0  # no command at all for this long: hover

    def __post_init__(self) -> None:
        for name in ("cruise_speed_m_s", "turn_rate_rad_s", "climb_rate_m_s", "accel_m_s2", "hold_s", "stop_after_s"):
            v = getattr(self, name)
            if not (math.isfinite(v) and v >= 0):
                raise ValueError(f"intent {name} must be a non-negative number, got {v!r}")


@dataclass(frozen=True, slots=True)
class BrainPilotState:
    heading_rad: float = 0.0  # NED, 0 = north, + = clockwise
    speed_m_s: float = 0.0  # commanded horizontal speed
    intent: Intent = Intent.HOVER  # the intent acting now
    command_age_s: float = math.inf  # time since the acting command arrived
    last_command_t_s: float | None = None
    commands: int = 0  # distinct commands received


class BrainPilot:
    """`step(state, bci, dt_s) -> (state, VelocityCommand, diagnostics)`: brain control without an assistant."""

    def __init__(self, config: IntentConfig = IntentConfig()) -> None:
        self.config = config

    def initial_state(self, heading_rad: float = 0.0, speed_m_s: float = 0.0) -> BrainPilotState:
        return BrainPilotState(heading_rad=wrap_pi(heading_rad), speed_m_s=max(0.0, speed_m_s))

    def reseed(self, state: BrainPilotState, heading_rad: float, speed_m_s: float) -> BrainPilotState:
        """Bumpless hand-over to the brain: continue from the vehicle's current heading and speed."""
        return replace(
            state,
            heading_rad=wrap_pi(heading_rad),
            speed_m_s=max(0.0, min(speed_m_s, 2 * self.config.cruise_speed_m_s)),
        )

    def acting_intent(self, state: BrainPilotState) -> Intent:
        cfg = self.config
        if state.command_age_s <= cfg.hold_s:
            return state.intent
        if state.command_age_s > cfg.stop_after_s:
            return Intent.HOVER
        return cfg.idle

    def step(
        self, state: BrainPilotState, bci: BciCommand | None, dt_s: float
    ) -> tuple[BrainPilotState, VelocityCommand, dict]:
        cfg = self.config
        if bci is not None and bci.t_s != state.last_command_t_s:
            state = replace(
                state, intent=bci.intent, command_age_s=0.0, last_command_t_s=bci.t_s, commands=state.commands + 1
            )
        intent = self.acting_intent(state)
        turn = TURNS.get(intent, 0.0) * cfg.turn_rate_rad_s
        if intent in (Intent.HOVER, Intent.LAND, Intent.YAW_LEFT, Intent.YAW_RIGHT):
            target_speed = 0.0
        elif intent in (Intent.UP, Intent.DOWN):
            target_speed = state.speed_m_s if state.speed_m_s > 0 else cfg.cruise_speed_m_s
        else:
            target_speed = cfg.cruise_speed_m_s
        dv = target_speed - state.speed_m_s
        step_v = cfg.accel_m_s2 * dt_s
        speed = state.speed_m_s + max(-step_v, min(step_v, dv))
        heading = wrap_pi(state.heading_rad + turn * dt_s)
        climb = {Intent.UP: -cfg.climb_rate_m_s, Intent.DOWN: cfg.climb_rate_m_s}.get(intent, 0.0)
        new = replace(state, heading_rad=heading, speed_m_s=speed, command_age_s=state.command_age_s + dt_s)
        c, s = math.cos(heading), math.sin(heading)
        a_t = (speed - state.speed_m_s) / dt_s if dt_s > 0 else 0.0
        a_n = speed * turn  # centripetal, to the right for a right turn
        acc = (a_t * c - a_n * s, a_t * s + a_n * c, 0.0)
        cmd = VelocityCommand((speed * c, speed * s, climb), acc, heading, turn)
        return new, cmd, {"intent": intent.value, "heading_rad": heading, "speed_m_s": speed}

    def preview(
        self,
        state: BrainPilotState,
        pos_ned_m: Vec3,
        vel_ned_m_s: Vec3,
        horizon_s: float,
        response_tau_s: float = 0.4,
        step_s: float = PREVIEW_STEP_S,
    ) -> Preview:
        """The vehicle `horizon_s` ahead if the pilot (in `state`, after this tick's command) flies on without
        a new command: its velocity follows the pilot's command with time constant `response_tau_s`."""
        if not (horizon_s >= 0 and response_tau_s >= 0 and step_s > 0):
            raise ValueError(
                f"preview needs horizon_s >= 0, response_tau_s >= 0, step_s > 0, got {horizon_s!r}, "
                f"{response_tau_s!r}, {step_s!r}"
            )
        n = math.ceil(horizon_s / step_s - 1e-9)
        pn, pe, pd = pos_ned_m
        vn, ve, vd = vel_ned_m_s
        for k in range(n):
            dt = min(step_s, horizon_s - k * step_s)
            state, cmd, _ = self.step(state, None, dt)
            a = 1.0 if response_tau_s <= 0 else 1.0 - math.exp(-dt / response_tau_s)
            cn, ce, cd = cmd.vel_ned_m_s
            # position: trapezoidal in the velocity over the step
            wn, we, wd = vn + a * (cn - vn), ve + a * (ce - ve), vd + a * (cd - vd)
            pn, pe, pd = pn + 0.5 * (vn + wn) * dt, pe + 0.5 * (ve + we) * dt, pd + 0.5 * (vd + wd) * dt
            vn, ve, vd = wn, we, wd
        return Preview((pn, pe, pd), (vn, ve, vd), state.heading_rad)
