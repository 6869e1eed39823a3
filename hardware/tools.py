"""`milr scan`: list what answers on a Dynamixel bus."""

from __future__ import annotations

import sys
from pathlib import Path
from typing import TextIO

from hardware.bus import DynamixelBus, ScanEntry
from hardware.errors import HardwareError
from hardware.port import SUPPORTED_BAUD_RATES

EXIT_USAGE = 2
"""Exit code for a bad port or baud rate."""


def check_port_args(*, prog: str, device: str, baud: int, err: TextIO) -> bool:
    """Print a one-line error and return False when the baud rate or the port cannot be used."""
    if baud not in SUPPORTED_BAUD_RATES:
        rates = ", ".join(str(b) for b in SUPPORTED_BAUD_RATES)
        print(f"{prog}: error: --baud {baud} is not a Dynamixel baud rate (use one of {rates})", file=err)
        return False
    if not Path(device).exists():
        print(f"{prog}: error: --device {device}: no such serial port", file=err)
        return False
    return True


def format_scan(entries: list[ScanEntry]) -> str:
    """The scan table: ID, model name, model number, firmware."""
    lines = [f"{'ID':>3}  {'model':<12} {'number':>6}  {'firmware':>8}"]
    lines += [f"{e.motor_id:>3}  {e.model_name:<12} {e.model_number:>6}  {e.firmware:>8}" for e in entries]
    return "\n".join(lines)


def scan(*, device: str, baud: int, out: TextIO | None = None, err: TextIO | None = None) -> int:
    """Broadcast-ping the bus and print what answers. Exit 0 (found), 1 (none or bus error), 2 (bad args)."""
    out = out or sys.stdout
    err = err or sys.stderr
    if not check_port_args(prog="milr scan", device=device, baud=baud, err=err):
        return EXIT_USAGE
    bus = DynamixelBus(device=device, baud=baud)
    try:
        bus.open()
        entries = bus.broadcast_ping()
    except HardwareError as exc:
        print(f"milr scan: error: {exc}", file=err)
        return 1
    finally:
        bus.close()
    if not entries:
        print(f"milr scan: no motor answered on {device} at {baud} bps", file=err)
        return 1
    print(format_scan(entries), file=out)
    print(f"{len(entries)} motor(s) on {device} at {baud} bps", file=out)
    return 0
