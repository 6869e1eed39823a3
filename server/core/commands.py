"""The commands the controller accepts: frozen SI values, the same from every front end.

A front end (REST, the WebSocket, the viser panel, a script) builds one of these from its own input
and hands it to ``Controller.submit``, which validates it (``server.core.validate``) before queueing it
for the gait thread. Nothing here checks anything: a command is only what was asked.
"""

from __future__ import annotations

from concurrent.futures import Future
from dataclasses import dataclass, field

import kinematics as kin
from hardware.arenas import Arena


@dataclass(frozen=True)
class SetGait:
    """Replace the gait (name and every parameter)."""

    gait: kin.GaitParams
    transition: str | None = None
    """How to reorient if the new gait needs other planes: ``home`` or ``compliant``; None: the default."""


@dataclass(frozen=True)
class PatchGait:
    """Change some gait parameters live: ``(GaitParams attribute, SI value)`` pairs."""

    changes: tuple[tuple[str, object], ...]
    """A number, a per-joint tuple or a bool per attribute, as asked (``validate.patched`` checks them)."""


@dataclass(frozen=True)
class SetMorphology:
    """Move the bending planes (absolute, head frame, rad) through the transition sequence."""

    name: str
    """Morphology name (``kinematics.MORPHOLOGIES``), or ``"custom"`` with ``beta``."""
    beta: tuple[float, ...] | None = None
    """Absolute bending-plane angle per joint, rad; None for a named morphology."""
    transition: str | None = None
    """``home`` or ``compliant`` (paper Sec. IV-C); None: the configured default."""


@dataclass(frozen=True)
class Run:
    """Start (or resume) the gait."""

    transition: str | None = None
    """How to reorient if the gait needs other planes first; None: the configured default."""


@dataclass(frozen=True)
class Stop:
    """Controlled stop: amplitudes ramp to zero and the robot holds. Needs no lease."""


@dataclass(frozen=True)
class EStop:
    """Cable torque off at once, latched until Reset. Needs no lease, is never refused."""


@dataclass(frozen=True)
class Home:
    """Straight joints and aligned planes (all beta 0) through the transition, then idle."""

    transition: str | None = None
    """``home`` or ``compliant``; None: the configured default."""


@dataclass(frozen=True)
class Reset:
    """Leave e-stop or fault: torque the cables back on and hold the measured pose."""

    done: Future[str] = field(default_factory=Future, compare=False)
    """Resolved by the gait thread with the new mode, or with the error."""


@dataclass(frozen=True)
class RebootMotor:
    """Reboot one motor (clears a latched hardware error)."""

    motor_id: int
    done: Future[str] = field(default_factory=Future, compare=False)


@dataclass(frozen=True)
class Reconnect:
    """Close and reopen the port, then redo the connection checks."""

    done: Future[str] = field(default_factory=Future, compare=False)


@dataclass(frozen=True)
class SetArena:
    """Rebuild the physics twin's world with another arena; the body starts again from the start pose."""

    arena: Arena
    done: Future[str] = field(default_factory=Future, compare=False)


Command = (SetGait | PatchGait | SetMorphology | Run | Stop | EStop | Reset | Home | RebootMotor | Reconnect
           | SetArena)
"""Everything ``Controller.submit`` accepts."""

LEASED: tuple[type, ...] = (SetGait, PatchGait, SetMorphology, Run, Home, Reset, RebootMotor, Reconnect,
                            SetArena)
"""Commands that can start or change motion, or re-arm the robot: only the lease holder may send them."""

Reply = Reset | RebootMotor | Reconnect | SetArena
"""Commands whose caller waits for the gait thread's answer (``done``)."""


def command_kind(command: Command) -> str:
    """Short name of a command for logs and the state's ``last_command``."""
    return type(command).__name__


@dataclass(frozen=True)
class Queued:
    """A command accepted by ``submit``, waiting for the next tick."""

    seq: int
    """Sequence number returned to the caller."""
    command: Command
    """The validated command (SI units)."""
    source: str
    """Who sent it (``api:host:port``, ``viser:<client>``, ``script``, ``deadman``, ``shutdown``)."""
    submitted_t: float
    """Controller clock when it was accepted, s."""
    lease_id: str | None = None
    """The lease a leased command was sent under: it is applied only while that lease is still the live
    one, and motion it starts belongs to that lease (None for Stop, EStop and the loop's own commands)."""
