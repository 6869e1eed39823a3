"""What the Dynamixel bus reads and returns: the shared control-table addresses and the records.

The addresses are the ones every known model has at the same place (so one Sync Write or Sync Read
reaches a mixed bus); the records are the raw register values the bus hands up.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Literal

from hardware.control_table import LOAD_OR_CURRENT_ADDRESS, MODELS_BY_NUMBER


def _shared_address(name: str) -> int:
    """Address of a control-table item that every known model has at the same place, so one Sync Write
    or Sync Read reaches a mixed bus. The control tables are the one source of the number."""
    addresses = {m.item(name).address for m in MODELS_BY_NUMBER.values()}
    if len(addresses) != 1:
        raise RuntimeError(f"control table item {name} sits at different addresses {sorted(addresses)}")
    return addresses.pop()


TORQUE_ENABLE = _shared_address("Torque_Enable")
STATUS_RETURN_LEVEL = _shared_address("Status_Return_Level")
HARDWARE_ERROR_STATUS = _shared_address("Hardware_Error_Status")
BUS_WATCHDOG = _shared_address("Bus_Watchdog")
GOAL_POSITION = _shared_address("Goal_Position")
PRESENT_INPUT_VOLTAGE = _shared_address("Present_Input_Voltage")
"""First of the voltage (2 bytes) + temperature (1 byte) health block, 144..146."""

STATE_ADDRESS = LOAD_OR_CURRENT_ADDRESS
"""First address of the per-cycle state block: 126 load/current, 128 velocity, 132 position."""
STATE_LENGTH = 10
"""Bytes in the state block 126..135."""

FastSyncRead = Literal["auto", "on", "off"]


@dataclass(frozen=True)
class MotorSample:
    """One motor's state block (126..135) from one read, raw register units."""

    load: int
    """Present Load (0.1 %, 2XL430) or Present Current (1 mA, XC330), signed."""
    velocity: int
    """Present Velocity, 0.229 rev/min units, signed."""
    position: int
    """Present Position, ticks (multi-turn in extended position mode)."""


@dataclass(frozen=True)
class MotorHealth:
    """Slow-rate status of one motor, as last read."""

    error_bits: int | None = None
    """Hardware Error Status (70); None until read."""
    voltage_v: float | None = None
    """Present Input Voltage (144), volts."""
    temperature_c: float | None = None
    """Present Temperature (146), degrees Celsius."""
    watchdog: int | None = None
    """Bus Watchdog (98), signed 20 ms units: 0 off, -1 fired (the motor ignores goals); None until read."""


@dataclass(frozen=True)
class ScanEntry:
    """One motor that answered a broadcast ping."""

    motor_id: int
    model_number: int
    firmware: int

    @property
    def model_name(self) -> str:
        model = MODELS_BY_NUMBER.get(self.model_number)
        return model.name if model else "unknown"
