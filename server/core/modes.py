"""Motion mode and safety state, kept apart, and which commands each allows.

Motion is what the body does (idle, running, transitioning, stopping). Safety is whether it may move
at all (ok, estop, fault). They are separate so that a fault during an e-stop is seen, and so that
leaving the e-stop never forgets a fault. The one ``mode`` string of the state is derived for display.
"""

from __future__ import annotations

from typing import Literal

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
    command_kind,
)
from server.core.errors import Rejected

Motion = Literal["idle", "running", "transitioning", "stopping"]
Safety = Literal["ok", "estop", "fault"]
MOTIONS: tuple[Motion, ...] = ("idle", "running", "transitioning", "stopping")
SAFETIES: tuple[Safety, ...] = ("ok", "estop", "fault")
MODES: tuple[str, ...] = (*MOTIONS, "estop", "fault")
"""Values of the combined display ``mode``."""

MOVING: tuple[Motion, ...] = ("running", "transitioning", "stopping")

_ANY_MOTION = frozenset(MOTIONS)
_ANY_SAFETY = frozenset(SAFETIES)

ALLOWED: dict[type, tuple[frozenset[str], frozenset[str]]] = {
    SetGait: (_ANY_MOTION, frozenset({"ok"})),
    PatchGait: (_ANY_MOTION, frozenset({"ok"})),
    SetMorphology: (frozenset({"idle", "running", "transitioning"}), frozenset({"ok"})),
    Run: (_ANY_MOTION, frozenset({"ok"})),
    Home: (_ANY_MOTION, frozenset({"ok"})),
    Reset: (_ANY_MOTION, frozenset({"estop", "fault"})),
    RebootMotor: (frozenset({"idle"}), _ANY_SAFETY),
    Reconnect: (frozenset({"idle"}), _ANY_SAFETY),
    SetArena: (frozenset({"idle"}), _ANY_SAFETY),
    Stop: (_ANY_MOTION, _ANY_SAFETY),
    EStop: (_ANY_MOTION, _ANY_SAFETY),
}
"""Command type -> (motions, safety states) in which it is accepted. Stop and EStop: always."""

_WHY_SAFETY: dict[str, str] = {
    "estop": "the e-stop is latched; reset it first",
    "fault": "the controller is in fault; clear the cause (reboot the motor or reconnect), then reset",
    "ok": "nothing is latched, so there is nothing to reset",
}
_WHY_MOTION: dict[str, str] = {
    "idle": "the robot is idle",
    "running": "the gait is running; stop it first",
    "transitioning": "a morphology transition is in progress; wait for it or stop",
    "stopping": "a controlled stop is in progress; wait for it to finish",
}


def display_mode(motion: Motion, safety: Safety) -> str:
    """The one mode string users see: the safety state when it is not ok, else the motion."""
    return motion if safety == "ok" else safety


def check_allowed(command: Command, *, motion: Motion, safety: Safety) -> None:
    """Raise ``Rejected("conflict")`` with the reason in plain words unless ``command`` may run now."""
    motions, safeties = ALLOWED[type(command)]
    kind = command_kind(command)
    if safety not in safeties:
        raise Rejected(
            "conflict",
            f"{kind} is not possible in mode {display_mode(motion, safety)}: {_WHY_SAFETY[safety]}",
        )
    if motion not in motions:
        raise Rejected("conflict", f"{kind} is not possible while {motion}: {_WHY_MOTION[motion]}")
