"""The robot behind one interface: what the server's gait thread drives.

Every backend (the Dynamixel bus on a U2D2, the same bus on the pty emulator, later a
MuJoCo twin) implements :class:`Robot`. Arrays are per joint, i = 0..N-1 from the head.
"""

from __future__ import annotations

from collections.abc import Callable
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
class WorldTruth:
    """Ground truth that only a physics backend knows (the real robot and the emulator report None).

    World frame: z up, the ground at z = 0; the robot starts straight with its head module's head end at
    the origin and its tail toward -x, so head-first motion is toward +x. SI units throughout.
    """

    sim_time_s: float
    """Physics time since the model was (re)built, s."""
    com_m: tuple[float, float, float]
    """Centre of mass of the whole body, metres."""
    modules_m: tuple[tuple[float, float, float], ...]
    """Centre of each of the N+1 modules, head first, metres."""
    head_origin_m: tuple[float, float, float]
    """Origin of the head module's frame (its head end), metres: the pose the 3D scene draws from."""
    head_quat_wxyz: tuple[float, float, float, float]
    """Orientation of the head module's frame (x toward the tail, z up at beta = 0), unit quaternion."""
    heading_rad: float
    """Direction the body's mean axis points (tail to head) in the ground plane, from +x toward +y, rad."""
    alpha_true_rad: tuple[float, ...]
    """True bend angle of each joint (the physics' hinge positions), rad."""
    beta_true_rad: tuple[float, ...]
    """True absolute bending-plane angle of each joint (the rolling hinges, summed), rad."""
    motor_power_w: float
    """Positive mechanical power of all motors, W, averaged over the physics steps since the previous
    read: per step, the sum over spools of max(0, tension x reel-in speed) plus over rolling bases of
    max(0, torque x speed) (no electrical, gear or driver losses; power given back counts 0)."""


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
    world: WorldTruth | None = None
    """Ground truth from a physics backend (``--backend sim``); None on the robot and the emulator."""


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


@runtime_checkable
class WatchdogChecked(Protocol):
    """A robot whose motors have a Bus Watchdog that can be read on demand."""

    def check_watchdog(self) -> None:
        """Read every motor's Bus Watchdog now; BusWatchdogError naming them if one has fired."""


@runtime_checkable
class Interruptible(Protocol):
    """A robot whose read is several bus transactions, and that can act between them."""

    def interrupt_with(self, hook: Callable[[], None] | None) -> None:
        """Call ``hook`` between the transactions of :meth:`Robot.read` (on the gait thread); None: stop."""
