"""Protocol 2.0 servo emulator on a pty: the device side of a Dynamixel bus, for tests and demos.

``Emulator(motors)`` answers dynamixel-sdk exactly as servos behind a U2D2 would; ``milr_emulator()``
is the MILR robot (15 motors and the cable plant); ``EmulatorProcess`` runs one in a subprocess.
See docs/emulator.md.
"""

from __future__ import annotations

from hardware.emulator.core import Emulator, EmulatorStats, Plant, Received, StepClock, wire_time_s
from hardware.emulator.faults import Faults
from hardware.emulator.milr import initial_positions, initial_ticks, milr_emulator
from hardware.emulator.motor import DeviceStatusError, EmulatedMotor
from hardware.emulator.plant import MilrPlant, PlantState
from hardware.emulator.process import EmulatorProcess

__all__ = [
    "DeviceStatusError",
    "EmulatedMotor",
    "Emulator",
    "EmulatorProcess",
    "EmulatorStats",
    "Faults",
    "MilrPlant",
    "Plant",
    "PlantState",
    "Received", "StepClock",
    "initial_positions",
    "initial_ticks",
    "milr_emulator",
    "wire_time_s",
]
