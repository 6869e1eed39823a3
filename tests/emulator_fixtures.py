"""Shared emulator fixtures: an emulator on a pty and the real dynamixel-sdk connected to it.

Import the fixtures into a test module with ``from tests.emulator_fixtures import *`` (pytest
collects fixtures from the module namespace); every fixture tears its pty and port down.
"""

from __future__ import annotations

from collections.abc import Iterator
from dataclasses import dataclass

import pytest
from dynamixel_sdk import PacketHandler, PortHandler

from hardware.control_table import XC330_T288, XL2430_W250
from hardware.emulator import EmulatedMotor, Emulator, milr_emulator

BAUD = 1_000_000


@dataclass
class Bus:
    """An emulator and an open SDK port on it."""

    emu: Emulator
    port: PortHandler
    ph: PacketHandler


SLACK_MS = 250.0
"""Added to every SDK packet timeout in these tests (see TolerantPortHandler)."""


class TolerantPortHandler(PortHandler):
    """The stock SDK port with SLACK_MS more on every packet timeout.

    The stock floor (34 ms) is met easily by the emulator on an idle machine, but a 2-core CI box
    running browsers and servers beside these tests can stall a process for longer than that. The
    tests check what arrives, not how fast; timing figures live in tests/benchmarks/bench_emulator.py.
    """

    def setPacketTimeout(self, packet_length: int) -> None:
        super().setPacketTimeout(packet_length)
        self.packet_timeout += SLACK_MS

    def setPacketTimeoutMillis(self, msec: float) -> None:
        super().setPacketTimeoutMillis(msec + SLACK_MS)


def open_port(path: str, baud: int = BAUD) -> PortHandler:
    port = TolerantPortHandler(path)
    assert port.openPort(), f"could not open {path}"
    assert port.setBaudRate(baud)
    return port


def small_motors() -> list[EmulatedMotor]:
    """Two 2XL430 axes (IDs 1, 2) and two XC330-T288 (IDs 11, 12), Return Delay Time 0."""
    return [
        EmulatedMotor(XL2430_W250, 1, position=1000, return_delay=0),
        EmulatedMotor(XL2430_W250, 2, position=1500, return_delay=0),
        EmulatedMotor(XC330_T288, 11, position=2000, return_delay=0),
        EmulatedMotor(XC330_T288, 12, position=2500, return_delay=0),
    ]


@pytest.fixture
def bus() -> Iterator[Bus]:
    """Four motors behind a paced emulator, and the SDK on its pty."""
    with Emulator(small_motors(), baud=BAUD) as emu:
        port = open_port(emu.device_path)
        try:
            yield Bus(emu, port, PacketHandler(2.0))
        finally:
            port.closePort()
    assert emu.errors == [], f"the emulator thread failed: {emu.errors}"


@pytest.fixture
def milr_bus() -> Iterator[Bus]:
    """The full MILR emulator (15 motors and the cable plant), and the SDK on its pty."""
    emu = milr_emulator(baud=BAUD)
    try:
        port = open_port(emu.device_path)
        try:
            yield Bus(emu, port, PacketHandler(2.0))
        finally:
            port.closePort()
    finally:
        emu.stop()
    assert emu.errors == [], f"the emulator thread failed: {emu.errors}"


__all__ = ["BAUD", "SLACK_MS", "Bus", "TolerantPortHandler", "bus", "milr_bus", "open_port", "small_motors"]
