"""The preflight audit: is this vehicle set up for a BCI flight? Checks as data, computed from parameters and a
telemetry snapshot, with the value found, the value recommended and why.

Owns: the rules (domain knowledge, sourced in docs/mavlink.md "Required autopilot parameters" and
../shared/research/mavlink-notes.md): the failsafe parameters of PX4 (offboard loss, RC loss, data-link loss,
geofence, stick override) and ArduCopter (GCS failsafe and its sysid, GUIDED timeout, fence, throttle
failsafe), the telemetry rows (autopilot and firmware, pre-arm with the autopilot's reason, position estimate,
home, GPS, estimator, battery, RC, radio, link loss, the BCI source), which of them are hard faults (the
autopilot itself would refuse to arm: `Check.hard`), and the fixes (`fixes`: NAME old -> new for the failing
or warned parameters the audit can set). Recommended values depend on the flight's own configuration
(`Targets`: brainpilot's fence, ceiling, stream rate, stale limit, GCS sysid).
Must not: do I/O, read a clock, or command the vehicle (`gcs.vehicle.preflight_probe` gathers, the callers act).
"""

from __future__ import annotations

import enum
import math
from collections.abc import Mapping, Sequence
from dataclasses import dataclass

from pymavlink.dialects.v20 import ardupilotmega as mavlink

from gcs.link.codec import Autopilot
from gcs.vehicle.readiness import PREARM_FAILING

FENCE_SLACK_M = 10.0  # the autopilot's fence sits at least this far outside brainpilot's own
COM_OF_LOSS_T_S = 0.5  # PX4's offboard-loss timeout we recommend: 10 setpoints at 20 Hz
COM_OF_LOSS_MAX_S = 1.0  # above this the vehicle flies on a dead ground station too long
MIN_MISSED_SETPOINTS = 3  # an offboard-loss / GUIDED timeout must outlast this many stream periods
DL_LOSS_MAX_S = 15.0  # PX4 COM_DL_LOSS_T / ArduPilot FS_GCS_TIMEOUT above this: warn
GPS_MIN_SATS = 6
BATTERY_LOW_PCT = 30.0
LINK_LOSS_WARN = 0.02
LINK_LOSS_FAIL = 0.10
BCI_MAX_AGE_S = 2.0  # the newest BCI command older than this: the stream is not live

# estimator bits a position flight needs (ESTIMATOR_STATUS_FLAGS and EKF_STATUS_FLAGS share the values)
ESTIMATOR_NEEDED = (
    (mavlink.ESTIMATOR_ATTITUDE, "attitude"),
    (mavlink.ESTIMATOR_VELOCITY_HORIZ, "horizontal velocity"),
    (mavlink.ESTIMATOR_POS_HORIZ_ABS, "absolute horizontal position"),
    (mavlink.ESTIMATOR_POS_VERT_ABS, "absolute vertical position"),
)
ESTIMATOR_BAD = (
    (mavlink.ESTIMATOR_CONST_POS_MODE, "constant-position mode (no GPS aiding)"),
    (mavlink.ESTIMATOR_GPS_GLITCH, "GPS glitch"),
)


class Status(enum.StrEnum):
    PASS = "pass"
    WARN = "warn"
    FAIL = "fail"


class PreflightMode(enum.StrEnum):
    """What `brainpilot fly` does with the audit before arming."""

    OFF = "off"  # no audit (the autopilot's own arming checks and readiness still stand)
    WARN = "warn"  # log each failing check, fly; hard faults still refuse
    REQUIRE = "require"  # refuse to arm on any failing check


@dataclass(frozen=True, slots=True)
class Check:
    """One row: `found` / `recommended` as shown; `param` + `fix_value` when setting that parameter fixes it."""

    name: str
    status: Status
    found: str
    recommended: str
    why: str
    hard: bool = False  # a hard fault: the autopilot would refuse to arm (never flown, in any mode but off)
    param: str | None = None
    fix_value: float | None = None
    found_value: float | None = None


@dataclass(frozen=True, slots=True)
class Targets:
    """What the flight brainpilot would fly needs from the vehicle (from its configuration)."""

    gcs_sysid: int  # our MAVLink sysid
    adopts_mygcs: bool = True  # our sysid is the default: on ArduPilot the flight takes SYSID_MYGCS's
    stream_hz: float = 20.0  # setpoint rate
    stale_s: float = 0.5  # a setpoint older than this becomes a hold
    fence_extent_m: float | None = 300.0  # horizontal reach of brainpilot's fence from home (None: no fence)
    max_alt_m: float = 30.0  # brainpilot's ceiling above home
    fence_uploaded: bool = False  # the flight uploads an inclusion fence (gcs.flight.autopilot_fence): PX4's
    # GF_MAX_HOR_DIST may then stay 0, the uploaded area is the autopilot's horizontal layer


@dataclass(frozen=True, slots=True)
class BciProbe:
    """What opening the BCI source showed: `error` when it could not be opened."""

    spec: str
    commands: int = 0
    window_s: float = 0.0
    age_s: float | None = None  # of the newest command at the end of the window
    error: str = ""

    @property
    def rate_hz(self) -> float:
        return self.commands / self.window_s if self.window_s > 0 else 0.0


@dataclass(frozen=True, slots=True)
class Snapshot:
    """The vehicle's telemetry as gathered (nothing here reads a clock: ages are given)."""

    autopilot: Autopilot
    firmware: str | None = None  # AUTOPILOT_VERSION decoded, None when it never came
    readiness: tuple[str, ...] = ()  # gcs.vehicle.readiness problems ([] when ready)
    prearm_reported: bool = False  # SYS_STATUS has the pre-arm bit present
    statustexts: tuple[str, ...] = ()  # the autopilot's warnings since we connected (newest last)
    gps_fix: int = 0
    satellites: int = 0
    estimator_flags: int | None = None
    home_known: bool = False
    battery_present: bool = False  # SYS_STATUS battery sensor present
    battery_healthy: bool = True
    battery_v: float = math.nan
    battery_pct: float = math.nan
    rc_channels: int | None = None  # RC_CHANNELS seen: chancount; None: never
    rc_rssi: int | None = None
    radio_rssi: tuple[int, int] | None = None  # RADIO_STATUS (rssi, remrssi), None: no radio reports
    link_loss: float = 0.0
    bci: BciProbe | None = None


# ------------------------------------------------------------------------------------------ parameters

#: the parameters each autopilot's audit reads (alternatives: older/newer firmware names of one parameter)
PX4_PARAMS: tuple[tuple[str, ...], ...] = (
    ("COM_OF_LOSS_T",),
    ("COM_OBL_RC_ACT",),
    ("COM_RCL_EXCEPT",),
    ("NAV_DLL_ACT",),
    ("COM_DL_LOSS_T",),
    ("GF_ACTION",),
    ("GF_MAX_HOR_DIST",),
    ("GF_MAX_VER_DIST",),
    ("COM_RC_OVERRIDE",),
)
ARDUPILOT_PARAMS: tuple[tuple[str, ...], ...] = (
    ("FS_GCS_ENABLE",),
    ("FS_GCS_TIMEOUT",),
    ("SYSID_MYGCS", "MAV_GCS_SYSID"),
    ("GUID_TIMEOUT",),
    ("FENCE_ENABLE",),
    ("FENCE_TYPE",),
    ("FENCE_ACTION",),
    ("FENCE_RADIUS",),
    ("FENCE_ALT_MAX",),
    ("FS_THR_ENABLE",),
)


def wanted_params(autopilot: Autopilot) -> tuple[tuple[str, ...], ...]:
    """The parameters the audit reads for `autopilot`, each as its alternative names."""
    return ARDUPILOT_PARAMS if autopilot == Autopilot.ARDUPILOT else PX4_PARAMS


def _g(v: float) -> str:
    return f"{v:g}"


class _Rows:
    def __init__(self, params: Mapping[str, float]) -> None:
        self.params = params
        self.rows: list[Check] = []

    def missing(self, *names: str) -> bool:
        """True (and a WARN row naming them) when none of `names` is on the vehicle."""
        if any(n in self.params for n in names):
            return False
        self.rows.append(
            Check(
                names[0],
                Status.WARN,
                "not on the vehicle",
                "-",
                f"{' / '.join(names)} not found: older or newer firmware? Check it by hand",
            )
        )
        return True

    def name_of(self, *names: str) -> str:
        return next(n for n in names if n in self.params)

    def param(
        self, name: str, ok: Status, recommended: str, why: str, fix: float | None = None, shown: str | None = None
    ) -> None:
        value = self.params[name]
        self.rows.append(
            Check(
                name,
                ok,
                shown if shown is not None else _g(value),
                recommended,
                why,
                param=name if ok != Status.PASS and fix is not None and fix != value else None,
                fix_value=fix if ok != Status.PASS and fix is not None and fix != value else None,
                found_value=value,
            )
        )


def _px4(r: _Rows, t: Targets, rc: bool) -> None:
    p = r.params
    period = 1.0 / t.stream_hz
    floor = MIN_MISSED_SETPOINTS * period
    if not r.missing("COM_OF_LOSS_T"):
        v = p["COM_OF_LOSS_T"]
        want = max(COM_OF_LOSS_T_S, floor)
        rec = f"{want:g} ({floor:g}..{max(COM_OF_LOSS_MAX_S, want):g})"
        if v < floor:
            r.param(
                "COM_OF_LOSS_T",
                Status.FAIL,
                rec,
                f"under {MIN_MISSED_SETPOINTS} setpoint periods at {t.stream_hz:g} Hz: one late packet drops OFFBOARD",
                want,
            )
        elif v > max(COM_OF_LOSS_MAX_S, want):
            r.param(
                "COM_OF_LOSS_T",
                Status.FAIL if v > 3.0 else Status.WARN,
                rec,
                "the vehicle flies on its last setpoint this long after brainpilot stops",
                want,
            )
        else:
            r.param("COM_OF_LOSS_T", Status.PASS, rec, "offboard loss is noticed quickly, jitter tolerated")
    if not r.missing("COM_OBL_RC_ACT"):
        n = int(p["COM_OBL_RC_ACT"])
        names = {
            0: "Position",
            1: "Altitude",
            2: "Stabilized",
            3: "Return",
            4: "Land",
            5: "Hold",
            6: "Terminate",
            7: "Disarm",
        }
        shown = f"{n} ({names.get(n, '?')})"
        if n in (6, 7):
            r.param("COM_OBL_RC_ACT", Status.FAIL, "4 (Land)", "offboard loss would drop the vehicle", 4, shown)
        elif n in (0, 1, 2) and not rc:
            r.param(
                "COM_OBL_RC_ACT",
                Status.FAIL,
                "4 (Land)",
                f"{names[n]} needs RC sticks and no RC is present: offboard loss must land",
                4,
                shown,
            )
        else:
            r.param(
                "COM_OBL_RC_ACT",
                Status.PASS,
                "4 (Land), or 0 (Position) with an RC pilot",
                "the RC pilot flies on after offboard loss" if n in (0, 1, 2) else "a safe offboard-loss action",
                shown=shown,
            )
    if not r.missing("COM_RCL_EXCEPT"):
        n = int(p["COM_RCL_EXCEPT"])
        if rc:
            r.param("COM_RCL_EXCEPT", Status.PASS, "any (RC present)", "RC present: its loss is a real failsafe")
        elif not n & 4:
            r.param(
                "COM_RCL_EXCEPT",
                Status.FAIL,
                _g(n | 4),
                "no RC: without bit 2 (4 = Offboard) the RC-loss failsafe blocks or ends offboard",
                n | 4,
            )
        else:
            r.param("COM_RCL_EXCEPT", Status.PASS, "bit 2 (4) set", "RC loss is ignored in Offboard (no RC here)")
    if not r.missing("NAV_DLL_ACT"):
        n = int(p["NAV_DLL_ACT"])
        names = {0: "Disabled", 1: "Hold", 2: "Return", 3: "Land", 5: "Terminate", 6: "Disarm"}
        shown = f"{n} ({names.get(n, '?')})"
        if n == 0:
            r.param(
                "NAV_DLL_ACT",
                Status.FAIL,
                "3 (Land)",
                "no data-link-loss failsafe: with the ground station gone nothing brings the vehicle down",
                3,
                shown,
            )
        elif n in (5, 6):
            r.param("NAV_DLL_ACT", Status.FAIL, "3 (Land)", "a data-link loss would drop the vehicle", 3, shown)
        else:
            r.param(
                "NAV_DLL_ACT", Status.PASS, "3 (Land), 1 Hold or 2 Return", "data-link loss is handled", shown=shown
            )
    if not r.missing("COM_DL_LOSS_T"):
        v = p["COM_DL_LOSS_T"]
        r.param(
            "COM_DL_LOSS_T",
            Status.WARN if v > DL_LOSS_MAX_S else Status.PASS,
            f"<= {DL_LOSS_MAX_S:g} (10)",
            "seconds without our heartbeat before NAV_DLL_ACT",
            10.0,
        )
    _fence_px4(r, t)
    if not r.missing("COM_RC_OVERRIDE"):
        n = int(p["COM_RC_OVERRIDE"])
        if rc and not n & 2:
            r.param(
                "COM_RC_OVERRIDE",
                Status.WARN,
                _g(n | 2),
                "bit 1 lets the RC pilot take over from Offboard by moving the sticks (a mode switch works too)",
                n | 2,
            )
        else:
            r.param(
                "COM_RC_OVERRIDE",
                Status.PASS,
                "bit 1 (2) with an RC pilot",
                "sticks take over from Offboard" if n & 2 else "no RC: nothing to override with",
            )


def _fence_px4(r: _Rows, t: Targets) -> None:
    p = r.params
    if not r.missing("GF_ACTION"):
        n = int(p["GF_ACTION"])
        names = {0: "None", 1: "Warning", 2: "Hold", 3: "Return", 4: "Terminate", 5: "Land"}
        shown = f"{n} ({names.get(n, '?')})"
        if n in (0, 1):
            r.param("GF_ACTION", Status.FAIL, "2 (Hold)", "a fence breach would not stop the vehicle", 2, shown)
        elif n == 4:
            r.param("GF_ACTION", Status.FAIL, "2 (Hold)", "a fence breach would drop the vehicle", 2, shown)
        else:
            r.param("GF_ACTION", Status.PASS, "2 (Hold), 3 Return or 5 Land", "a breach stops the vehicle", shown=shown)
    if not r.missing("GF_MAX_HOR_DIST"):
        if t.fence_uploaded and r.params["GF_MAX_HOR_DIST"] <= 0:
            r.param(
                "GF_MAX_HOR_DIST", Status.PASS, "0 or beyond the fence", "0: the uploaded inclusion fence is the layer"
            )
        else:
            _fence_size(r, "GF_MAX_HOR_DIST", t.fence_extent_m, "horizontal", off_at_zero=True)
    if not r.missing("GF_MAX_VER_DIST"):
        _fence_size(r, "GF_MAX_VER_DIST", t.max_alt_m, "vertical", off_at_zero=True)


def _fence_size(r: _Rows, name: str, ours: float | None, what: str, off_at_zero: bool) -> None:
    v = r.params[name]
    ours_text = f"brainpilot's {what} fence" + (f" {ours:g} m" if ours is not None else " (none)")
    need = (ours if ours is not None else 0.0) + FENCE_SLACK_M
    want = float(math.ceil(need)) if ours is not None else 300.0
    rec = f">= {want:g}"
    if off_at_zero and v <= 0:
        r.param(name, Status.FAIL, rec, f"0 = no {what} fence on the autopilot: the second layer is off", want)
    elif ours is not None and v < ours:
        r.param(name, Status.FAIL, rec, f"inside {ours_text}: the autopilot would trip first", want)
    elif ours is not None and v < need:
        r.param(name, Status.WARN, rec, f"within {FENCE_SLACK_M:g} m of {ours_text}: an overshoot trips it", want)
    else:
        r.param(name, Status.PASS, rec, f"outside {ours_text}, a second layer")


def _ardupilot(r: _Rows, t: Targets, rc: bool) -> None:
    p = r.params
    period = 1.0 / t.stream_hz
    if not r.missing("FS_GCS_ENABLE"):
        n = int(p["FS_GCS_ENABLE"])
        names = {
            0: "off",
            1: "RTL",
            2: "removed",
            3: "SmartRTL->RTL",
            4: "SmartRTL->Land",
            5: "Land",
            6: "DO_LAND_START/RTL",
            7: "Brake->Land",
        }
        shown = f"{n} ({names.get(n, '?')})"
        if n in (0, 2):
            r.param(
                "FS_GCS_ENABLE",
                Status.FAIL,
                "5 (Land)",
                "no GCS failsafe: with the ground station gone the vehicle holds its last target forever",
                5,
                shown,
            )
        else:
            r.param("FS_GCS_ENABLE", Status.PASS, "5 (Land) or 1 (RTL)", "GCS loss is handled", shown=shown)
    if not r.missing("FS_GCS_TIMEOUT"):
        v = p["FS_GCS_TIMEOUT"]
        r.param(
            "FS_GCS_TIMEOUT",
            Status.WARN if v > DL_LOSS_MAX_S else Status.PASS,
            f"<= {DL_LOSS_MAX_S:g} (5)",
            "seconds without our heartbeat before FS_GCS_ENABLE acts",
            5.0,
        )
    sysid_names = ("SYSID_MYGCS", "MAV_GCS_SYSID")
    if not r.missing(*sysid_names):
        name = r.name_of(*sysid_names)
        n = int(p[name])
        if n == t.gcs_sysid:
            r.param(name, Status.PASS, _g(t.gcs_sysid), "our heartbeats refresh the GCS failsafe")
        elif t.adopts_mygcs and 1 <= n <= 255:
            r.param(
                name,
                Status.PASS,
                f"{n} (brainpilot adopts it)",
                f"brainpilot flies as sysid {n} (no --sysid given): its heartbeats refresh the GCS failsafe",
            )
        else:
            r.param(
                name,
                Status.FAIL,
                _g(t.gcs_sysid),
                f"only sysid {n} refreshes the GCS failsafe; brainpilot is {t.gcs_sysid}: a lost link is never noticed",
                float(t.gcs_sysid),
            )
    if not r.missing("GUID_TIMEOUT"):
        v = p["GUID_TIMEOUT"]
        floor = max(t.stale_s, MIN_MISSED_SETPOINTS * period)
        want = max(1.0, 2.0 * floor)
        rec = f"{floor:g}..3 ({want:g})"
        if v <= floor:
            r.param(
                "GUID_TIMEOUT",
                Status.FAIL,
                rec,
                f"velocity targets would expire within the stale limit {t.stale_s:g} s / "
                f"{MIN_MISSED_SETPOINTS} setpoints at {t.stream_hz:g} Hz",
                want,
            )
        elif v > 3.0:
            r.param(
                "GUID_TIMEOUT", Status.WARN, rec, "the vehicle flies on a dead ground station's last velocity", want
            )
        else:
            r.param("GUID_TIMEOUT", Status.PASS, rec, "velocity targets outlive jitter, stop soon after a loss")
    if not r.missing("FENCE_ENABLE"):
        n = int(p["FENCE_ENABLE"])
        if n == 0:
            r.param("FENCE_ENABLE", Status.FAIL, "1", "the autopilot's fence (the second layer) is off", 1)
        else:
            r.param("FENCE_ENABLE", Status.PASS, "1", "the autopilot's fence is on")
    if not r.missing("FENCE_TYPE"):
        n = int(p["FENCE_TYPE"])
        if n & 3 != 3:
            r.param("FENCE_TYPE", Status.FAIL, _g(n | 3), "needs bit 0 (altitude) and bit 1 (circle)", n | 3)
        else:
            r.param("FENCE_TYPE", Status.PASS, "bits 0+1 (3) or 7", "altitude and circle fences")
    if not r.missing("FENCE_ACTION"):
        n = int(p["FENCE_ACTION"])
        if n == 0:
            r.param("FENCE_ACTION", Status.FAIL, "1 (RTL or land)", "0 only reports a breach", 1)
        else:
            r.param("FENCE_ACTION", Status.PASS, "1 (RTL or land), 2 Land, 4 Brake", "a breach stops the vehicle")
    if not r.missing("FENCE_RADIUS"):
        _fence_size(r, "FENCE_RADIUS", t.fence_extent_m, "horizontal", off_at_zero=False)
    if not r.missing("FENCE_ALT_MAX"):
        _fence_size(r, "FENCE_ALT_MAX", t.max_alt_m, "vertical", off_at_zero=False)
    if not r.missing("FS_THR_ENABLE"):
        n = int(p["FS_THR_ENABLE"])
        if rc and n == 0:
            r.param("FS_THR_ENABLE", Status.WARN, "1 (RTL)", "an RC pilot's radio loss would go unnoticed", 1)
        else:
            r.param(
                "FS_THR_ENABLE",
                Status.PASS,
                "1 with an RC pilot",
                "throttle (RC) failsafe on" if n else "off (no RC present)",
            )


# ------------------------------------------------------------------------------------------- telemetry


def _telemetry(rows: list[Check], s: Snapshot) -> None:
    add = rows.append
    ap_name = {Autopilot.PX4: "PX4", Autopilot.ARDUPILOT: "ArduPilot"}.get(s.autopilot, "generic")
    if s.firmware:
        add(Check("autopilot", Status.PASS, f"{ap_name} {s.firmware}", "PX4 or ArduPilot", "AUTOPILOT_VERSION"))
    else:
        add(Check("autopilot", Status.WARN, ap_name, "AUTOPILOT_VERSION", "the vehicle did not send its version"))
    reason = s.statustexts[-1] if s.statustexts else ""
    if PREARM_FAILING in s.readiness:
        if s.autopilot == Autopilot.ARDUPILOT or reason:
            add(
                Check(
                    "pre-arm",
                    Status.FAIL,
                    reason or "failing (no reason given)",
                    "passing",
                    "the autopilot refuses to arm",
                    hard=True,
                )
            )
        else:  # PX4 says why only when asked to arm; some PX4 SITL links never set the bit [mavlink-notes]
            add(
                Check(
                    "pre-arm",
                    Status.WARN,
                    "bit not healthy, no reason given",
                    "passing",
                    "PX4 says why when asked to arm: the arm attempt will tell",
                )
            )
    elif s.prearm_reported:
        add(Check("pre-arm", Status.PASS, "passing", "passing", "SYS_STATUS pre-arm bit healthy"))
    else:
        add(Check("pre-arm", Status.WARN, "not reported", "passing", "SYS_STATUS has no pre-arm bit"))
    if "no local position estimate" in s.readiness:
        add(Check("position estimate", Status.FAIL, "none", "LOCAL_POSITION_NED", "nothing to fly from", hard=True))
    else:
        add(Check("position estimate", Status.PASS, "LOCAL_POSITION_NED", "LOCAL_POSITION_NED", "fresh"))
    if not s.home_known:
        add(Check("home", Status.FAIL, "not set", "set", "no home: no fence, no return, no flight frame", hard=True))
    else:
        add(Check("home", Status.PASS, "set", "set", "HOME_POSITION received"))
    fix_names = {0: "no GPS", 1: "no fix", 2: "2D", 3: "3D", 4: "DGPS", 5: "RTK float", 6: "RTK fixed"}
    gps = f"{fix_names.get(s.gps_fix, s.gps_fix)}, {s.satellites} sats"
    if s.gps_fix < 3:
        add(Check("GPS", Status.FAIL, gps, f"3D fix, >= {GPS_MIN_SATS} sats", "no 3D fix"))
    elif s.satellites < GPS_MIN_SATS:
        add(Check("GPS", Status.WARN, gps, f"3D fix, >= {GPS_MIN_SATS} sats", "few satellites: a weak fix"))
    else:
        add(Check("GPS", Status.PASS, gps, f"3D fix, >= {GPS_MIN_SATS} sats", "good fix"))
    _estimator(rows, s)
    _battery(rows, s)
    if s.rc_channels is not None:
        rssi = f", RSSI {s.rc_rssi}" if s.rc_rssi not in (None, 255) else ""
        add(
            Check(
                "RC",
                Status.PASS,
                f"{s.rc_channels} channels{rssi}",
                "present with a pilot",
                "a safety pilot can take over",
            )
        )
    else:
        add(
            Check(
                "RC",
                Status.WARN,
                "none",
                "present with a pilot",
                "no RC_CHANNELS: nobody can take over with sticks; failsafes must not need them",
            )
        )
    if s.radio_rssi is not None:
        ours, rem = s.radio_rssi
        radio = Status.WARN if min(ours, rem) < 50 else Status.PASS
        add(
            Check(
                "radio",
                radio,
                f"RSSI {ours} / remote {rem}",
                ">= 50 (SiK scale)",
                "weak radio link" if radio == Status.WARN else "RADIO_STATUS",
            )
        )
    loss = s.link_loss
    status = Status.FAIL if loss >= LINK_LOSS_FAIL else Status.WARN if loss >= LINK_LOSS_WARN else Status.PASS
    add(Check("link loss", status, f"{loss:.1%}", f"< {LINK_LOSS_WARN:.0%}", "packets lost from the vehicle"))
    if s.bci is not None:
        _bci(rows, s.bci)


def _estimator(rows: list[Check], s: Snapshot) -> None:
    rec = "attitude, velocity, position (abs)"
    if s.estimator_flags is None:
        rows.append(Check("estimator", Status.WARN, "not reported", rec, "no ESTIMATOR_STATUS / EKF_STATUS_REPORT"))
        return
    f = s.estimator_flags
    missing = [name for bit, name in ESTIMATOR_NEEDED if not f & bit]
    bad = [name for bit, name in ESTIMATOR_BAD if f & bit]
    if missing or bad:
        what = ", ".join([*(f"no {m}" for m in missing), *bad])
        rows.append(Check("estimator", Status.FAIL, f"0x{f:x}: {what}", rec, "the estimate cannot fly a track"))
    else:
        rows.append(Check("estimator", Status.PASS, f"0x{f:x}", rec, "all needed solutions valid"))


def _battery(rows: list[Check], s: Snapshot) -> None:
    v = f"{s.battery_v:.2f} V" if math.isfinite(s.battery_v) else "? V"
    pct = f"{s.battery_pct:.0f} %" if math.isfinite(s.battery_pct) else "? %"
    found = f"{v}, {pct}"
    rec = f"healthy, >= {BATTERY_LOW_PCT:.0f} %"
    if s.battery_present and not s.battery_healthy:
        rows.append(Check("battery", Status.FAIL, found, rec, "battery critical (SYS_STATUS)", hard=True))
    elif math.isfinite(s.battery_pct) and s.battery_pct < BATTERY_LOW_PCT:
        rows.append(Check("battery", Status.WARN, found, rec, "low for a flight"))
    elif not math.isfinite(s.battery_v) and not math.isfinite(s.battery_pct):
        rows.append(Check("battery", Status.WARN, "not reported", rec, "no battery telemetry"))
    else:
        rows.append(Check("battery", Status.PASS, found, rec, "healthy"))


def _bci(rows: list[Check], b: BciProbe) -> None:
    rec = f"commands arriving, newest < {BCI_MAX_AGE_S:g} s old"
    if b.error:
        rows.append(Check("BCI source", Status.FAIL, b.error, rec, f"{b.spec} could not be opened"))
    elif b.commands == 0:
        rows.append(
            Check("BCI source", Status.FAIL, f"opened, no commands in {b.window_s:g} s", rec, f"{b.spec} sends nothing")
        )
    elif b.age_s is not None and b.age_s > BCI_MAX_AGE_S:
        rows.append(
            Check(
                "BCI source",
                Status.WARN,
                f"{b.rate_hz:.1f} Hz, newest {b.age_s:.1f} s old",
                rec,
                f"{b.spec} has gone quiet",
            )
        )
    else:
        age = f", newest {b.age_s:.2f} s old" if b.age_s is not None else ""
        rows.append(Check("BCI source", Status.PASS, f"{b.rate_hz:.1f} Hz{age}", rec, f"{b.spec} is live"))


# ---------------------------------------------------------------------------------------------- audit


def audit(params: Mapping[str, float], snapshot: Snapshot, targets: Targets) -> list[Check]:
    """Every check for this vehicle: the autopilot's failsafe parameters first, then the telemetry rows."""
    r = _Rows(params)
    rc = snapshot.rc_channels is not None
    if snapshot.autopilot == Autopilot.ARDUPILOT:
        _ardupilot(r, targets, rc)
    else:
        _px4(r, targets, rc)
    _telemetry(r.rows, snapshot)
    return r.rows


def failed(checks: Sequence[Check]) -> list[Check]:
    return [c for c in checks if c.status == Status.FAIL]


def hard_faults(checks: Sequence[Check]) -> list[Check]:
    return [c for c in checks if c.status == Status.FAIL and c.hard]


def fixes(checks: Sequence[Check]) -> list[Check]:
    """The failing or warned rows a parameter write fixes (`param`, `found_value` -> `fix_value`)."""
    return [c for c in checks if c.param is not None and c.fix_value is not None]


def summary(checks: Sequence[Check]) -> str:
    """`N pass, N warn, N fail`."""
    counts = {s: sum(1 for c in checks if c.status == s) for s in Status}
    return ", ".join(f"{counts[s]} {s}" for s in Status)


def one_line(checks: Sequence[Check]) -> str:
    """The failing checks as one line: `NAME (why); NAME (why)`."""
    return "; ".join(f"{c.name} = {c.found} ({c.why})" for c in checks)
