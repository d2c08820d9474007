"""`brainpilot ports`: the serial ports of this machine with their USB ids and a guess at what is on each.

Owns: the subcommand (a table or `--json`), `Port` rows from pyserial's `serial.tools.list_ports.comports()`
(device, USB VID:PID, serial number, description), the guess from the USB ids (`guess`: the vendor and product
ids QGroundControl's board list and MAVProxy's autodetection use for flight controllers, plus the USB-serial
chips SiK / RFD900 telemetry radios ship with) and the `--connect` URL to try on each.
Must not: open a port (listing must not disturb a port another program is using).
"""

from __future__ import annotations

import argparse
import json
from collections.abc import Callable, Iterable
from dataclasses import asdict, dataclass
from typing import Any

# (vid, pid or None for any product of that vendor) -> (what it probably is, the baud to try). USB CDC ports
# (flight controllers on USB) ignore the baud; radios run at their SERIAL_SPEED (SiK default 57 600).
_RADIO_BAUD = 57600
_USB_BAUD = 115200
KNOWN_USB: dict[tuple[int, int | None], tuple[str, int]] = {
    (0x26AC, None): ("Pixhawk / PX4 flight controller (3D Robotics USB id, PX4 FMU boards)", _USB_BAUD),
    (0x1209, 0x5740): ("ArduPilot flight controller (ChibiOS)", _USB_BAUD),
    (0x1209, 0x5741): ("ArduPilot flight controller (ChibiOS, second interface or bootloader)", _USB_BAUD),
    (0x2DAE, None): ("CubePilot Cube flight controller", _USB_BAUD),
    (0x3162, None): ("Holybro flight controller", _USB_BAUD),
    (0x0483, 0x5740): ("STM32 virtual COM port (a flight controller on USB)", _USB_BAUD),
    (0x1FC9, None): ("NXP flight controller (e.g. FMUK66) or DragonLink radio", _USB_BAUD),
    (0x0403, 0x6015): ("telemetry radio (SiK / RFD900 on an FTDI FT231X)", _RADIO_BAUD),
    (0x10C4, 0xEA60): ("telemetry radio (SiK on a Silicon Labs CP210x)", _RADIO_BAUD),
    (0x0403, 0x6001): ("FTDI FT232 USB-serial (a telemetry radio or an adapter to a flight controller's UART)", 57600),
    (0x1A86, 0x7523): ("CH340 USB-serial adapter (a radio or a flight controller's UART)", 57600),
}


@dataclass(frozen=True, slots=True)
class Port:
    """One serial port as the operating system lists it. `vid_pid` is "" for a port that is not on USB."""

    device: str
    vid_pid: str
    serial_number: str
    description: str
    guess: str
    connect: str  # the --connect URL to try

    @classmethod
    def from_info(cls, info: Any) -> Port:
        """From pyserial's `ListPortInfo` (`device`, `vid`, `pid`, `serial_number`, `description`, ...)."""
        vid, pid = getattr(info, "vid", None), getattr(info, "pid", None)
        what, baud = guess(vid, pid)
        description = getattr(info, "description", "") or ""
        return cls(
            device=info.device,
            vid_pid=f"{vid:04x}:{pid:04x}" if vid is not None and pid is not None else "",
            serial_number=getattr(info, "serial_number", None) or "",
            description="" if description == "n/a" else description,
            guess=what,
            connect=f"{info.device},{baud}",
        )


def guess(vid: int | None, pid: int | None) -> tuple[str, int]:
    """What a port with these USB ids probably is, and the baud to try (57 600 when nothing is known)."""
    if vid is None:
        return ("not USB (a UART on this board, or a virtual port)", _RADIO_BAUD)
    known = KNOWN_USB.get((vid, pid)) or KNOWN_USB.get((vid, None))
    return known if known is not None else ("unknown USB device", _RADIO_BAUD)


def list_ports(comports: Callable[[], Iterable[Any]] | None = None) -> list[Port]:
    """Every serial port pyserial sees, sorted by device name (`comports`: pyserial's, unless given)."""
    if comports is None:
        from serial.tools import list_ports

        comports = list_ports.comports
    return sorted((Port.from_info(info) for info in comports()), key=lambda p: p.device)


def configure(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--json", action="store_true", help="print a JSON list instead of a table")


def run(args: argparse.Namespace) -> int:
    ports = list_ports()
    if args.json:
        print(json.dumps([asdict(p) for p in ports], indent=2))
        return 0
    if not ports:
        print("no serial port found (a USB radio or flight controller not plugged in, or no driver for it)")
        return 0
    rows = [("DEVICE", "VID:PID", "SERIAL", "DESCRIPTION", "GUESS", "TRY")]
    rows += [
        (p.device, p.vid_pid or "-", p.serial_number or "-", p.description or "-", p.guess, f"--connect {p.connect}")
        for p in ports
    ]
    widths = [max(len(r[i]) for r in rows) for i in range(len(rows[0]))]
    for r in rows:
        print("  ".join(c.ljust(w) for c, w in zip(r, widths, strict=True)).rstrip())
    return 0
