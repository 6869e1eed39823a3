"""make_robot: the one way the server and the tests get a robot.

``backend="emulator"`` starts the Protocol 2.0 emulator on a pty, in a child process (``process=True``:
``milr emulate``, as a U2D2 would be, and what ``milr serve`` does) or in this process (for tests that
inject faults through ``robot.emulator``); it calibrates from the positions the emulator starts at (the
emulated robot lies straight, planes aligned), and drives it through the very same MilrRobot and
dynamixel-sdk code as the real robot. ``backend="dynamixel"`` opens a real
U2D2 and refuses to run without calibration zeros in the config. ``backend="sim"`` is the MuJoCo twin
(``hardware.sim``, the ``sim`` extra): cables, slack and obstacles are physical, and every read carries the
ground truth (:class:`~hardware.interface.WorldTruth`). ``backend="fake"`` is the in-memory
:class:`~hardware.fake.FakeRobot`, for tests of the core and the API that do not need the wire
(:func:`make_fake_robot`).
"""

from __future__ import annotations

import dataclasses
import functools
import math
from collections.abc import Mapping
from typing import Any

from hardware.arenas import FLAT, Arena
from hardware.backends import Backend
from hardware.config import RobotConfig
from hardware.interface import Robot
from hardware.robot import MilrRobot

EMULATOR_MARGIN_MS = 20.0
"""Packet-deadline slack on the in-process emulator, ms. The emulator is a Python thread sharing a
possibly loaded machine: on a busy 2-core box it has missed a 10 ms deadline three times running.
Real hardware keeps the config's margin (4 ms by default)."""

EMULATOR_RETRIES = 2
"""Bounded retries on the emulator, for the same reason."""


LOCKSTEP_MARGIN_MS = 100.0
"""Packet-deadline slack in lockstep, ms (the config's largest). The servos' time stands still while the
host waits, so a wait costs the robot nothing: it only has to outlast a starved emulator thread."""

LOCKSTEP_RETRIES = 5
"""Retries in lockstep (the bus's most), for the same reason: 0.6 s of starvation before a read is a fault."""


def emulator_bus_options(config: RobotConfig, *, lockstep: bool = False) -> RobotConfig:
    """The config with the emulator's timing slack (never less than the config's own); more in lockstep."""
    b = config.bus
    margin, retries = (LOCKSTEP_MARGIN_MS, LOCKSTEP_RETRIES) if lockstep else (EMULATOR_MARGIN_MS,
                                                                              EMULATOR_RETRIES)
    slack = dataclasses.replace(b, timeout_margin_ms=max(b.timeout_margin_ms, margin),
                                retries=max(b.retries, retries))
    return dataclasses.replace(config, bus=slack)


def make_sim_robot(config: RobotConfig, *, arena: Arena = FLAT, speed: float = 1.0, seed: int = 0,
                   rate_hz: float = 100.0) -> Robot:
    """The MuJoCo twin. ``speed`` is physics seconds per wall second; math.inf is lockstep: every read
    advances exactly one gait period (``1 / rate_hz``) of physics, as fast as the machine goes.

    Raises ValueError, naming the extra to install, when MuJoCo is missing.
    """
    from hardware.sim import SimRobot, require_mujoco

    try:
        require_mujoco()
    except ImportError as exc:
        raise ValueError(f"backend: {exc}") from None
    if math.isinf(speed):
        return SimRobot(config, arena=arena, seed=seed, lockstep_s=1.0 / rate_hz)
    return SimRobot(config, arena=arena, speed=speed, seed=seed)


def make_fake_robot(config: RobotConfig, *, lockstep_s: float | None = None) -> Robot:
    """The in-memory fake robot (tests only), calibrated where it starts (straight, planes aligned).
    ``lockstep_s``: the gait period; its time then moves exactly that much at each read and stands still
    in between, so a loop in lockstep (``time_scale`` math.inf) runs as fast as the machine goes."""
    from hardware.fake import FakeRobot

    return FakeRobot(config, lockstep_s=lockstep_s)


def make_robot(
    *,
    backend: Backend,
    config: RobotConfig,
    device: str | None = None,
    baud: int | None = None,
    pacing: bool = True,
    process: bool = False,
    lockstep_s: float | None = None,
) -> MilrRobot:
    """A robot, not yet connected (call ``connect()``); ``close()`` also stops an emulator it started.

    ``robot.emulator`` is the in-process emulator (for fault injection), the
    :class:`~hardware.emulator.EmulatorProcess` with ``process``, or None on real hardware. A child that
    dies is a lost port to the robot (its pty vanishes), as a pulled U2D2 is. ``baud`` defaults to the
    config's ``bus.baud``. ``pacing`` (emulator only) replies at wire speed. ``lockstep_s`` (the in-process,
    unpaced emulator only): the gait period; the emulator's clock then stands still between reads and moves
    this much at each, so a loop in lockstep (``time_scale`` math.inf) runs as fast as the machine goes.
    """
    baud = baud or config.bus.baud
    if backend == "dynamixel":
        if not device:
            raise ValueError("device: the dynamixel backend needs --device (the U2D2's serial port)")
        # Raises NotCalibratedError, with the calibrate command, when the config has no zeros.
        return MilrRobot(config, device=device, baud=baud)
    if backend == "sim":
        raise ValueError("backend: the sim backend is made by make_sim_robot (its options differ)")
    if backend == "fake":
        raise ValueError("backend: the fake backend is made by make_fake_robot (it is no MilrRobot)")
    if backend != "emulator":
        raise ValueError(f"backend: must be 'emulator', 'dynamixel', 'sim' or 'fake', got {backend!r}")
    if lockstep_s is not None:
        if process or pacing:
            raise ValueError("lockstep: the emulator runs in lockstep only in this process and unpaced "
                             f"(pacing and emulator_process false), got pacing={pacing}, process={process}")
        if isinstance(lockstep_s, bool) or not isinstance(lockstep_s, int | float) or not 0 < lockstep_s <= 1:
            raise ValueError(f"lockstep_s must be the gait period in (0, 1] s, got {lockstep_s!r}")
    if process:
        return _emulator_process(config, baud=baud, pacing=pacing)
    from hardware.emulator import StepClock, milr_emulator

    clock = StepClock()
    if lockstep_s is None:
        emulator = milr_emulator(config, baud=baud, pacing=pacing)
    else:
        emulator = milr_emulator(config, baud=baud, pacing=pacing, clock=clock)
    zeros = {mid: round(emulator.initial_positions[mid]) for mid in config.all_ids}
    robot = _on_emulator(emulator, config, zeros=zeros, baud=baud, lockstep=lockstep_s is not None)
    if lockstep_s is not None:
        robot.before_read = functools.partial(clock.advance, float(lockstep_s))
    return robot


def _on_emulator(emulator: Any, config: RobotConfig, *, zeros: Mapping[int, int], baud: int,
                 lockstep: bool = False) -> MilrRobot:
    """The robot driving ``emulator`` (in-process or child), calibrated to where it started; closing the
    robot stops the emulator, and so does a failure to make it."""
    try:
        # The stable path is a symlink that follows the pty across pull_port()/replug().
        calibrated = emulator_bus_options(config, lockstep=lockstep).with_zeros(zeros)
        robot = MilrRobot(calibrated, device=emulator.stable_path, baud=baud)
    except BaseException:
        emulator.stop()
        raise
    robot.emulator = emulator
    robot.on_close.append(emulator.stop)
    return robot


def _emulator_process(config: RobotConfig, *, baud: int, pacing: bool) -> MilrRobot:
    from hardware.config import default_config
    from hardware.emulator import EmulatorProcess, initial_positions

    # The child reads the robot from its TOML (the motor plan, models, signs and geometry its plant uses);
    # a config built in code has no file to hand over, so only the built-in plan can be emulated then.
    if config.source is None:
        default = default_config()
        plain = dataclasses.replace(config, bus=default.bus, zeros=None, extra={})
        if plain != dataclasses.replace(default, extra={}):
            raise ValueError("config: an emulator in a child process reads the robot from its TOML; "
                             "this config has no file (config.source is None) and is not the default")
    emulator = EmulatorProcess(baud=baud, config_path=config.source, pacing=pacing).start()
    return _on_emulator(emulator, config, zeros=initial_positions(config), baud=baud)
