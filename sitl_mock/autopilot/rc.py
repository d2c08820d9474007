"""The mock's simulated RC transmitter: the safety pilot's mode switch and sticks, as the RC receiver reports them.

Owns: `RcTransmitter` — eight PWM channels (1 roll, 2 pitch, 3 throttle, 4 yaw: ArduPilot's default RCMAP and
PX4's RC_MAP_* in the mock; the mode switch on RC_MAP_FLTMODE (PX4) / FLTMODE_CH (ArduCopter), 5 by
default), the mode switch (both firmwares act when the switch *moves* to another position, not on its
level, so a GCS's mode change stands until the pilot moves the switch; PX4 COM_FLTMODE1..6 and ArduCopter
FLTMODE1..6 name the mode of each of the six positions), PX4's stick override (COM_RC_OVERRIDE bit 1 in
OFFBOARD, bit 0 in the AUTO modes: a stick moved beyond COM_RC_STICK_OV % switches to Position with
"Pilot took over using sticks"), the pilot flying with the sticks in a pilot mode (PX4 POSCTL; ArduCopter
LOITER, POSHOLD, ALT_HOLD, STABILIZE: a velocity from the stick deflection, the hold point re-anchored
when they are centred again), a script of timed actions (`parse_rc_script`, `brainpilot sim --rc-script`),
and what RC_CHANNELS reports. The transmitter is off until something uses it: then it stays on and
RC_CHANNELS is streamed (a mock without one behaves, and sends, exactly as before).
Must not: talk MAVLink, read a clock (every input carries the vehicle time), or change modes other than
through `ap.request_mode` (a pilot's mode change is the user's intention, as on the real ones).

Simplifications: no RC loss failsafe, no arming by sticks, no trims or reversed channels; PX4 maps the
switch into six equal bands of 1000-2000 us, ArduCopter into its own bands (RC_Channel::read_6pos_switch).
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import TYPE_CHECKING

from sitl_mock.autopilot.ardupilot_modes import BY_NUMBER as AP_BY_NUMBER
from sitl_mock.autopilot.px4_modes import Px4Mode
from sitl_mock.autopilot.shared import NAN, SEV_INFO, SEV_WARNING
from sitl_mock.control import Target
from sitl_mock.params import Personality

if TYPE_CHECKING:
    from sitl_mock.autopilot.core import MockAutopilot

CHANNELS = 8
ROLL, PITCH, THROTTLE, YAW = 0, 1, 2, 3  # channel indices (1..4)
PWM_MIN, PWM_MID, PWM_MAX = 1000, 1500, 2000
#: a PWM inside position N (1..6) for both firmwares' bands
SWITCH_PWM = (1100, 1295, 1425, 1555, 1700, 1900)
_AP_BANDS = (1230, 1360, 1490, 1620, 1749)  # ArduCopter's 6-position switch edges (us)
DEADBAND = 0.05  # stick fraction ignored around the centre
PILOT_XY_M_S = 5.0  # full stick, horizontal
PILOT_UP_M_S = 2.5
PILOT_DOWN_M_S = 1.5

#: PX4 COM_FLTMODEn values -> mode (commander's flight mode slots)
PX4_SLOT_MODES: dict[int, str] = {
    0: Px4Mode.MANUAL,
    1: Px4Mode.ALTCTL,
    2: Px4Mode.POSCTL,
    3: Px4Mode.AUTO_MISSION,
    4: Px4Mode.AUTO_LOITER,
    5: Px4Mode.AUTO_RTL,
    6: Px4Mode.ACRO,
    7: Px4Mode.OFFBOARD,
    8: Px4Mode.STABILIZED,
    10: Px4Mode.AUTO_TAKEOFF,
    11: Px4Mode.AUTO_LAND,
    12: Px4Mode.AUTO_FOLLOW_TARGET,
    13: Px4Mode.AUTO_PRECLAND,
}
PX4_PILOT_MODES = frozenset({Px4Mode.POSCTL})
PX4_AUTO_MODES = frozenset(
    {Px4Mode.AUTO_LOITER, Px4Mode.AUTO_RTL, Px4Mode.AUTO_LAND, Px4Mode.AUTO_TAKEOFF, Px4Mode.AUTO_MISSION}
)
AP_PILOT_MODES = frozenset({"LOITER", "POSHOLD", "ALT_HOLD", "STABILIZE"})
OVERRIDE_AUTO, OVERRIDE_OFFBOARD = 1, 2  # COM_RC_OVERRIDE bits


@dataclass(frozen=True, slots=True)
class RcAction:
    """One scripted action at vehicle time `t_s` (seconds since boot)."""

    t_s: float
    kind: str  # "switch" (value: position 1..6), "mode" (value: a mode name), "sticks" (value: 4 floats), "center"
    value: object = None


def parse_rc_script(text: str) -> list[RcAction]:
    """`T:ACTION,...` -> actions sorted by time. ACTION: `switch=N` (position 1-6), `mode=NAME` (the position
    whose FLTMODE slot holds NAME), `sticks=ROLL/PITCH/THROTTLE/YAW` (-1..1 each, 0 centred; throttle +1
    climbs), `center`. ValueError with the offending item."""
    out: list[RcAction] = []
    for item in (p.strip() for p in text.split(",")):
        if not item:
            continue
        t_text, sep, action = item.partition(":")
        try:
            t = float(t_text)
        except ValueError:
            t = math.nan
        if not sep or not math.isfinite(t) or t < 0:
            raise ValueError(f"{item!r}: expected T:ACTION with T >= 0 seconds")
        name, _, arg = action.strip().partition("=")
        name = name.strip().lower()
        if name == "switch":
            if arg.strip() not in {"1", "2", "3", "4", "5", "6"}:
                raise ValueError(f"{item!r}: switch=N needs a position 1..6")
            out.append(RcAction(t, "switch", int(arg)))
        elif name == "mode" and arg.strip():
            out.append(RcAction(t, "mode", arg.strip().upper()))
        elif name == "sticks":
            parts = arg.split("/")
            try:
                values = tuple(float(v) for v in parts)
            except ValueError:
                values = ()
            if len(values) != 4 or not all(math.isfinite(v) and -1.0 <= v <= 1.0 for v in values):
                raise ValueError(f"{item!r}: sticks=ROLL/PITCH/THROTTLE/YAW needs four numbers in -1..1")
            out.append(RcAction(t, "sticks", values))
        elif name == "center" and not arg:
            out.append(RcAction(t, "center"))
        else:
            raise ValueError(f"{item!r}: unknown action (switch=N, mode=NAME, sticks=R/P/T/Y, center)")
    return sorted(out, key=lambda a: a.t_s)


def _stick_pwm(v: float) -> int:
    return round(PWM_MID + 500.0 * max(-1.0, min(1.0, float(v))))


class RcTransmitter:
    """The safety pilot's transmitter bound to one autopilot. Off until used (`connect`, any input)."""

    def __init__(self, ap: MockAutopilot) -> None:
        self.ap = ap
        self.connected = False
        self.pwm = [PWM_MID] * CHANNELS
        self.pwm[self._switch_index()] = SWITCH_PWM[5]  # position 6 (PX4: unassigned in the mock's slots)
        self._last_position: int | None = None  # the switch position last acted on
        self._pending: list[RcAction] = []
        self._flying = False  # the sticks flew the vehicle at the last logic step
        self.mode_changes = 0  # mode changes the transmitter caused (switch or override)

    # ------------------------------------------------------------------------------------- inputs
    def connect(self, position: int | None = None) -> None:
        """The transmitter is on (its current switch position is taken as is: no mode change)."""
        if position is not None:
            self.pwm[self._switch_index()] = SWITCH_PWM[self._check_position(position)]
        if not self.connected:
            self.connected = True
            self._last_position = self.position

    def set_mode_switch(self, position: int) -> None:
        """Move the mode switch to position 1..6; the autopilot acts at its next logic step."""
        self.connect()
        self.pwm[self._switch_index()] = SWITCH_PWM[self._check_position(position)]

    def select_mode(self, mode: str) -> int:
        """Move the switch to the position whose FLTMODE slot is `mode`; returns that position."""
        for pos in range(1, 7):
            if self.slot_mode(pos) == mode:
                self.set_mode_switch(pos)
                return pos
        raise ValueError(f"no mode switch position is set to {mode} ({self._slot_param(1)[:-1]}1..6)")

    def move_sticks(self, roll: float = 0.0, pitch: float = 0.0, throttle: float = 0.0, yaw: float = 0.0) -> None:
        """Stick deflections in -1..1 (0 centred; pitch +1 forward, roll +1 right, throttle +1 climbs)."""
        self.connect()
        for ch, v in ((ROLL, roll), (PITCH, -pitch), (THROTTLE, throttle), (YAW, yaw)):
            self.pwm[ch] = _stick_pwm(v)

    def center_sticks(self) -> None:
        self.move_sticks()

    def schedule(self, actions: list[RcAction]) -> None:
        """Run `actions` (vehicle time since boot) from the next logic step on."""
        if actions:
            self.connect()
        self._pending = sorted([*self._pending, *actions], key=lambda a: a.t_s)

    # ---------------------------------------------------------------------------------- read-outs
    @property
    def position(self) -> int:
        """The mode switch position (1..6) its PWM falls in, as this firmware decodes it."""
        pwm = self.pwm[self._switch_index()]
        if self.ap.personality is Personality.ARDUPILOT:
            return 1 + sum(1 for edge in _AP_BANDS if pwm > edge)
        return 1 + max(0, min(5, int((pwm - PWM_MIN) * 6 // (PWM_MAX - PWM_MIN))))

    def slot_mode(self, position: int) -> str | None:
        """The mode FLTMODE slot `position` names (None: unassigned)."""
        value = int(self.ap.params.get(self._slot_param(position)))
        if self.ap.personality is Personality.ARDUPILOT:
            return AP_BY_NUMBER.get(value)
        return PX4_SLOT_MODES.get(value)

    def sticks(self) -> tuple[float, float, float, float]:
        """(roll, pitch, throttle, yaw) in -1..1 as the receiver reads them (pitch +1 = forward)."""
        r, p, t, y = ((self.pwm[ch] - PWM_MID) / 500.0 for ch in (ROLL, PITCH, THROTTLE, YAW))
        return r, -p, t, y

    def channels(self) -> tuple[list[int], int] | None:
        """(PWM of every channel, rssi 0-254) for RC_CHANNELS; None while the transmitter is off."""
        if not self.connected:
            return None
        return list(self.pwm), 200

    # ------------------------------------------------------------------------------- logic step
    def update(self, now_s: float, st) -> None:
        """Every logic step, before the autopilot computes its target."""
        if not self.connected:
            return
        while self._pending and self._pending[0].t_s <= self.ap.uptime_s(now_s):
            self._run(self._pending.pop(0))
        ap = self.ap
        pos = self.position
        if pos != self._last_position:
            self._last_position = pos
            mode = self.slot_mode(pos)
            if mode is not None and mode != ap.mode and ap.request_mode(mode, now_s, f"RC switch {pos}") == 0:
                self.mode_changes += 1
        self._stick_override(now_s)
        flying = self._sticks_fly()
        if self._flying and not flying:
            ap.nav.reset(st, keep_takeoff=False)  # sticks centred: hold where the vehicle stops
        self._flying = flying

    def fly(self, target: Target | None, st) -> Target | None:
        """The pilot's sticks in a pilot mode replace the mode's hold target with a velocity."""
        if not self._flying:
            return target
        roll, pitch, throttle, yaw = (0.0 if abs(v) < DEADBAND else v for v in self.sticks())
        if self.ap.landed and throttle <= 0.0:
            return target  # on the ground without climbing: as the mode has it (idle)
        c, s = math.cos(st.yaw_rad), math.sin(st.yaw_rad)
        vn = PILOT_XY_M_S * (pitch * c - roll * s)
        ve = PILOT_XY_M_S * (pitch * s + roll * c)
        vd = -throttle * (PILOT_UP_M_S if throttle > 0 else PILOT_DOWN_M_S)
        return Target((NAN, NAN, NAN), (vn, ve, vd), (NAN, NAN, NAN), NAN, 1.5 * yaw)

    # -------------------------------------------------------------------------------- internals
    def _run(self, action: RcAction) -> None:
        if action.kind == "switch":
            self.set_mode_switch(int(action.value))  # type: ignore[call-overload]  # parse_rc_script made it an int
        elif action.kind == "mode":
            try:
                self.select_mode(str(action.value))
            except ValueError as exc:
                self.ap.text(SEV_WARNING, f"RC script: {exc}")
        elif action.kind == "sticks":
            self.move_sticks(*action.value)  # type: ignore[misc]  # four floats
        else:
            self.center_sticks()

    def _sticks_fly(self) -> bool:
        ap = self.ap
        pilot_modes = AP_PILOT_MODES if ap.personality is Personality.ARDUPILOT else PX4_PILOT_MODES
        return ap.armed and ap.mode in pilot_modes and any(abs(v) >= DEADBAND for v in self.sticks())

    def _stick_override(self, now_s: float) -> None:
        """PX4 (COM_RC_OVERRIDE): sticks beyond COM_RC_STICK_OV % take over from OFFBOARD / the AUTO modes."""
        ap = self.ap
        if ap.personality is not Personality.PX4 or not ap.armed:
            return
        bits = int(ap.params.get("COM_RC_OVERRIDE"))
        bit = OVERRIDE_OFFBOARD if ap.mode == Px4Mode.OFFBOARD else OVERRIDE_AUTO if ap.mode in PX4_AUTO_MODES else 0
        if not bits & bit:
            return
        threshold = ap.params.get("COM_RC_STICK_OV") / 100.0
        if max(abs(v) for v in self.sticks()) <= threshold:
            return
        if ap.request_mode(Px4Mode.POSCTL, now_s, "RC stick override") == 0:
            self.mode_changes += 1
            ap.text(SEV_INFO, "Pilot took over using sticks")
            self._flying = False  # the hold point of the new mode is where the vehicle is now

    def _switch_index(self) -> int:
        name = "FLTMODE_CH" if self.ap.personality is Personality.ARDUPILOT else "RC_MAP_FLTMODE"
        ch = int(self.ap.params.get(name))
        return ch - 1 if 1 <= ch <= CHANNELS else 4

    def _slot_param(self, position: int) -> str:
        prefix = "FLTMODE" if self.ap.personality is Personality.ARDUPILOT else "COM_FLTMODE"
        return f"{prefix}{self._check_position(position) + 1}"

    @staticmethod
    def _check_position(position: int) -> int:
        if int(position) != position or not 1 <= position <= 6:
            raise ValueError(f"mode switch position must be 1..6, got {position!r}")
        return int(position) - 1
