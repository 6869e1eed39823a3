"""The robot behind one interface: what the server's gait thread drives.

Every backend (the Dynamixel bus on a U2D2, the same bus on the pty emulator, later a
MuJoCo twin) implements :class:`Robot`. Arrays are per joint, i = 0..N-1 from the head.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Protocol, runtime_checkable

import numpy as np
import numpy.typing as npt

FloatArray = npt.NDArray[np.float64]


@dataclass(frozen=True)
class MotorStatus:
    """Slow-rate health of one motor (read every few ticks, not every tick)."""

    motor_id: int
    """Dynamixel ID on the bus."""
    model: str
    """Model name, e.g. ``"2XL430-W250"``."""
    temperature_c: float | None = None
    """Present Temperature (146), degrees Celsius; None until first read."""
    voltage_v: float | None = None
    """Present Input Voltage (144), volts; None until first read."""
    error_bits: int = 0
    """Hardware Error Status (70): 0x01 voltage, 0x04 overheat, 0x08 encoder, 0x10 shock, 0x20 overload."""
    alert: bool = False
    """The alert bit (0x80) of the motor's last status packet."""


@dataclass(frozen=True)
class MeasuredState:
    """One read of the whole robot. Fresh by construction: a failed read raises instead."""

    timestamp: float
    """time.monotonic() when the read completed, seconds."""
    cable_left_m: tuple[float, ...]
    """Left cable length across each joint from the spool encoder, metres."""
    cable_right_m: tuple[float, ...]
    """Right cable length across each joint from the spool encoder, metres."""
    load_left: tuple[float, ...]
    """Present Load (126) of each left spool motor, percent of max torque (signed)."""
    load_right: tuple[float, ...]
    """Present Load (126) of each right spool motor, percent of max torque (signed)."""
    roll_rel_rad: tuple[float, ...]
    """Each rolling base's angle relative to the module before it, radians, after the 1:13 gear."""
    roll_current_a: tuple[float, ...] = ()
    """Present Current (126) of each rolling-base XC330, amperes."""
    motors: tuple[MotorStatus, ...] = field(default_factory=tuple)
    """Latest slow-rate status of every motor."""


@runtime_checkable
class Robot(Protocol):
    """What the controller needs of a robot. Only the gait thread calls these."""

    n_joints: int

    def connect(self) -> None:
        """Open the bus, check models, configure, torque on. Raises HardwareError subclasses."""

    def close(self) -> bool:
        """Torque off and port closed; safe to call twice. True when torque off was confirmed."""

    def command(self, cable_left_m: FloatArray, cable_right_m: FloatArray, roll_rel_rad: FloatArray) -> None:
        """Write goal positions for every motor in one sync write."""

    def read(self) -> MeasuredState:
        """Read every motor's state. Raises rather than returning stale data."""

    def estop(self) -> None:
        """Turn cable torque off at once (the worm-geared rolling bases hold by themselves)."""

    def enable(self) -> None:
        """Torque the cable motors back on after an e-stop has been reset."""

    def reboot(self, motor_id: int) -> None:
        """Reboot one motor (clears a latched hardware error)."""

    def reconnect(self) -> None:
        """Close and reopen the port, then redo connect()."""
