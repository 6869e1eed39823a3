"""Arenas of the physics twin: flat ground, a lattice of rigid posts, and the environment-transition course.

Plain values (no MuJoCo here), so the settings, the core, the API and the 3D scene can name and draw an
arena without the ``sim`` extra installed. World frame as in :class:`hardware.interface.WorldTruth`: z up,
the robot starts straight with its head end at the origin and its tail toward -x (head-first is +x).

Every value here is chosen, not measured: the paper names the lattice experiments it builds on (Wang et
al. 2023) but gives no post dimensions. The defaults are sized to this robot (0.70 m long, 6.5 cm
thick): the body starts inside the lattice, in a 0.2 m lane between posts 0.25 m apart, so an undulating
body (1.1 waves of 0.64 m) presses on posts at every bend and gets through only by yielding.

Every value is bounded to a physical range (:data:`ARENA_BOUNDS`, each with its reason; docs/twin.md):
an arena is an input from a file, a flag or an HTTP body, and a friction of 1e308 or a post 1 km wide
would only blow the physics up.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Literal

ArenaKind = Literal["flat", "lattice", "transition"]
ARENA_KINDS: tuple[ArenaKind, ...] = ("flat", "lattice", "transition")

EXTENT_M = 25.0
"""Every post lies within this of the start, in x and in y, metres. The twin's fastest gait covers about
0.03 m/s (0.11 body lengths per cycle at 0.4 Hz), so 25 m is a quarter of an hour of travel, longer than
any scripted trial, while the 3D view still draws the whole course at a visible scale."""


@dataclass(frozen=True)
class ArenaBound:
    """The closed range of one arena value, and why."""

    lo: float
    hi: float
    why: str
    """The reason for the range, quoted when a value is refused."""


ARENA_BOUNDS: dict[str, ArenaBound] = {
    # Textbook tables of sliding friction (e.g. Serway and Beichner, Physics for Scientists and Engineers,
    # Table 5.2) run from about 0.04 (Teflon on Teflon) and 0.01 (lubricated joints) to 1.0 (rubber on
    # dry concrete); 2 leaves room for soft rubbers. MuJoCo stays stable over the whole range (the physics
    # tests run a lattice at 2 with no warning).
    "friction": ArenaBound(0.01, 2.0, "sliding friction of real surfaces: 0.01 lubricated to ~1 rubber on "
                                      "dry concrete"),
    "post_friction": ArenaBound(0.01, 2.0, "sliding friction of real surfaces: 0.01 lubricated to ~1 "
                                           "rubber on dry concrete"),
    # Below 5 cm, less than the body is thick (6.5 cm), a lattice is a wall with slots; beyond 2 m (three
    # body lengths) the body meets one post at a time, not a lattice.
    "spacing_m": ArenaBound(0.05, 2.0, "from under the body's thickness to three body lengths"),
    # A module moves at most about 1.5 m/s (the fastest bend seen, 13 rad/s, at a module's length), 3 mm a
    # 2 ms step: a post 1 cm across still takes three steps to cross, so contact cannot tunnel through it.
    # A post wider than the body is long (0.7 m) is a wall.
    "radius_m": ArenaBound(0.005, 0.5, "thick enough that a step cannot pass through it, narrower than "
                                       "the body is long"),
    # A 1 cm post is a bump the body can ride over, still a contact; above 2 m nothing changes for a body
    # 6.5 cm thick.
    "height_m": ArenaBound(0.01, 2.0, "from a bump to far taller than the body is thick"),
    # Counts: 50 x 50 posts compile in about 50 ms and add about 0.2 ms to a 10 ms tick's physics (measured,
    # docs/twin.md); the extent bound below keeps the course in reach.
    "rows": ArenaBound(1, 50, "a compiled model of at most 2500 posts"),
    "columns": ArenaBound(1, 50, "a compiled model of at most 2500 posts"),
    "start_m": ArenaBound(-EXTENT_M, EXTENT_M, f"the course stays within {EXTENT_M:g} m of the start"),
    "open_m": ArenaBound(0.0, EXTENT_M, f"the course stays within {EXTENT_M:g} m of the start"),
}
"""Every numeric field of :class:`Arena` -> its range, user units (metres, counts, coefficients)."""

_INTEGER_FIELDS = frozenset({"rows", "columns"})


def _shown(value: object) -> str:
    """A refused value as the message shows it: short, whatever was sent."""
    if isinstance(value, int) and not isinstance(value, bool) and value.bit_length() > 64:
        return f"an integer of {value.bit_length()} bits"
    text = repr(value)
    return text if len(text) <= 40 else text[:37] + "..."


def _check(name: str, value: object) -> None:
    """Raise ValueError naming the field, its range (and why) and the value, unless it is in range."""
    b = ARENA_BOUNDS[name]
    integer = name in _INTEGER_FIELDS
    types: tuple[type[int] | type[float], ...] = (int,) if integer else (int, float)
    # Comparisons are exact for any int and false for nan; inf is out of range like any other.
    if not isinstance(value, bool) and isinstance(value, types) and b.lo <= value <= b.hi:
        return
    kind = "an integer" if integer else "a number"
    raise ValueError(f"arena.{name} must be {kind} in [{b.lo:g}, {b.hi:g}] ({b.why}), got {_shown(value)}")


@dataclass(frozen=True)
class Arena:
    """One arena: what the twin builds and the scene draws.

    ``flat``: ground only. ``lattice``: ``rows`` x ``columns`` posts on a square grid of ``spacing_m``,
    the first row ``start_m`` ahead of the head (toward +x), the columns centred on y = 0.
    ``transition``: the same lattice, followed by ``open_m`` of open ground (the course of the paper's
    environment-transition experiment: through the posts, then out onto open ground).

    Every value is checked against :data:`ARENA_BOUNDS` (a ValueError names the field, the range with its
    reason, and the value), whatever the kind, and the whole lattice must lie within :data:`EXTENT_M`.
    """

    kind: ArenaKind = "flat"
    """Which arena: ``flat``, ``lattice`` or ``transition``."""
    friction: float = 0.6
    """Sliding friction coefficient between the body and the ground (isotropic), 0.01 to 2. Chosen, not
    measured."""
    post_friction: float = 0.3
    """Sliding friction coefficient between the body and a post, 0.01 to 2. Chosen, not measured."""
    spacing_m: float = 0.25
    """Centre-to-centre distance of neighbouring posts, metres (0.05 to 2)."""
    radius_m: float = 0.025
    """Post radius, metres (0.005 to 0.5, and under ``spacing_m / 2``: posts must not touch)."""
    rows: int = 8
    """Rows of posts along the direction of travel (+x), 1 to 50."""
    columns: int = 4
    """Posts per row, across the direction of travel (centred on y = 0), 1 to 50. An even number leaves a
    lane on y = 0, where the body starts."""
    start_m: float = -0.6
    """Distance from the head's start to the first row, metres (+x; -25 to 25). The default starts the body
    inside the lattice, in the lane between the middle columns. Negative puts the first rows alongside
    the body (x < 0), so that it starts inside the lattice: on isotropic ground an undulating body barely
    advances (about 0.02 body lengths per cycle in the twin), so one that starts outside may never reach the
    posts. A post must not stand on the straight start pose (the twin refuses such an arena)."""
    height_m: float = 0.15
    """Post height, metres (0.01 to 2; the default is taller than the body is thick: it cannot be
    climbed)."""
    open_m: float = 1.0
    """``transition`` only: length of the open ground after the last row, metres (0 to 25)."""

    def __post_init__(self) -> None:
        if self.kind not in ARENA_KINDS:
            raise ValueError(f"arena.kind must be one of {', '.join(ARENA_KINDS)}, got {_shown(self.kind)}")
        for name in ARENA_BOUNDS:
            _check(name, getattr(self, name))
        if 2 * self.radius_m >= self.spacing_m:
            raise ValueError(f"arena.radius_m must be < spacing_m / 2 = {self.spacing_m / 2:g} (posts would "
                             f"touch), got {self.radius_m!r}")
        far = self.start_m + (self.rows - 1) * self.spacing_m + self.radius_m
        if far > EXTENT_M:
            room = EXTENT_M - self.radius_m - self.start_m
            if room < 0:
                raise ValueError(f"arena.start_m must be <= {EXTENT_M - self.radius_m:g} (the first row's "
                                 f"far edge within the {EXTENT_M:g} m the course may span), got "
                                 f"{self.start_m!r}")
            most = math.floor(room / self.spacing_m) + 1
            raise ValueError(f"arena.rows must be <= {most} with start_m = {self.start_m:g} and spacing_m = "
                             f"{self.spacing_m:g} (the last row would reach x = {far:g} m, past the "
                             f"{EXTENT_M:g} m the course may span), got {self.rows}")
        half = 0.5 * (self.columns - 1) * self.spacing_m + self.radius_m
        if half > EXTENT_M:
            most = math.floor(2 * (EXTENT_M - self.radius_m) / self.spacing_m) + 1
            raise ValueError(f"arena.columns must be <= {most} with spacing_m = {self.spacing_m:g} (the "
                             f"outer posts would reach |y| = {half:g} m, past the {EXTENT_M:g} m the course "
                             f"may span), got {self.columns}")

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
