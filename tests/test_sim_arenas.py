"""Every arena value has a physical bound (``hardware.arenas.ARENA_BOUNDS``), and the refusal names the
field, the bound and the value, whichever way the arena comes in: the dataclass, the ``[sim.arena]`` table
of the robot TOML, a sweep grid, ``PUT /api/arena`` (tests/test_sim_divergence.py, test_sim_server.py)."""

from __future__ import annotations

import math
from dataclasses import replace
from pathlib import Path
from typing import Any

import pytest

from hardware.arenas import ARENA_BOUNDS, EXTENT_M, Arena
from hardware.config import ConfigError
from server.settings import load_settings

pytestmark = pytest.mark.unit

NUMBERS = ("friction", "post_friction", "spacing_m", "radius_m", "height_m", "start_m", "open_m")


def _room(name: str, value: float) -> dict[str, Any]:
    """Other values that leave room for ``name`` at ``value`` (posts apart, the course within bounds)."""
    if name == "radius_m":
        return {"spacing_m": max(0.25, 2.5 * value)}
    if name == "spacing_m":
        return {"radius_m": min(0.025, 0.4 * value), "rows": 2, "columns": 2}
    if name == "start_m":
        return {"rows": 1}
    return {}


@pytest.mark.parametrize("name", sorted(ARENA_BOUNDS))
def test_both_ends_of_every_bound_are_accepted(name: str) -> None:
    b = ARENA_BOUNDS[name]
    for value in (b.lo, b.hi):
        value = int(value) if name in ("rows", "columns") else value
        kw = {name: value, **_room(name, value)}
        if name == "start_m" and value == b.hi:
            kw[name] = value - 0.025  # the first row's far edge at exactly the extent
        assert getattr(Arena(kind="lattice", **kw), name) == kw[name]


def _outside(name: str) -> list[Any]:
    b = ARENA_BOUNDS[name]
    if name in ("rows", "columns"):
        return [0, -1, int(b.hi) + 1, 10**400, 2.0, True, "4", None]
    step = 1e-6 * max(1.0, abs(b.hi))
    return [b.lo - step, b.hi + step, 1e308, -1e308, math.inf, -math.inf, math.nan, True, "0.5", None]


@pytest.mark.parametrize("name", sorted(ARENA_BOUNDS))
def test_a_value_outside_its_bound_is_refused_naming_the_field_the_bound_and_the_value(name: str) -> None:
    b = ARENA_BOUNDS[name]
    kind = "an integer" if name in ("rows", "columns") else "a number"
    for value in _outside(name):
        with pytest.raises(ValueError) as err:
            Arena(kind="lattice", **{name: value})
        message = str(err.value)
        assert message.startswith(f"arena.{name} must be {kind} in [{b.lo:g}, {b.hi:g}] ({b.why}), got "), \
            message
        shown = message.rsplit("got ", 1)[1]
        if isinstance(value, int) and not isinstance(value, bool) and value.bit_length() > 64:
            assert shown == f"an integer of {value.bit_length()} bits"
        else:
            assert shown == repr(value)


def test_flat_ground_checks_its_lattice_values_too() -> None:
    # The kind does not exempt a value: the same file or body may later ask for posts.
    with pytest.raises(ValueError, match=r"^arena\.radius_m must be a number in \[0\.005, 0\.5\]"):
        Arena(kind="flat", radius_m=1e9)


def test_the_course_must_lie_within_its_extent() -> None:
    with pytest.raises(ValueError, match=r"^arena\.rows must be <= 13 with start_m = -0\.6 and spacing_m = 2 "
                                         r"\(the last row would reach x = 97\.5 m, past the 25 m"):
        Arena(kind="lattice", rows=50, spacing_m=2.0, radius_m=0.1)
    with pytest.raises(ValueError, match=r"^arena\.columns must be <= 25 with spacing_m = 2 \(the outer "
                                         r"posts would reach \|y\| = 49\.1 m, past the 25 m.* got 50$"):
        Arena(kind="lattice", rows=1, columns=50, spacing_m=2.0, radius_m=0.1)
    with pytest.raises(ValueError, match=r"^arena\.start_m must be <= 24\.975 .* got 24\.99$"):
        Arena(kind="lattice", rows=1, start_m=24.99)
    far = Arena(kind="lattice", rows=50, columns=50, spacing_m=0.5, start_m=0.0, radius_m=0.2)
    assert max(x for x, _ in far.posts_xy()) + far.radius_m <= EXTENT_M
    assert max(abs(y) for _, y in far.posts_xy()) + far.radius_m <= EXTENT_M


def test_posts_must_not_touch() -> None:
    with pytest.raises(ValueError, match=r"^arena\.radius_m must be < spacing_m / 2 = 0\.1 \(posts would "
                                         r"touch\), got 0\.15$"):
        Arena(kind="lattice", spacing_m=0.2, radius_m=0.15)


def test_a_long_kind_is_shown_short() -> None:
    with pytest.raises(ValueError) as err:
        Arena(kind="x" * 10_000)  # type: ignore[arg-type]
    assert len(str(err.value)) < 120 and str(err.value).endswith("...")


def test_the_defaults_and_the_default_lattice_are_inside_every_bound() -> None:
    for arena in (Arena(), Arena(kind="lattice"), Arena(kind="transition")):
        assert replace(arena) == arena  # re-checked by __post_init__


def test_the_sim_arena_table_of_the_robot_toml_goes_through_the_same_checks(tmp_path: Path) -> None:
    path = tmp_path / "robot.toml"
    path.write_text('[sim.arena]\nkind = "lattice"\nfriction = 1e308\n')
    with pytest.raises(ConfigError) as err:
        load_settings(config_path=path)
    message = str(err.value)
    assert str(path) in message and "[sim]" in message
    assert "arena.friction must be a number in [0.01, 2]" in message and "1e+308" in message
    path.write_text('[sim.arena]\nkind = "lattice"\nrows = 3\n')
    assert load_settings(config_path=path).sim.arena == Arena(kind="lattice", rows=3)
