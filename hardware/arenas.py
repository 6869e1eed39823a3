"""Arenas of the physics twin: flat ground, a lattice of rigid posts, and the environment-transition course.

Plain values (no MuJoCo here), so the settings, the core, the API and the 3D scene can name and draw an
arena without the ``sim`` extra installed. World frame as in :class:`hardware.interface.WorldTruth`: z up,
the robot starts straight with its head end at the origin and its tail toward -x (head-first is +x).

Every value here is chosen, not measured: the paper names the lattice experiments it builds on (Wang et
al. 2023) but gives no post dimensions. The defaults are sized to this robot (0.70 m long, 6.5 cm
thick): the body starts inside the lattice, in a 0.2 m lane between posts 0.25 m apart, so an undulating
body (1.1 waves of 0.64 m) presses on posts at every bend and gets through only by yielding.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Literal

ArenaKind = Literal["flat", "lattice", "transition"]
ARENA_KINDS: tuple[str, ...] = ("flat", "lattice", "transition")


@dataclass(frozen=True)
class Arena:
    """One arena: what the twin builds and the scene draws.

    ``flat``: ground only. ``lattice``: ``rows`` x ``columns`` posts on a square grid of ``spacing_m``,
    the first row ``start_m`` ahead of the head (toward +x), the columns centred on y = 0.
    ``transition``: the same lattice, followed by ``open_m`` of open ground (the course of the paper's
    environment-transition experiment: through the posts, then out onto open ground).
    """

    kind: ArenaKind = "flat"
    """Which arena: ``flat``, ``lattice`` or ``transition``."""
    friction: float = 0.6
    """Sliding friction coefficient between the body and the ground (isotropic). Chosen, not measured."""
    post_friction: float = 0.3
    """Sliding friction coefficient between the body and a post. Chosen, not measured."""
    spacing_m: float = 0.25
    """Centre-to-centre distance of neighbouring posts, metres."""
    radius_m: float = 0.025
    """Post radius, metres."""
    rows: int = 8
    """Rows of posts along the direction of travel (+x)."""
    columns: int = 4
    """Posts per row, across the direction of travel (centred on y = 0). An even number leaves a lane on
    y = 0, where the body starts."""
    start_m: float = -0.6
    """Distance from the head's start to the first row, metres (+x). The default starts the body inside the
    lattice, in the lane between the middle columns. Negative puts the first rows alongside
    the body (x < 0), so that it starts inside the lattice: on isotropic ground an undulating body barely
    advances (about 0.02 body lengths per cycle in the twin), so one that starts outside may never reach the
    posts. A post must not stand on the straight start pose (the twin refuses such an arena)."""
    height_m: float = 0.15
    """Post height, metres (taller than the body is thick: they cannot be climbed)."""
    open_m: float = 1.0
    """``transition`` only: length of the open ground after the last row, metres."""

    def __post_init__(self) -> None:
        if self.kind not in ARENA_KINDS:
            raise ValueError(f"arena.kind must be one of {', '.join(ARENA_KINDS)}, got {self.kind!r}")
        for name in ("friction", "post_friction", "spacing_m", "radius_m", "height_m"):
            value = getattr(self, name)
            if isinstance(value, bool) or not isinstance(value, int | float) or not math.isfinite(value) \
                    or value <= 0:
                raise ValueError(f"arena.{name} must be a finite number > 0, got {value!r}")
        if isinstance(self.start_m, bool) or not isinstance(self.start_m, int | float) \
                or not math.isfinite(self.start_m):
            raise ValueError(f"arena.start_m must be a finite number, got {self.start_m!r}")
        if isinstance(self.open_m, bool) or not isinstance(self.open_m, int | float) \
                or not math.isfinite(self.open_m) or self.open_m < 0:
            raise ValueError(f"arena.open_m must be a finite number >= 0, got {self.open_m!r}")
        for name in ("rows", "columns"):
            value = getattr(self, name)
            if isinstance(value, bool) or not isinstance(value, int) or not 1 <= value <= 50:
                raise ValueError(f"arena.{name} must be an integer in [1, 50], got {value!r}")
        if 2 * self.radius_m >= self.spacing_m:
            raise ValueError(f"arena.radius_m must be < spacing_m / 2 = {self.spacing_m / 2:g} (posts would "
                             f"touch), got {self.radius_m!r}")

    @property
    def has_posts(self) -> bool:
        """True for the lattice and the transition course."""
        return self.kind != "flat"

    def posts_xy(self) -> tuple[tuple[float, float], ...]:
        """Centre (x, y) of every post, metres; empty on flat ground."""
        if not self.has_posts:
            return ()
        y0 = -0.5 * (self.columns - 1) * self.spacing_m
        return tuple((self.start_m + r * self.spacing_m, y0 + c * self.spacing_m)
                     for r in range(self.rows) for c in range(self.columns))

    @property
    def lattice_end_m(self) -> float:
        """x of the far edge of the last row, metres (0 on flat ground): past it, the body is through."""
        if not self.has_posts:
            return 0.0
        return self.start_m + (self.rows - 1) * self.spacing_m + self.radius_m


FLAT = Arena()
"""Flat ground, the default arena."""
