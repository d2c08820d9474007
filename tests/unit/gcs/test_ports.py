"""`brainpilot ports`: pyserial's port list (real `ListPortInfo` records, as the Linux, macOS and Windows
backends fill them) → device, USB VID:PID, serial number, description, a guess and the --connect URL; the
subcommand's table and --json."""

from __future__ import annotations

import argparse
import json

import pytest
from serial.tools.list_ports_common import ListPortInfo

from gcs.app import ports


def _info(device: str, vid=None, pid=None, serial="", description="n/a") -> ListPortInfo:
    info = ListPortInfo(device, skip_link_detection=True)
    info.vid, info.pid, info.serial_number, info.description = vid, pid, serial or None, description
    return info


MACHINE = [
    _info("/dev/ttyUSB0", 0x0403, 0x6015, "D30A2B3C", "FT231X USB UART"),  # a SiK / RFD900 radio
    _info("/dev/ttyACM0", 0x26AC, 0x0011, "0", "PX4 FMU v2.x"),
    _info("COM5", 0x1209, 0x5740, "3E0031000B51", "ArduPilot (COM5)"),
    _info("/dev/cu.usbmodem14101", 0x2DAE, 0x1016, "", "CubeOrange"),
    _info("/dev/ttyUSB1", 0x10C4, 0xEA60, "0001", "CP2102 USB to UART Bridge Controller"),
    _info("/dev/ttyS0"),  # an on-board UART: no USB ids
    _info("/dev/ttyUSB2", 0x1234, 0x5678, "X", "gadget"),
]


@pytest.mark.parametrize(
    "device,vid_pid,serial,fragment,baud",
    [
        ("/dev/ttyUSB0", "0403:6015", "D30A2B3C", "telemetry radio (SiK / RFD900", 57600),
        ("/dev/ttyACM0", "26ac:0011", "0", "Pixhawk / PX4", 115200),
        ("COM5", "1209:5740", "3E0031000B51", "ArduPilot flight controller", 115200),
        ("/dev/cu.usbmodem14101", "2dae:1016", "", "CubePilot", 115200),
        ("/dev/ttyUSB1", "10c4:ea60", "0001", "telemetry radio (SiK on a Silicon Labs CP210x)", 57600),
        ("/dev/ttyS0", "", "", "not USB", 57600),
        ("/dev/ttyUSB2", "1234:5678", "X", "unknown USB device", 57600),
    ],
)
def test_each_port_gets_its_ids_a_guess_and_a_url(device, vid_pid, serial, fragment, baud):
    by_device = {p.device: p for p in ports.list_ports(lambda: MACHINE)}
    p = by_device[device]
    assert (p.vid_pid, p.serial_number) == (vid_pid, serial)
    assert fragment in p.guess
    assert p.connect == f"{device},{baud}"


def test_the_table_and_json_list_every_port(monkeypatch, capsys):
    import serial.tools.list_ports

    monkeypatch.setattr(serial.tools.list_ports, "comports", lambda: MACHINE)
    assert ports.run(argparse.Namespace(json=False)) == 0
    lines = capsys.readouterr().out.splitlines()
    assert lines[0].split() == ["DEVICE", "VID:PID", "SERIAL", "DESCRIPTION", "GUESS", "TRY"]
    assert len(lines) == 1 + len(MACHINE)
    radio = next(line for line in lines if line.startswith("/dev/ttyUSB0 "))
    assert "0403:6015" in radio and "D30A2B3C" in radio and "FT231X USB UART" in radio
    assert radio.endswith("--connect /dev/ttyUSB0,57600")
    assert ports.run(argparse.Namespace(json=True)) == 0
    data = json.loads(capsys.readouterr().out)
    assert [d["device"] for d in data] == sorted(i.device for i in MACHINE)
    assert {"device", "vid_pid", "serial_number", "description", "guess", "connect"} == set(data[0])


def test_no_port_says_so(monkeypatch, capsys):
    import serial.tools.list_ports

    monkeypatch.setattr(serial.tools.list_ports, "comports", lambda: [])
    assert ports.run(argparse.Namespace(json=False)) == 0
    assert "no serial port found" in capsys.readouterr().out


def test_the_cli_lists_what_pyserial_sees_on_this_machine(capsys):
    """The real subcommand on pyserial's real listing (whatever this machine has, maybe nothing)."""
    from serial.tools.list_ports import comports

    from gcs.app.cli import main

    assert main(["ports", "--json"]) == 0
    data = json.loads(capsys.readouterr().out)
    assert [d["device"] for d in data] == sorted(i.device for i in comports())
    assert all(d["connect"].startswith(d["device"] + ",") for d in data)
