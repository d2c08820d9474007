"""The control law the GCS flight loop calls once per tick, for every control mode.

`ControlLaw(mode, config, track).step(state, ref, pos, vel, yaw, bci, dt_s) -> (state, ControlOutput)`:
- `autopilot`: the reference position + velocity feed-forward (the autopilot's own position loop flies);
- `auto`: the fuzzy-PID outer loop (velocity + acceleration feed-forward, position fields unset);
- `fixed`: the same loop with fixed gains (the comparison for `auto`);
- `brain`: `BrainPilot` alone, no assistant;
- `shared`: the paper's switching between `BrainPilot` and the fuzzy PID (`SwitchingArbiter`), with
  bumpless hand-over both ways (the PID's integrators and the pilot's heading/speed are reseeded); with
  `switching.judge = predicted` the arbiter also sees the status `horizon_s` ahead under the brain's command
  (`BrainPilot.preview`, projected on the track), and with `switching.handover_ramp_s > 0` the two commands
  are mixed (alpha * brain + (1 - alpha) * assistant) while alpha ramps; with `switching.adapt = reliability`
  each new BCI command is judged by where it leads (`controllers.reliability.OperatorReliability`) and the
  arbiter's threshold, release and assistant dwell follow the operator's estimated reliability;
- `blend`: alpha * brain + (1 - alpha) * assistant (`BlendArbiter`).
`bci` is the GCS's hygiene-filtered command: None = no fresh command this tick; a command handed over on
several ticks counts once (by its t_s). `fence_margin_m` is the distance inside the GCS's geofence (its safety
envelope's, the one fence) for the arbiters' fence score; without it no fence is scored. The output speed is
always within the configured limits. Pure:
no I/O, no clock; the GCS turns `ControlOutput` into a `gcs.core.types.Setpoint` and stamps authority times.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field, replace
from typing import Any

from controllers.arbiter import (
    ArbiterState,
    BlendArbiter,
    BlendConfig,
    FlightStatus,
    SwitchAdapt,
    SwitchingArbiter,
    SwitchingConfig,
    SwitchJudge,
    blend,
    score_status,
)
from controllers.fuzzy_pid import (
    FixedPositionController,
    FuzzyPositionController,
    PositionControllerConfig,
    PositionControllerState,
    VelocityCommand,
    limit_velocity,
)
from controllers.intents import BrainPilot, BrainPilotState, IntentConfig
from controllers.reliability import Evidence, Judgement, OperatorReliability, ReliabilityState
from controllers.trajectory import Reference
from gcs.core.angles import wrap_pi
from gcs.core.types import Authority, AuthorityHolder, BciCommand, ControlMode, Intent, Vec3

MODES = tuple(ControlMode)
# switching.reliability.evidence = agrees: the commands an operator's command is compared with
AGREE_INTENTS = (Intent.FORWARD, Intent.LEFT, Intent.RIGHT, Intent.UP, Intent.DOWN, Intent.HOVER)


@dataclass(frozen=True, slots=True)
class ControlConfig:
    position: PositionControllerConfig = PositionControllerConfig()
    intents: IntentConfig = IntentConfig()
    switching: SwitchingConfig = SwitchingConfig()
    blending: BlendConfig = BlendConfig()
    max_speed_xy_m_s: float = 8.0
    max_speed_z_m_s: float = 2.0
    blend_heading_follow_s: float = 2.0  # blend: the pilot's heading relaxes to the vehicle's


@dataclass(frozen=True, slots=True)
class ControlOutput:
    """Setpoint fields (None = not controlled), who had authority, and what the controllers saw."""

    pos_ned_m: Vec3 | None
    vel_ned_m_s: Vec3 | None
    acc_ned_m_s2: Vec3 | None
    yaw_rad: float | None
    yaw_rate_rad_s: float | None
    authority: Authority
    diagnostics: dict[str, Any] = field(default_factory=dict)


@dataclass(frozen=True, slots=True)
class ControlLawState:
    t_s: float = 0.0
    assistant: PositionControllerState = PositionControllerState()
    brain: BrainPilotState = BrainPilotState()
    arbiter: ArbiterState = ArbiterState()
    applied_vel_ned_m_s: Vec3 = (0.0, 0.0, 0.0)
    bci_confidence: float = 0.0
    track_s_m: float | None = None
    started: bool = False
    reliability: ReliabilityState = ReliabilityState()  # switching.adapt = reliability


def _heading_of(vel: Vec3, yaw_rad: float) -> float:
    return math.atan2(vel[1], vel[0]) if math.hypot(vel[0], vel[1]) > 0.5 else yaw_rad


class ControlLaw:
    """One object per flight; `step` is pure (state in, state out)."""

    def __init__(self, mode: ControlMode | str, config: ControlConfig = ControlConfig(), track: Any = None) -> None:
        if mode not in MODES:
            raise ValueError(f"unknown control mode {mode!r} (known: {', '.join(MODES)})")
        self.mode = ControlMode(mode)
        self.config = config
        self.track = track
        cls = FixedPositionController if self.mode is ControlMode.FIXED else FuzzyPositionController
        self.assistant = cls(config.position)
        self.pilot = BrainPilot(config.intents)
        self.switching = SwitchingArbiter(config.switching)
        self.reliability = OperatorReliability(config.switching.reliability)
        self.blending = BlendArbiter(config.blending)

    def initial_state(self, yaw_rad: float = 0.0) -> ControlLawState:
        arb = self.blending.initial_state() if self.mode is ControlMode.BLEND else self.switching.initial_state()
        if self.mode is ControlMode.BRAIN:
            arb = replace(arb, holder=AuthorityHolder.BRAIN, alpha=1.0)
        return ControlLawState(
            assistant=self.assistant.initial_state(), brain=self.pilot.initial_state(heading_rad=yaw_rad), arbiter=arb
        )

    def status(
        self, state: ControlLawState, ref: Reference, pos: Vec3, vel: Vec3, fence_margin_m: float | None
    ) -> tuple[FlightStatus, float | None]:
        """The flight status the arbiters judge (and the track position, for the next hint)."""
        s_m = None
        if self.track is not None and getattr(self.track, "length_m", 0.0) > 0:
            hint = state.track_s_m if state.track_s_m is not None else ref.s_m
            pr = self.track.project(pos, hint_s_m=hint)
            xt, alt, s_m = pr.cross_track_m, pr.altitude_error_m, pr.s_m
            along = pr.s_m - ref.s_m
        else:  # no track: errors in the reference's own frame
            dn, de = pos[0] - ref.pos_ned_m[0], pos[1] - ref.pos_ned_m[1]
            c, s = math.cos(ref.yaw_rad), math.sin(ref.yaw_rad)
            xt, along = -s * dn + c * de, c * dn + s * de
            alt = -(pos[2] - ref.pos_ned_m[2])
        if fence_margin_m is None:  # no fence known: the GCS passes its safety envelope's margin
            fence_margin_m = math.inf
        speed = math.hypot(vel[0], vel[1])
        path_heading = self.track.heading_at(s_m) if s_m is not None else ref.yaw_rad
        herr = wrap_pi(math.atan2(vel[1], vel[0]) - path_heading) if speed > 0.5 else 0.0
        age = state.brain.command_age_s
        return FlightStatus(xt, alt, along, speed, herr, fence_margin_m, state.bci_confidence, age), s_m

    def step(
        self,
        state: ControlLawState,
        ref: Reference,
        pos_ned_m: Vec3,
        vel_ned_m_s: Vec3,
        yaw_rad: float,
        bci: BciCommand | None,
        dt_s: float,
        fence_margin_m: float | None = None,
    ) -> tuple[ControlLawState, ControlOutput]:
        if not dt_s > 0:
            raise ValueError(f"control dt_s must be > 0, got {dt_s!r}")
        cfg = self.config
        mode = self.mode
        t = state.t_s + dt_s
        if not state.started:
            state = replace(
                state,
                started=True,
                brain=self.pilot.reseed(
                    state.brain, _heading_of(vel_ned_m_s, yaw_rad), math.hypot(vel_ned_m_s[0], vel_ned_m_s[1])
                ),
            )
        if bci is not None and bci.t_s != state.brain.last_command_t_s:
            state = replace(state, bci_confidence=float(bci.confidence))
        diag: dict[str, Any] = {"mode": mode}

        if mode is ControlMode.AUTOPILOT:
            auth = Authority(t, 0.0, AuthorityHolder.ASSISTANT, 0.0, "autopilot position loop")
            vel = limit_velocity(ref.vel_ned_m_s, cfg.max_speed_xy_m_s, cfg.max_speed_z_m_s)
            new = replace(state, t_s=t, applied_vel_ned_m_s=vel)
            return new, ControlOutput(ref.pos_ned_m, vel, None, ref.yaw_rad, None, auth, diag)

        if mode in (ControlMode.AUTO, ControlMode.FIXED):
            a_state, cmd, a_diag = self.assistant.step(state.assistant, ref, pos_ned_m, vel_ned_m_s, dt_s)
            diag[AuthorityHolder.ASSISTANT] = a_diag
            auth = Authority(t, 0.0, AuthorityHolder.ASSISTANT, 0.0, f"{self.assistant.name} PID")
            return self._out(replace(state, t_s=t, assistant=a_state), cmd, auth, diag)

        if mode is ControlMode.BRAIN:
            b_state, cmd, b_diag = self.pilot.step(state.brain, bci, dt_s)
            diag["brain"] = b_diag
            auth = Authority(t, 1.0, AuthorityHolder.BRAIN, 0.0, "brain only")
            return self._out(replace(state, t_s=t, brain=b_state), cmd, auth, diag)

        status, s_m = self.status(state, ref, pos_ned_m, vel_ned_m_s, fence_margin_m)
        # the status sees the command arriving now
        if bci is not None and bci.t_s != state.brain.last_command_t_s:
            status = replace(status, bci_age_s=0.0)
        diag["status"] = status
        heading = _heading_of(vel_ned_m_s, yaw_rad)
        speed = math.hypot(vel_ned_m_s[0], vel_ned_m_s[1])

        if mode is ControlMode.SHARED:
            sw = cfg.switching
            adapting = sw.adapt is SwitchAdapt.RELIABILITY
            predicted = None
            if sw.judge is SwitchJudge.PREDICTED or adapting:
                predicted = self.predicted_status(state, status, ref, pos_ned_m, vel_ned_m_s, bci, dt_s, s_m)
                diag["predicted_status"] = predicted
            rel, scales = state.reliability, None
            if adapting and predicted is not None:
                judgement = None
                if bci is not None and bci.t_s != state.brain.last_command_t_s:  # a new command: where it leads
                    best = math.nan
                    if sw.reliability.evidence is Evidence.AGREES:  # and where the vocabulary's others would
                        best = min(
                            score_status(
                                self.predicted_status(
                                    state, status, ref, pos_ned_m, vel_ned_m_s, replace(bci, intent=i), dt_s, s_m
                                ),
                                sw.score,
                            )[0]
                            for i in AGREE_INTENTS
                        )
                    judgement = Judgement(
                        bci.t_s,
                        score_status(predicted, sw.score)[0],
                        score_status(status, sw.score)[0],
                        sw.threshold,
                        best,
                    )
                rel = self.reliability.step(rel, dt_s, judgement)
                scales = self.reliability.scales(rel)
            arb, auth = self.switching.step(state.arbiter, status, dt_s, predicted, scales)
            if adapting:
                auth.extra.update(reliability=rel.estimate, adaptation=self.reliability.adaptation(rel))
            a_state, b_state = state.assistant, state.brain
            if arb.holder == AuthorityHolder.ASSISTANT:
                if auth.extra.get("switched"):
                    a_state = self.assistant.reseed(a_state, state.applied_vel_ned_m_s, ref, pos_ned_m, vel_ned_m_s)
                # keep the pilot's heading on the vehicle's, so handing back is bumpless
                b_state = self.pilot.reseed(b_state, heading, speed)
            elif auth.extra.get("switched"):
                b_state = self.pilot.reseed(b_state, heading, speed)
            b_state, b_cmd, b_diag = self.pilot.step(b_state, bci, dt_s)
            a_state, a_cmd, a_diag = self.assistant.step(a_state, ref, pos_ned_m, vel_ned_m_s, dt_s)
            if arb.alpha >= 1.0:
                cmd = b_cmd
            elif arb.alpha <= 0.0:
                cmd = a_cmd
            else:  # a hand-over ramp (switching.handover_ramp_s): mix the two while alpha moves
                cmd = self._mix(arb.alpha, b_cmd, a_cmd, yaw_rad)
            diag.update(brain=b_diag, assistant=a_diag)
            new = replace(state, t_s=t, assistant=a_state, brain=b_state, arbiter=arb, track_s_m=s_m, reliability=rel)
            return self._out(new, cmd, auth, diag)

        # blend
        arb, auth = self.blending.step(state.arbiter, status, dt_s)
        alpha = arb.alpha
        b_state = state.brain
        follow = min(1.0, (1.0 - alpha) * dt_s / max(cfg.blend_heading_follow_s, 1e-9))
        b_state = replace(
            b_state, heading_rad=wrap_pi(b_state.heading_rad + follow * wrap_pi(heading - b_state.heading_rad))
        )
        b_state, b_cmd, b_diag = self.pilot.step(b_state, bci, dt_s)
        a_state, a_cmd, a_diag = self.assistant.step(state.assistant, ref, pos_ned_m, vel_ned_m_s, dt_s)
        cmd = self._mix(alpha, b_cmd, a_cmd, yaw_rad)
        diag.update(brain=b_diag, assistant=a_diag, alpha=alpha)
        new = replace(state, t_s=t, assistant=a_state, brain=b_state, arbiter=arb, track_s_m=s_m)
        return self._out(new, cmd, auth, diag)

    @staticmethod
    def _mix(alpha: float, b_cmd: VelocityCommand, a_cmd: VelocityCommand, yaw_rad: float) -> VelocityCommand:
        """alpha * brain + (1 - alpha) * assistant (velocity and acceleration; yaw along the mixed velocity)."""
        vel = blend(alpha, b_cmd.vel_ned_m_s, a_cmd.vel_ned_m_s)
        acc = blend(alpha, b_cmd.acc_ned_m_s2 or (0.0, 0.0, 0.0), a_cmd.acc_ned_m_s2 or (0.0, 0.0, 0.0))
        yaw = _heading_of(vel, a_cmd.yaw_rad if a_cmd.yaw_rad is not None else yaw_rad) if alpha > 0 else a_cmd.yaw_rad
        return VelocityCommand(vel, acc, yaw, None if alpha > 0 else a_cmd.yaw_rate_rad_s)

    def predicted_status(
        self,
        state: ControlLawState,
        status: FlightStatus,
        ref: Reference,
        pos_ned_m: Vec3,
        vel_ned_m_s: Vec3,
        bci: BciCommand | None,
        dt_s: float,
        s_m: float | None,
    ) -> FlightStatus:
        """`status` with the cross-track, altitude and heading errors the brain's command leads to in
        `switching.horizon_s` (the pilot as it would fly from this tick: reseeded onto the vehicle's course
        while the assistant holds; the along-track, speed, fence and stream parts stay the current ones)."""
        sw = self.config.switching
        b_state = state.brain
        if state.arbiter.holder != AuthorityHolder.BRAIN:
            b_state = self.pilot.reseed(
                b_state, _heading_of(vel_ned_m_s, b_state.heading_rad), math.hypot(vel_ned_m_s[0], vel_ned_m_s[1])
            )
        b_state, _, _ = self.pilot.step(b_state, bci, dt_s)
        pv = self.pilot.preview(b_state, pos_ned_m, vel_ned_m_s, sw.horizon_s, sw.response_tau_s)
        p = pv.pos_ned_m
        if s_m is not None:
            pr = self.track.project(p, hint_s_m=s_m)
            xt, alt, path_heading = pr.cross_track_m, pr.altitude_error_m, self.track.heading_at(pr.s_m)
        else:  # no track: the reference's own frame, as `status`
            dn, de = p[0] - ref.pos_ned_m[0], p[1] - ref.pos_ned_m[1]
            c, s = math.cos(ref.yaw_rad), math.sin(ref.yaw_rad)
            xt, alt, path_heading = -s * dn + c * de, -(p[2] - ref.pos_ned_m[2]), ref.yaw_rad
        v = pv.vel_ned_m_s
        herr = wrap_pi(math.atan2(v[1], v[0]) - path_heading) if math.hypot(v[0], v[1]) > 0.5 else 0.0
        return replace(status, cross_track_m=xt, altitude_error_m=alt, heading_error_rad=herr)

    def _out(
        self, state: ControlLawState, cmd: VelocityCommand, auth: Authority, diag: dict
    ) -> tuple[ControlLawState, ControlOutput]:
        cfg = self.config
        vel = limit_velocity(cmd.vel_ned_m_s, cfg.max_speed_xy_m_s, cfg.max_speed_z_m_s)
        state = replace(state, applied_vel_ned_m_s=vel)
        return state, ControlOutput(None, vel, cmd.acc_ned_m_s2, cmd.yaw_rad, cmd.yaw_rate_rad_s, auth, diag)
