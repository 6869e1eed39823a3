"""What each robot backend can do, declared in one place: the rest of the code asks a backend's traits
("does it have an arena?", "is it the lab's robot?") instead of recognising it by name.

A new backend is one entry here, one branch in :func:`hardware.factory.make_robot` (how it is built) and
one in ``server.app.build``; every check elsewhere reads its traits.
"""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import dataclass
from types import MappingProxyType
from typing import Literal

Backend = Literal["emulator", "dynamixel", "sim", "fake"]


@dataclass(frozen=True, kw_only=True)
class BackendTraits:
    """One backend's capabilities."""

    name: Backend
    summary: str
    """What it is, for messages and ``--help``."""
    real_hardware: bool
    """It drives the lab's servos: one robot, so never many runs at once (sweeps refuse it), it needs a
    serial device, and a refused real-time priority costs ticks that matter (said loudly)."""
    world_truth: bool
    """Every read carries the ground truth (``WorldTruth``): the State's ``world``."""
    arenas: bool
    """It has an arena (ground, posts) that ``SetArena`` / ``PUT /api/arena`` may rebuild."""
    faster_than_real_time: bool
    """Its time can run K times the wall clock, or in lockstep with the loop, through ``sim.speed``."""
    lockstep_setting: bool
    """It takes the ``lockstep`` setting (the emulator's step clock; the twin's is ``sim.speed = "max"``)."""
    seeded: bool
    """Its runs take a seed (``sim.seed``: the twin's small initial perturbations)."""


BACKENDS: Mapping[str, BackendTraits] = MappingProxyType({
    "emulator": BackendTraits(
        name="emulator", summary="the Protocol 2.0 emulator on a pty", real_hardware=False, world_truth=False,
        arenas=False, faster_than_real_time=False, lockstep_setting=True, seeded=False),
    "dynamixel": BackendTraits(
        name="dynamixel", summary="the robot's servos behind a U2D2", real_hardware=True, world_truth=False,
        arenas=False, faster_than_real_time=False, lockstep_setting=False, seeded=False),
    "sim": BackendTraits(
        name="sim", summary="the MuJoCo physics twin", real_hardware=False, world_truth=True, arenas=True,
        faster_than_real_time=True, lockstep_setting=False, seeded=True),
    # For tests only: not on the command line. Its lockstep is the ``lockstep`` setting, like the
    # emulator's (it does not read sim.speed, so it is not faster_than_real_time in that field's sense).
    "fake": BackendTraits(
        name="fake", summary="the in-memory fake robot (tests only)", real_hardware=False, world_truth=False,
        arenas=False, faster_than_real_time=False, lockstep_setting=True, seeded=False),
})
"""Backend name -> its traits, in the order ``--backend`` lists them."""


def traits(name: str) -> BackendTraits:
    """The traits of backend ``name``; ValueError naming the known backends otherwise."""
    found = BACKENDS.get(name)
    if found is None:
        raise ValueError(f"backend must be one of {', '.join(BACKENDS)}, got {name!r}")
    return found


def with_trait(trait: str) -> tuple[str, ...]:
    """The backends that have ``trait`` (a boolean field of :class:`BackendTraits`), for messages."""
    return tuple(name for name, t in BACKENDS.items() if getattr(t, trait))
