"""The default emulated MILR robot: 10 cable motors (2XL430-W250) and 5 rolling bases (XC330-T288)."""

from __future__ import annotations

from typing import TYPE_CHECKING

from hardware.control_table import MODELS_BY_NUMBER, XC330_T288, XL2430_W250
from hardware.emulator.core import Emulator
from hardware.emulator.motor import EmulatedMotor
from hardware.emulator.plant import MilrPlant
from kinematics import RobotGeometry

if TYPE_CHECKING:
    from hardware.config import RobotConfig


def initial_ticks(index: int) -> int:
    """Starting Present Position of the ``index``-th motor: spread over 1000..2999, all different,
    inside one turn (so a reboot, which re-reads the encoder within one turn, keeps it)."""
    return 1000 + (index * 733) % 2000


def milr_emulator(config: RobotConfig | None = None, *, baud: int = 1_000_000, pacing: bool = True,
                  start: bool = True) -> Emulator:
    """The MILR robot's bus, started (unless ``start=False``), with the MILR plant.

    IDs, signs, models and geometry come from ``config`` (a ``hardware.config.RobotConfig``), or
    the default plan: joint i left cable 2i+1, right 2i+2, rolling base 11+i. Every motor starts at
    a different position; ``emulator.initial_positions`` (ID -> ticks) is the straight body with
    its planes aligned, i.e. the calibration zeros. Return Delay Time is 0 (the robot's setup);
    everything else is at factory defaults (Operating Mode 3, torque off).
    """
    if config is None:
        geometry = RobotGeometry()
        n = geometry.n_joints
        left = tuple(2 * i + 1 for i in range(n))
        right = tuple(2 * i + 2 for i in range(n))
        roll = tuple(2 * n + 1 + i for i in range(n))
        signs: dict[int, int] = {}
        cable_model, roll_model = XL2430_W250, XC330_T288
    else:
        geometry = config.geometry
        left, right, roll = config.cable_left_ids, config.cable_right_ids, config.roll_ids
        signs = dict(config.signs)
        cable_model = MODELS_BY_NUMBER[config.cable_model]
        roll_model = MODELS_BY_NUMBER[config.roll_model]
    cable_ids = [i for pair in zip(left, right, strict=True) for i in pair]
    motors: list[EmulatedMotor] = []
    for k, mid in enumerate([*cable_ids, *roll]):
        model = roll_model if mid in roll else cable_model
        motors.append(EmulatedMotor(model, mid, position=initial_ticks(k), return_delay=0))
    zeros = {m.id: m.position for m in motors}
    plant = MilrPlant(geometry=geometry, cable_left_ids=left, cable_right_ids=right, roll_ids=roll,
                      signs=signs, zeros=zeros)
    emulator = Emulator(motors, baud=baud, pacing=pacing, plant=plant)
    if start:
        emulator.start()
    return emulator
