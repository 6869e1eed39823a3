"""The default emulated MILR robot: 10 cable motors (2XL430-W250) and 5 rolling bases (XC330-T288)."""

from __future__ import annotations

import time
from collections.abc import Callable

from hardware.config import RobotConfig, default_config
from hardware.emulator.core import REALTIME_PRIORITY, Emulator
from hardware.emulator.motor import EmulatedMotor
from hardware.emulator.plant import MilrPlant


def initial_ticks(index: int) -> int:
    """Starting Present Position of the ``index``-th motor: spread over 1000..2999, all different,
    inside one turn (so a reboot, which re-reads the encoder within one turn, keeps it)."""
    return 1000 + (index * 733) % 2000


def initial_positions(config: RobotConfig | None = None) -> dict[int, int]:
    """Motor ID -> the Present Position :func:`milr_emulator` starts it at: the straight body with its
    planes aligned, so also the calibration zeros (known without asking an emulator in another process)."""
    config = config or default_config()
    return {mid: initial_ticks(k) for k, mid in enumerate(config.all_ids)}


def milr_emulator(config: RobotConfig | None = None, *, baud: int = 1_000_000, pacing: bool = True,
                  start: bool = True, realtime_priority: int = REALTIME_PRIORITY,
                  clock: Callable[[], float] = time.monotonic) -> Emulator:
    """The MILR robot's bus, started (unless ``start=False``), with the MILR plant.

    IDs, signs, models and geometry come from ``config`` (a ``hardware.config.RobotConfig``), or
    the default plan: joint i left cable 2i+1, right 2i+2, rolling base 11+i. Every motor starts at
    a different position; ``emulator.initial_positions`` (ID -> ticks) is the straight body with
    its planes aligned, i.e. the calibration zeros. Return Delay Time is 0 (the robot's setup);
    everything else is at factory defaults (Operating Mode 3, torque off). ``clock``: see
    :class:`~hardware.emulator.core.Emulator` (a StepClock for lockstep).
    """
    config = config or default_config()
    motors = [
        EmulatedMotor(config.model_of(mid), mid, position=ticks, return_delay=0)
        for mid, ticks in initial_positions(config).items()
    ]
    zeros = {m.id: m.position for m in motors}
    plant = MilrPlant(geometry=config.geometry, cable_left_ids=config.cable_left_ids,
                      cable_right_ids=config.cable_right_ids, roll_ids=config.roll_ids,
                      signs=config.signs, zeros=zeros)
    emulator = Emulator(motors, baud=baud, pacing=pacing, plant=plant, realtime_priority=realtime_priority,
                        clock=clock)
    if start:
        emulator.start()
    return emulator
