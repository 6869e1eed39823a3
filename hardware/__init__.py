"""hardware layer of the Morphing MILR console: the robot behind one interface.

``make_robot(backend=..., config=load_config(path))`` gives a :class:`Robot` (``MilrRobot``) on the
real Dynamixel bus or on the in-process Protocol 2.0 emulator. Submodules load on first use, so
``import hardware.control_table`` does not pay for dynamixel-sdk.
"""

from __future__ import annotations

import importlib
from typing import Any

_EXPORTS = {
    "Robot": "hardware.interface",
    "MeasuredState": "hardware.interface",
    "MotorStatus": "hardware.interface",
    "HardwareError": "hardware.errors",
    "MotorTimeoutError": "hardware.errors",
    "CommError": "hardware.errors",
    "HardwareAlertError": "hardware.errors",
    "ModelMismatchError": "hardware.errors",
    "PortLostError": "hardware.errors",
    "NotCalibratedError": "hardware.errors",
    "BusWatchdogError": "hardware.errors",
    "RobotConfig": "hardware.config",
    "BusOptions": "hardware.config",
    "ConfigError": "hardware.config",
    "load_config": "hardware.config",
    "save_calibration": "hardware.config",
    "default_config_toml": "hardware.config",
    "MotorMap": "hardware.mapping",
    "DynamixelBus": "hardware.bus",
    "MilrRobot": "hardware.robot",
    "make_robot": "hardware.factory",
}

__all__ = sorted(_EXPORTS)


def __getattr__(name: str) -> Any:
    module = _EXPORTS.get(name)
    if module is None:
        raise AttributeError(f"module 'hardware' has no attribute {name!r}")
    return getattr(importlib.import_module(module), name)
