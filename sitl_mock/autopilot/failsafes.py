"""The mock's failsafe state machine: which failsafe is active, and the in-flight checks that start one.

Owns: the active failsafe's cause and clear condition, the GCS link watchdog (last heartbeat, lost or not),
the geofence geometry (distance and height from home, the position for the uploaded fence) and breach latch,
the battery warning level, and the
order of the checks run every logic step while armed (setpoint loss, GCS loss, fence, battery, a deferred
action). What each cause does — thresholds, STATUSTEXTs, the mode it flies — is the personality's
(`FirmwarePersonality.on_gcs_lost`, `fence_breach`, `on_battery_level`, `failsafe_action`, ...).
Must not: read a clock or talk MAVLink.
"""

from __future__ import annotations

import math
from typing import TYPE_CHECKING

from sitl_mock.autopilot.shared import SEV_CRITICAL, FailsafeReason

if TYPE_CHECKING:
    from sitl_mock.autopilot.core import MockAutopilot


class Failsafes:
    """The failsafes of one `MockAutopilot`."""

    def __init__(self, ap: MockAutopilot) -> None:
        self.ap = ap
        self.reason: FailsafeReason | None = None  # while a failsafe is active
        self.clears_on_signal = False
        self.gcs_last_s: float | None = None
        self.gcs_lost = False
        self.fence_breached = False
        self._fence_reported = False
        self.battery_warned = 0

    def enter(
        self,
        reason: FailsafeReason,
        mode: str | None,
        now_s: float,
        clears_on_signal: bool = False,
        disarm: bool = False,
        terminate: bool = False,
        deferrable: bool = False,
    ) -> None:
        """Start a failsafe: `mode` is the action (a mode name of this personality) or None (warning only).

        PX4 (failsafe framework): `clears_on_signal` = ClearCondition::WhenConditionClears (back to the user's
        mode when the cause is gone), otherwise OnModeChangeOrDisarm; a `deferrable` action other than Hold
        is preceded by COM_FAIL_ACT_T seconds of Hold.
        """
        self.reason = reason
        self.clears_on_signal = clears_on_signal
        self.ap.event(f"failsafe: {reason} -> {'terminate' if terminate else 'disarm' if disarm else mode}")
        if terminate or disarm:
            self.ap.disarm(now_s, "failsafe" if disarm else "flight termination", force=True)
            return
        if mode is None:
            return
        self.ap.firmware.failsafe_action(mode, now_s, deferrable)

    def clear(self, why: str) -> None:
        if self.reason is None:
            return
        self.ap.event(f"failsafe {self.reason} cleared ({why})")
        self.reason = None
        self.ap.firmware.on_failsafe_cleared()
        self.clears_on_signal = False

    def check(self, now_s: float, st) -> None:
        """The in-flight checks, in the order the firmware runs them (every logic step while armed)."""
        fw = self.ap.firmware
        fw.check_setpoint_loss(now_s)
        self._check_gcs_loss(now_s)
        self._check_fence(now_s, st)
        self._check_battery(now_s)
        fw.run_deferred_failsafe(now_s)

    # GCS link -------------------------------------------------------------------------------------------
    def gcs_heard(self, sysid: int, now_s: float) -> None:
        fw = self.ap.firmware
        if not fw.counts_gcs(sysid):
            return
        self.gcs_last_s = now_s
        if self.gcs_lost:
            self.gcs_lost = False
            fw.on_gcs_regained(now_s)

    def gcs_connection_lost(self, now_s: float) -> bool:
        fw = self.ap.firmware
        timeout = fw.gcs_timeout_s()
        if self.gcs_last_s is None:
            return fw.gcs_lost_until_heard
        return now_s - self.gcs_last_s > timeout

    def _check_gcs_loss(self, now_s: float) -> None:
        lost = self.gcs_connection_lost(now_s)
        if not lost or self.gcs_lost:
            return
        if self.gcs_last_s is None:
            return  # PX4: never connected -> arming check, not an in-flight failsafe
        self.gcs_lost = True
        self.ap.firmware.on_gcs_lost(now_s)

    # fence ----------------------------------------------------------------------------------------------
    def _check_fence(self, now_s: float, st) -> None:
        n, e, d = st.pos_ned_m
        hn, he, hd = self.ap.home_local
        dist = math.hypot(n - hn, e - he)
        height = hd - d
        breach = self.ap.firmware.fence_breach(dist, height, (n, e))
        self.fence_breached = breach is not None
        if breach is None:
            self._fence_reported = False
            return
        if self._fence_reported:
            return
        self._fence_reported = True
        self.ap.text(SEV_CRITICAL, breach)
        self.ap.firmware.on_fence_breach(breach, now_s)

    # battery --------------------------------------------------------------------------------------------
    def _check_battery(self, now_s: float) -> None:
        level = self.ap.firmware.battery_level()
        if level <= self.battery_warned:
            return
        self.battery_warned = level
        self.ap.firmware.on_battery_level(level, now_s)
