"""MAVLink 2 signing end to end on the in-process mock (virtual time), both personalities: with a key on both
sides brainpilot's flight completes while a pymavlink attacker on the same link — unsigned frames, frames
signed with another key, and brainpilot's own frames replayed — gets 100 % of its COMMAND_LONG and
SET_POSITION_TARGET frames rejected; without the key brainpilot cannot command the vehicle; unsigned frames
are accepted on the vehicle's secure channel (USB) only."""

from __future__ import annotations

import asyncio
import secrets

import pytest
from pymavlink.dialects.v20 import ardupilotmega as M

from gcs.core.errors import UserError
from gcs.link.signing import SigningConfig, TimestampStore, keygen, load_key
from tests.support.harness import run_debug
from tests.support.mock import fly_on_mock

KEY = bytes(range(32))
REQUIRE = {"px4": {"MAV_SIGN_CFG": 2}, "ardupilot": {}}


def _attacker(key: bytes | None, sysid: int = 77) -> M.MAVLink:
    mav = M.MAVLink(None, srcSystem=sysid, srcComponent=190)
    if key is not None:
        mav.signing.secret_key = key
        mav.signing.sign_outgoing = True
        mav.signing.timestamp = 10**12
    return mav


def _frames(mav: M.MAVLink) -> list[bytes]:
    arm = M.MAVLink_command_long_message(1, 1, M.MAV_CMD_COMPONENT_ARM_DISARM, 0, 0, 21196, 0, 0, 0, 0, 0)
    land = M.MAVLink_command_long_message(1, 1, M.MAV_CMD_NAV_LAND, 0, 0, 0, 0, 0, 0, 0, 0)
    sp = M.MAVLink_set_position_target_local_ned_message(
        0, 1, 1, M.MAV_FRAME_LOCAL_NED, 0b0000_1111_1111_1000, 50.0, 50.0, -20.0, 0, 0, 0, 0, 0, 0, 0, 0
    )
    return [bytes(m.pack(mav)) for m in (arm, land, sp)]


@pytest.mark.parametrize("autopilot", ["px4", "ardupilot"])
def test_signed_flight_completes_and_every_forged_or_replayed_frame_is_rejected(autopilot):
    obs: dict = {"handled": []}

    async def during(flight, vehicle):
        ep = vehicle.endpoint
        link = ep.links[0]
        captured: list[bytes] = []
        send = flight.link.transport.send

        def capture(frame: bytes) -> None:  # brainpilot's own frames, as an eavesdropper on the radio sees them
            if frame[7] in (M.MAVLINK_MSG_ID_COMMAND_LONG, M.MAVLINK_MSG_ID_SET_POSITION_TARGET_LOCAL_NED):
                captured.append(frame)
            send(frame)

        flight.link.transport.send = capture
        handle = ep.handle

        def recording(link_, msg):
            obs["handled"].append((msg.get_srcSystem(), msg.get_type()))
            handle(link_, msg)

        ep.handle = recording
        while not (flight.phase == "track" and flight.metrics.duration_s > 2.0):
            await asyncio.sleep(0.05)
        before = dict(vehicle.signing.counts)
        forged = _frames(_attacker(None)) + _frames(_attacker(secrets.token_bytes(32)))
        for frame in forged:
            ep.receive(link, frame, "attacker")  # the same link (channel), another address
        replays = [f for f in captured if f[7] == M.MAVLINK_MSG_ID_SET_POSITION_TARGET_LOCAL_NED][:5] + [
            f for f in captured if f[7] == M.MAVLINK_MSG_ID_COMMAND_LONG
        ][:3]
        for frame in replays:
            ep.receive(link, frame, "attacker")
        obs["forged"], obs["replays"], obs["before"] = len(forged), len(replays), before
        obs["after"] = dict(vehicle.signing.counts)

    result, _flight, _vehicle = run_debug(
        lambda: fly_on_mock(
            dict(track="hover", duration_s=6.0, signing=SigningConfig(KEY)),
            autopilot,
            seed=1,
            during=during,
            params=REQUIRE[autopilot],
            signing_key=KEY,
            secure_links=(),
        )
    )
    assert result.completed, result.exit_reason
    before, after = obs["before"], obs["after"]
    delta = {k: after.get(k, 0) - before.get(k, 0) for k in after}
    assert obs["replays"] >= 6  # the check is not vacuous
    assert delta.get("replayed_or_old", 0) == obs["replays"], delta
    assert delta.get("rejected", 0) == obs["forged"] + obs["replays"], delta
    assert not [h for h in obs["handled"] if h[0] == 77]  # nothing of the attacker's reached a handler
    assert result.signing is not None and result.signing["signed_out"] > 100
    assert result.signing["good_in"] > 100 and result.signing["rejected_in"] == 0  # the vehicle signs too


@pytest.mark.parametrize("autopilot", ["px4", "ardupilot"])
def test_without_the_key_brainpilot_cannot_command_a_signing_vehicle(autopilot):
    result, _flight, vehicle = run_debug(
        lambda: fly_on_mock(
            dict(track="hover", duration_s=5.0, ready_timeout_s=20.0, arm_retry_s=5.0),
            autopilot,
            seed=1,
            params=REQUIRE[autopilot],
            signing_key=KEY,
            secure_links=(),
        )
    )
    assert not result.completed
    assert not vehicle.autopilot.armed and vehicle.signing.rejected > 0
    assert result.signing is None


def test_unsigned_frames_are_accepted_on_the_secure_channel_only():
    """ArduPilot: channel 0 (USB) accepts unsigned frames even with a key stored."""
    result, _flight, vehicle = run_debug(
        lambda: fly_on_mock(dict(track="hover", duration_s=4.0), "ardupilot", seed=1, signing_key=KEY)
    )
    assert result.completed, result.exit_reason
    assert vehicle.signing.counts["accepted_unsigned"] > 0 and vehicle.signing.rejected == 0


def test_key_files_keygen_mode_and_the_timestamp_that_survives_restarts(tmp_path):
    path = keygen(tmp_path / "bp.key")
    assert path.stat().st_mode & 0o777 == 0o600
    key = load_key(path)
    assert len(key) == 32
    with pytest.raises(UserError, match="exists"):
        keygen(path)
    path.chmod(0o644)
    with pytest.raises(UserError, match="readable by other users"):
        load_key(path)
    path.chmod(0o600)
    bad = tmp_path / "bad.key"
    bad.write_text("zz")
    bad.chmod(0o600)
    with pytest.raises(UserError, match="32-byte key"):
        load_key(bad)
    store = TimestampStore.beside(path)
    far = store.start() + 10**9  # a session that signed far ahead of the clock
    store.save(far)
    assert store.start() == far + 1  # the next one never reuses a timestamp
