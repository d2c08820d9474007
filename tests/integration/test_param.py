"""`brainpilot param` on the in-process mock (virtual time), both personalities, also under packet loss; one
run of the real command against a `brainpilot sim` subprocess."""

from __future__ import annotations

import argparse
import io
import subprocess
import sys

import pytest
from pymavlink import mavparm

from gcs.app import param as param_cmd
from gcs.app import param_files
from gcs.core import clock
from gcs.core.errors import FlightError, UserError
from gcs.link.mavlink_link import MavlinkLink
from gcs.link.params import decode_value, encode_value, read_all
from tests.support.mock import mock_link
from tests.support.procs import SimProcess

AUTOPILOTS = ["px4", "ardupilot"]
# an integer and a float parameter of each personality, and a value each can take
CHANGE = {"px4": ("MPC_XY_VEL_MAX", "COM_RC_IN_MODE", "3.5"), "ardupilot": ("WPNAV_SPEED", "FS_GCS_ENABLE", "750.5")}


def _args(action: str, *operands: str) -> argparse.Namespace:
    parser = argparse.ArgumentParser()
    param_cmd.configure(parser)
    args = parser.parse_args([action, *operands])
    param_cmd.check(args)
    return args


async def _cmd(gcs_end, action: str, *operands: str) -> tuple[int, str, str]:
    out, err = io.StringIO(), io.StringIO()
    code = await param_cmd.run_async(_args(action, *operands), connect=gcs_end, out=out, err=err)
    return code, out.getvalue(), err.getvalue()


def _table(vehicle) -> dict[str, tuple[float, int]]:
    return {name: (vehicle.params.get(name), vehicle.params.type_of(name)) for name in vehicle.params.names()}


@pytest.mark.parametrize("autopilot", AUTOPILOTS)
@pytest.mark.parametrize("suffix", [".parm", ".params"])
def test_save_load_round_trips_every_parameter_and_diff_shows_a_change(autopilot, suffix, tmp_path):
    path = tmp_path / f"vehicle{suffix}"
    fname, iname, fvalue = CHANGE[autopilot]

    async def main():
        async with mock_link(autopilot, seed=1) as (gcs_end, vehicle):
            original = _table(vehicle)
            code, out, err = await _cmd(gcs_end, "save", str(path))
            assert code == 0 and f"saved {len(original)} parameters" in err
            saved = {p.name: p for p in param_files.load(path)}
            assert set(saved) == set(original)
            for name, (value, ptype) in original.items():
                assert param_cmd.same_value(saved[name].value, value, ptype), name
                if suffix == ".params":
                    assert saved[name].ptype == ptype
            code, out, err = await _cmd(gcs_end, "diff", str(path))
            assert code == 0 and out == "" and "0 of" in err
            # change two parameters on the vehicle: diff shows them, load puts them back
            old_f, old_i = vehicle.params.get(fname), vehicle.params.get(iname)
            code, out, _ = await _cmd(gcs_end, "set", fname, fvalue)
            assert code == 0 and out.strip() == f"{fname} {fvalue}"
            new_i = 0 if old_i != 0 else 1
            code, out, _ = await _cmd(gcs_end, "set", iname, str(new_i))
            assert out.strip() == f"{iname} {new_i}"
            assert vehicle.params.get(fname) == pytest.approx(float(fvalue)) and vehicle.params.get(iname) == new_i
            code, out, _ = await _cmd(gcs_end, "diff", str(path))
            lines = out.splitlines()
            assert len(lines) == 2, out
            assert f"{fname}: file {param_files.format_value(old_f, 9)}, vehicle {fvalue}" in lines
            assert f"{iname}: file {int(old_i)}, vehicle {new_i}" in lines
            code, out, err = await _cmd(gcs_end, "load", str(path))
            assert code == 0 and "2 changed" in err, err
            assert _table(vehicle) == original
            code, out, _ = await _cmd(gcs_end, "get", iname, fname)
            assert out.splitlines() == [f"{iname} {int(old_i)}", f"{fname} {param_files.format_value(old_f, 9)}"]

    clock.run(main(), float("inf"))


@pytest.mark.parametrize("autopilot", AUTOPILOTS)
def test_full_download_under_30_percent_loss_rerequests_missing_indices(autopilot):
    async def main():
        async with mock_link(autopilot, seed=3, loss=0.3) as (gcs_end, vehicle):
            link = MavlinkLink(gcs_end)
            await link.open()
            try:
                seen: list[tuple[int, int]] = []
                sent: list[object] = []
                orig_send = link.send

                def spy(msg):
                    sent.append(msg)
                    orig_send(msg)

                link.send = spy  # type: ignore[method-assign]
                params = await read_all(
                    link, 1, 1, bytewise=autopilot == "px4", progress=lambda n, c: seen.append((n, c))
                )
            finally:
                link.close()
            assert params is not None
            assert [p.name for p in params] == vehicle.params.names()
            for p in params:
                assert param_cmd.same_value(p.value, vehicle.params.get(p.name), p.ptype), p.name
            by_index = [m for m in sent if m.get_type() == "PARAM_REQUEST_READ" and m.param_index >= 0]
            assert by_index, "no missing index was re-requested"
            assert seen[-1] == (len(params), len(params))

    clock.run(main(), float("inf"))


@pytest.mark.parametrize("autopilot", AUTOPILOTS)
def test_set_errors_unknown_name_bad_value_and_silent_vehicle(autopilot, tmp_path):
    _, iname, _ = CHANGE[autopilot]
    bad = tmp_path / "bad.parm"
    bad.write_text(f"# comment\n{iname} 1\nNO_SUCH_PARAM 2\n")

    async def main():
        async with mock_link(autopilot, seed=1) as (gcs_end, vehicle):
            with pytest.raises(UserError, match="NO_SUCH_PARAM: unknown parameter"):
                await _cmd(gcs_end, "set", "NO_SUCH_PARAM", "1")
            with pytest.raises(UserError, match="not an integer"):
                await _cmd(gcs_end, "set", iname, "1.5")
            before = _table(vehicle)
            with pytest.raises(UserError, match=f"{bad}:3: unknown parameter NO_SUCH_PARAM"):
                await _cmd(gcs_end, "load", str(bad))
            assert _table(vehicle) == before  # nothing written
        with pytest.raises(FlightError, match="no vehicle heartbeat"):
            args = _args("list")
            args.timeout = 2.0
            await param_cmd.run_async(args, connect=gcs_end, out=io.StringIO(), err=io.StringIO())

    clock.run(main(), float("inf"))


def test_malformed_files_name_file_and_line(tmp_path):
    parm = tmp_path / "x.parm"
    parm.write_text("A 1\nB 2 3\n")
    with pytest.raises(UserError, match=r"x.parm:2: expected 'NAME VALUE'"):
        _args("load", str(parm))
    parm.write_text("A one\n")
    with pytest.raises(UserError, match=r"x.parm:1: 'one' is not a number"):
        _args("diff", str(parm))
    qgc = tmp_path / "x.params"
    qgc.write_text("# header\n1\t1\tA\t1.0\t9\n1\t1\tB\t2\n")
    with pytest.raises(UserError, match=r"x.params:3: expected 'SYSID COMPID NAME VALUE TYPE'"):
        _args("load", str(qgc))
    with pytest.raises(UserError, match="usage: brainpilot param set NAME VALUE"):
        _args("set", "A")
    mp = tmp_path / "mp.parm"  # Mission Planner's comma form and trailing comments
    mp.write_text("A,1  # one\nB,0x10\n")
    assert [(p.name, p.value) for p in param_files.load(mp)] == [("A", 1.0), ("B", 16.0)]


@pytest.mark.parametrize("ptype", [1, 2, 3, 4, 5, 6, 9])
def test_integer_encodings_round_trip(ptype):
    for value in (0.0, 1.0, 100.0, -5.0 if ptype in (2, 4, 6) else 200.0):
        for bytewise in (False, True):
            assert decode_value(encode_value(value, ptype, bytewise), ptype, bytewise) == value


@pytest.mark.parametrize("autopilot", AUTOPILOTS)
def test_parm_written_by_brainpilot_is_read_by_pymavlink(autopilot, tmp_path, capsys):
    path = tmp_path / "v.parm"

    async def main():
        async with mock_link(autopilot, seed=1) as (gcs_end, vehicle):
            await _cmd(gcs_end, "save", str(path))
            return _table(vehicle)

    table = clock.run(main(), float("inf"))
    d = mavparm.MAVParmDict()
    assert d.load(str(path), use_excludes=False)
    assert "Invalid line" not in capsys.readouterr().out
    assert set(d) == set(table)
    for name, (value, ptype) in table.items():
        assert param_cmd.same_value(float(d[name]), value, ptype), name


def test_cli_against_sim_subprocess(tmp_path):
    path = tmp_path / "sim.params"
    with SimProcess("--autopilot", "ardupilot", "--mavlink", "tcpin:127.0.0.1:0") as sim:
        port = sim.endpoints[0].rsplit(":", 1)[1]
        cmd = [sys.executable, "-m", "gcs", "param", "--connect", f"tcp:127.0.0.1:{port}", "--timeout", "10"]
        done = subprocess.run([*cmd, "save", str(path)], capture_output=True, text=True, timeout=60)
        assert done.returncode == 0, done.stderr
        assert "saved" in done.stderr and "parameters in" in done.stderr
        done = subprocess.run([*cmd, "set", "WPNAV_SPEED", "750"], capture_output=True, text=True, timeout=60)
        assert (done.returncode, done.stdout.strip()) == (0, "WPNAV_SPEED 750"), done.stderr
        done = subprocess.run([*cmd, "diff", str(path)], capture_output=True, text=True, timeout=60)
        assert done.returncode == 0 and done.stdout.startswith("WPNAV_SPEED: file "), done
        done = subprocess.run([*cmd, "set", "NO_SUCH", "1"], capture_output=True, text=True, timeout=60)
        assert done.returncode == 2 and done.stderr.count("\n") == 1, done.stderr
        assert "unknown parameter" in done.stderr


@pytest.mark.parametrize("autopilot", AUTOPILOTS)
@pytest.mark.parametrize("suffix", [".parm", ".params"])
def test_load_restores_every_parameter_changed_on_the_vehicle_under_20_percent_loss(autopilot, suffix, tmp_path):
    path = tmp_path / f"all{suffix}"

    async def main():
        async with mock_link(autopilot, seed=5, loss=0.2) as (gcs_end, vehicle):
            original = _table(vehicle)
            assert (await _cmd(gcs_end, "save", str(path)))[0] == 0
            changed = 0
            for name in vehicle.params.names():
                if name in ("SYSID_THISMAV", "MAV_SYS_ID"):
                    continue  # the vehicle's own id: it would answer from another sysid
                spec = vehicle.params.spec(name)
                target = spec.max if vehicle.params.get(name) != spec.max else spec.min
                if vehicle.params.set(name, target) != original[name][0]:
                    changed += 1
            assert changed > len(original) / 2
            code, out, err = await _cmd(gcs_end, "load", str(path))
            assert code == 0 and f"{changed} changed" in err and out.count("\n") == changed, err
            now = _table(vehicle)
            assert {n: t for n, (_, t) in now.items()} == {n: t for n, (_, t) in original.items()}
            differ = [n for n, (v, t) in original.items() if not param_cmd.same_value(now[n][0], v, t)]
            assert differ == []

    clock.run(main(), float("inf"))
