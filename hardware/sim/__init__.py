"""The MuJoCo physics twin of Morphing MILR as a robot backend (``--backend sim``).

``import hardware.sim`` never imports MuJoCo: :class:`SimRobot` and the model builders load it on first
use through :func:`require_mujoco`, which names the install command when it is missing. See docs/twin.md.
"""

from __future__ import annotations

import importlib
import importlib.util
from typing import Any

MUJOCO_MISSING = ("the sim backend needs MuJoCo: pip install 'morphing-milr[sim]' (or `make test`, which "
                  "installs it)")
"""The message of the ImportError raised when MuJoCo is not installed."""


def _available() -> bool:
    try:
        return importlib.util.find_spec("mujoco") is not None
    except (ImportError, ValueError):  # a blocked or half-imported module
        return False


SIM_AVAILABLE: bool = _available()
"""Whether MuJoCo can be imported here (checked without importing it)."""


def require_mujoco() -> Any:
    """The ``mujoco`` module, or ImportError with the install command."""
    try:
        return importlib.import_module("mujoco")
    except ImportError as exc:
        raise ImportError(MUJOCO_MISSING) from exc


_EXPORTS = {
    "SimRobot": "hardware.sim.robot",
    "SimDivergedError": "hardware.sim.divergence",
    "SimParams": "hardware.sim.model",
    "DEFAULT_PARAMS": "hardware.sim.model",
    "build_model": "hardware.sim.model",
    "model_xml": "hardware.sim.model",
}

__all__ = sorted([*_EXPORTS, "MUJOCO_MISSING", "SIM_AVAILABLE", "require_mujoco"])


def __getattr__(name: str) -> Any:
    module = _EXPORTS.get(name)
    if module is None:
        raise AttributeError(f"module 'hardware.sim' has no attribute {name!r}")
    return getattr(importlib.import_module(module), name)
