"""Command-line flags shared by several ``milr`` subcommands (serve, trial, sweep): the sim backend's."""

from __future__ import annotations

import argparse
from collections.abc import Callable
from typing import Any


def _int(text: str) -> int:
    try:
        return int(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected an integer, got {text!r}") from None


def _float(text: str) -> float:
    try:
        return float(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected a number, got {text!r}") from None


def setting_arg(name: str, *, integer: bool = False) -> Callable[[str], Any]:
    """An argparse type for the setting ``name`` (a dotted name, e.g. ``controller.rate_hz``): the number,
    then the settings layer's own check (``server.settings.check_setting``), so a flag and a TOML value
    are refused alike, with the setting, the bound (and its reason) and the value; argparse exits 2."""

    def parse(text: str) -> Any:
        from server.settings import check_setting

        value = _int(text) if integer else _float(text)
        try:
            return check_setting(name, value)
        except ValueError as exc:
            raise argparse.ArgumentTypeError(str(exc)) from None

    parse.__name__ = name.rpartition(".")[2]  # argparse names the type in some of its messages
    return parse


def bounded_int(lo: int, hi: int, *, why: str) -> Callable[[str], int]:
    """An argparse type for an integer in [lo, hi]; the refusal names the bound, its reason and the value."""

    def parse(text: str) -> int:
        value = _int(text)
        if not lo <= value <= hi:
            raise argparse.ArgumentTypeError(f"must be an integer in [{lo}, {hi}] ({why}), got {value}")
        return value

    return parse


def bounded_float(lo: float, hi: float, *, unit: str, why: str) -> Callable[[str], float]:
    """An argparse type for a number in [lo, hi] (nan and inf refused), naming the bound and the value."""

    def parse(text: str) -> float:
        value = _float(text)
        if not lo <= value <= hi:  # also refuses nan
            raise argparse.ArgumentTypeError(f"must be a number in [{lo:g}, {hi:g}] {unit} ({why}), "
                                             f"got {text}")
        return value

    return parse


def sim_speed_arg(text: str) -> float:
    """``--sim-speed``: a number in (0, 1000] or ``max`` (argparse exits 2 with the bound otherwise)."""
    from server.settings import parse_sim_speed

    try:
        return parse_sim_speed(text)
    except ValueError as exc:
        raise argparse.ArgumentTypeError(str(exc).removeprefix("sim.speed ")) from None


def sim_seed_arg(text: str) -> int:
    seed = _int(text)
    if not 0 <= seed < 2**32:
        raise argparse.ArgumentTypeError(f"must be an integer in [0, 2^32), got {seed}")
    return seed


def add_sim_flags(parser: argparse.ArgumentParser) -> None:
    """``--sim-speed``, ``--sim-seed`` and ``--arena``, shared by ``serve`` and ``trial``."""
    from hardware.arenas import ARENA_KINDS

    parser.add_argument("--sim-speed", type=sim_speed_arg, default=None, metavar="K",
                        help="sim backend: physics seconds per wall second (default 1, real time), or "
                             "'max' (lockstep, as fast as the machine goes)")
    parser.add_argument("--sim-seed", type=sim_seed_arg, default=None, metavar="N",
                        help="sim backend: seed of the twin's small initial perturbations (default 0)")
    parser.add_argument("--arena", choices=ARENA_KINDS, default=None,
                        help="sim backend: flat ground (default), a post lattice, or the "
                             "environment-transition course (lattice, then open ground)")


def sim_flags(args: argparse.Namespace) -> dict[str, object]:
    """The settings the sim flags set (None: not given)."""
    return {"sim.speed": args.sim_speed, "sim.seed": args.sim_seed, "sim.arena": args.arena}
