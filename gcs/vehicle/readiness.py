"""Is the vehicle ready to arm? The checks a flight waits for before arming, each named when it fails.

Owns: the checks (a fresh local position estimate, home set, SYS_STATUS seen with the pre-arm bit healthy, and
on ArduPilot a recent EKF_STATUS_REPORT saying the EKF uses GPS) and `wait`, which names what is still missing
at the timeout, with the autopilot's reason.
Must not: command the vehicle, block, or read any clock but the loop's.
"""

from __future__ import annotations

import asyncio
import logging

from pymavlink.dialects.v20 import ardupilotmega as mavlink

from gcs.core.errors import FlightError
from gcs.link.codec import Autopilot
from gcs.vehicle.config import SessionConfig
from gcs.vehicle.events import StatusTexts
from gcs.vehicle.telemetry import Telemetry
from gcs.vehicle.watch import LinkWatch

log = logging.getLogger(__name__)

ESTIMATOR_MAX_AGE_S = 3.0  # readiness trusts an EKF_STATUS_REPORT (ArduPilot) at most this old
POLL_S = 0.1
PREARM_FAILING = "pre-arm checks failing"


class Readiness:
    """The pre-arm checks over what `watch` heard and `telemetry` decoded."""

    def __init__(self, config: SessionConfig, watch: LinkWatch, telemetry: Telemetry, texts: StatusTexts) -> None:
        self.config = config
        self._watch = watch
        self._telemetry = telemetry
        self._texts = texts

    def problems(self, now_s: float) -> list[str]:
        """What keeps the vehicle from being ready now ([] when ready)."""
        w, t = self._watch, self._telemetry
        problems = []
        if not w.seen_within(mavlink.MAVLINK_MSG_ID_LOCAL_POSITION_NED, 1.0):
            problems.append("no local position estimate")
        if not t.home_known:
            problems.append("home position not set")
        prearm = mavlink.MAV_SYS_STATUS_PREARM_CHECK
        if not w.seen_within(mavlink.MAVLINK_MSG_ID_SYS_STATUS, 3.0):
            problems.append("no SYS_STATUS")
        elif t.sensors_present & prearm and not t.sensors_health & prearm:
            problems.append(PREARM_FAILING)
        if w.autopilot == Autopilot.ARDUPILOT:
            flags = t.estimator_flags
            if flags is None:
                problems.append("no EKF_STATUS_REPORT")
            elif not w.seen_within(
                mavlink.MAVLINK_MSG_ID_EKF_STATUS_REPORT, max(ESTIMATOR_MAX_AGE_S, 3.0 / self.config.status_hz)
            ):
                problems.append("EKF_STATUS_REPORT stale")
            elif not flags & mavlink.EKF_POS_HORIZ_ABS or flags & mavlink.EKF_CONST_POS_MODE:
                problems.append("EKF not using GPS yet")
        return problems

    async def wait(self, timeout_s: float, prearm_grace_s: float = 10.0) -> None:
        """Wait until no problems are left; FlightError naming them (and the autopilot's reason) at the timeout.

        If everything but the pre-arm bit is fine for `prearm_grace_s`, return anyway: an arming attempt then
        brings back the autopilot's own reason (PX4 and the mock only say why when asked to arm).
        """
        loop = asyncio.get_running_loop()
        t0 = loop.time()
        deadline = t0 + timeout_s
        only_prearm_since: float | None = None
        while True:
            now_s = loop.time()
            problems = self.problems(now_s)
            if not problems:
                return
            if problems == [PREARM_FAILING]:
                only_prearm_since = now_s if only_prearm_since is None else only_prearm_since
                if now_s - only_prearm_since >= prearm_grace_s:
                    log.warning("pre-arm checks still failing after %.0f s; arming will tell why", prearm_grace_s)
                    return
            else:
                only_prearm_since = None
            if now_s >= deadline:
                reason = self._texts.reason_since(t0)
                raise FlightError(
                    f"vehicle not ready after {timeout_s:g} s: {', '.join(problems)}"
                    + (f" ({reason})" if reason else "")
                )
            await asyncio.sleep(POLL_S)
