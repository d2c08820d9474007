"""gcs.vehicle.modes: mode roles as a StrEnum, and the mode each autopilot uses for one."""

from __future__ import annotations

import pytest

from gcs.link.codec import Autopilot
from gcs.vehicle.modes import ModeRole, mode_for


def test_roles_name_each_autopilots_mode_and_plain_strings_still_work():
    assert [mode_for(Autopilot.PX4, r) for r in ModeRole] == [
        "OFFBOARD",
        "AUTO.LOITER",
        "AUTO.LAND",
        "AUTO.RTL",
        "AUTO.TAKEOFF",
    ]
    assert [mode_for(Autopilot.ARDUPILOT, r) for r in ModeRole] == ["GUIDED", "LOITER", "LAND", "RTL", "GUIDED"]
    assert mode_for(Autopilot.ARDUPILOT, "land") == mode_for(Autopilot.ARDUPILOT, ModeRole.LAND) == "LAND"
    assert ModeRole.OFFBOARD == "offboard" and f"{ModeRole.RTL}" == "rtl"


def test_unknown_or_generic_autopilots_use_px4_names_and_unknown_roles_are_refused():
    assert mode_for(None, ModeRole.HOLD) == mode_for(Autopilot.GENERIC, ModeRole.HOLD) == "AUTO.LOITER"
    with pytest.raises(ValueError, match="ModeRole"):
        mode_for(Autopilot.PX4, "loiter")
