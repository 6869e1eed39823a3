"""The real-time core: commands, validation, the motion planner, safety, the gait loop and the snapshot.

It depends on the standard library, numpy, ``kinematics`` and ``hardware`` only: no web or 3D library,
no HTTP status or URL in any message. Every front end is a thin client of :class:`Controller`.
"""

from __future__ import annotations

from server.core.commands import (
    Command,
    EStop,
    Home,
    PatchGait,
    RebootMotor,
    Reconnect,
    Reset,
    Run,
    SetArena,
    SetGait,
    SetMorphology,
    Stop,
)
from server.core.config import ControllerConfig
from server.core.controller import Controller
from server.core.errors import Rejected
from server.core.safety import LeaseGrant
from server.core.state import MotorIds, State, user_dict

__all__ = [
    "Command",
    "Controller",
    "ControllerConfig",
    "EStop",
    "Home",
    "LeaseGrant",
    "MotorIds",
    "PatchGait",
    "RebootMotor",
    "Reconnect",
    "Rejected",
    "Reset",
    "Run",
    "SetArena",
    "SetGait",
    "SetMorphology",
    "State",
    "Stop",
    "user_dict",
]
