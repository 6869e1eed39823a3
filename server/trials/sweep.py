"""Sweeps: the grid file of ``milr sweep GRID.toml`` and its points.

A grid file names a base trial script (the format of ``examples/trials``), the axes to sweep (gait
parameters in the API's units, arena fields, controller settings, seeds) and how the runs go (backend, sim
speed, cycles). :func:`load_grid` checks the file's own keys and values and expands it: the points are the
cartesian product of the axes in file order (the last axis varies fastest), each with a stable
``point_id`` and its whole script. A bad grid is a :class:`GridError` naming the file, the key and the
value. Each point's settings and script are then checked through the console's own checks by
``server.sweep_exec.check_grid`` (the top layer: it needs the settings), before anything runs. The rows
and the table are in :mod:`server.trials.sweep_table`; the format in docs/sweeps.md.
"""

from __future__ import annotations

import copy
import itertools
import math
import tomllib
from collections.abc import Iterable, Mapping, Sequence
from dataclasses import dataclass, fields
from pathlib import Path
from typing import Any

from hardware.arenas import Arena
from hardware.backends import BACKENDS as BACKEND_TRAITS
from hardware.backends import traits
from hardware.config import TomlTooLargeError, read_toml_text
from server.core.bounds import GAIT_NAMES, GAIT_OPTIONS, PARAM_BOUNDS
from server.core.config import ControllerConfig

BACKENDS = tuple(name for name, t in BACKEND_TRAITS.items() if not t.real_hardware)
"""Backends a sweep may run on: the emulator or the twin (the default); never the one real robot, many times
at once."""
MAX_POINTS = 100_000
"""Largest grid :func:`load_grid` expands."""

_TOP_KEYS = ("name", "notes", "script", "sweep", "grid")
_SWEEP_KEYS = ("backend", "speed", "cycles", "config", "metrics", "arena")
_ARENA_FIELDS = tuple(f.name for f in fields(Arena))
_CONTROLLER_FIELDS = tuple(f.name for f in fields(ControllerConfig))
_GAIT_AXES = ("gait", *PARAM_BOUNDS, *GAIT_OPTIONS)


class GridError(ValueError):
    """A grid that cannot run: the file, the key (dotted, as in the file) and what is wrong with the value."""

    def __init__(self, path: Path | str, key: str | None, message: str) -> None:
        super().__init__(f"{path}: {key}: {message}" if key else f"{path}: {message}")
        self.path = Path(path)
        self.key = key
        self.message = message


@dataclass(frozen=True)
class Axis:
    """One swept key and its values, in file order."""

    key: str
    """``G``, ``A_deg`` ... (every gait step that takes it), ``gait``, ``arena.<field>``,
    ``settings.<controller field>`` or ``seed``."""
    values: tuple[Any, ...]


@dataclass(frozen=True)
class Point:
    """One run of the grid: its parameters, its whole script and its settings (all picklable)."""

    index: int
    point_id: str
    params: tuple[tuple[str, Any], ...]
    """(axis key, value) in axis order."""
    script_toml: str
    """The point's trial script, complete (written as ``runs/<point_id>/script.toml``)."""
    settings: tuple[tuple[str, Any], ...]
    """``load_settings`` overrides: ``backend`` and the ``sim.*`` settings (``sim.arena`` as field pairs)."""

    def overrides(self) -> dict[str, Any]:
        """The settings as ``load_settings`` overrides."""
        return {k: dict(v) if k == "sim.arena" else v for k, v in self.settings}

    def label(self) -> str:
        """``G=0.5, seed=2`` (the point's parameters, for messages)."""
        return ", ".join(f"{k}={cell(v)}" for k, v in self.params) or "the base script"


@dataclass(frozen=True)
class Grid:
    """A checked grid file."""

    path: Path
    name: str
    notes: str
    backend: str
    speed: float | None
    """Sim speed (math.inf: lockstep, as fast as possible); None on the emulator."""
    cycles: float | None
    """Length of every gait step, cycles (None: each step's own length)."""
    config_path: Path | None
    """The robot TOML every run uses (None: the built-in robot)."""
    metrics: tuple[str, ...]
    """CSV columns to plot (empty: the world metrics the rows have, see :func:`default_metrics`)."""
    script_name: str
    axes: tuple[Axis, ...]
    points: tuple[Point, ...]

    @property
    def swept(self) -> tuple[str, ...]:
        """The axis keys, in order (the CSV's parameter columns)."""
        return tuple(a.key for a in self.axes)


def cell(value: Any) -> str:
    """A value as one CSV cell: numbers as Python prints them, lists joined with ``;``, None empty."""
    if value is None:
        return ""
    if isinstance(value, bool):
        return "true" if value else "false"
    if isinstance(value, list | tuple):
        return ";".join(cell(v) for v in value)
    if isinstance(value, float):
        return "max" if value == math.inf else repr(round(value, 6) + 0.0)
    return str(value)


def plain(value: Any) -> Any:
    """TOML values with lists as tuples (immutable, comparable)."""
    return tuple(plain(v) for v in value) if isinstance(value, list) else value


def _toml_value(value: Any) -> Any:
    return [_toml_value(v) for v in value] if isinstance(value, tuple) else value


def _flatten(table: Mapping[str, Any], prefix: str = "") -> Iterable[tuple[str, Any]]:
    """``[grid]`` with its dotted and sub-table keys flattened (``arena.spacing_m``), in file order."""
    for key, value in table.items():
        name = f"{prefix}{key}"
        if isinstance(value, Mapping):
            yield from _flatten(value, f"{name}.")
        else:
            yield name, value


# ---------------------------------------------------------------------------------------------- the file


def load_grid(path: Path | str, *, config_path: Path | None = None) -> Grid:
    """Read, check and expand the grid at ``path``; ``config_path`` (``--config``) replaces the file's
    ``[sweep] config``. Raises GridError."""
    p = Path(path)
    try:
        raw = tomllib.loads(read_toml_text(p))  # size-bounded first (hardware.config.MAX_TOML_BYTES)
    except TomlTooLargeError as exc:
        raise GridError(p, None, str(exc)) from None
    except OSError as exc:
        raise GridError(p, None, f"cannot read the grid: {exc.strerror or exc}") from None
    except UnicodeDecodeError as exc:
        raise GridError(p, None, f"not UTF-8 text: {exc}") from None
    except tomllib.TOMLDecodeError as exc:
        raise GridError(p, None, f"not valid TOML: {exc}") from None
    return parse_grid(raw, path=p, config_path=config_path)


def parse_grid(raw: Mapping[str, Any], *, path: Path, config_path: Path | None = None) -> Grid:
    """The checked, expanded grid of an already-parsed TOML document (see :func:`load_grid`)."""
    _known(raw, _TOP_KEYS, path=path, where="the grid's top level", prefix="")
    name = raw.get("name", path.stem)
    if not isinstance(name, str) or not name.strip():
        raise GridError(path, "name", f"must be a non-empty string, got {name!r}")
    notes = raw.get("notes", "")
    if not isinstance(notes, str):
        raise GridError(path, "notes", f"must be a string, got {notes!r}")
    options = raw.get("sweep", {})
    if not isinstance(options, Mapping):
        raise GridError(path, "sweep", f"must be a table, got {options!r:.80}")
    _known(options, _SWEEP_KEYS, path=path, where="[sweep]", prefix="sweep.")
    backend = options.get("backend", "sim")
    if backend not in BACKENDS:
        raise GridError(path, "sweep.backend", f"must be one of {', '.join(BACKENDS)}, got {backend!r}")
    speed = _speed(options, backend, path)
    cycles = _cycles(options.get("cycles"), path)
    config = _config(options.get("config"), config_path, path)
    metrics = options.get("metrics", [])
    if not isinstance(metrics, list) or not all(isinstance(m, str) and m for m in metrics):
        raise GridError(path, "sweep.metrics", f"must be a list of CSV column names, got {metrics!r:.80}")
    base_arena = options.get("arena", {})
    if not isinstance(base_arena, Mapping):
        raise GridError(path, "sweep.arena", f"must be a table of arena fields, got {base_arena!r:.80}")
    _known(base_arena, _ARENA_FIELDS, path=path, where="[sweep.arena]", prefix="sweep.arena.")
    if base_arena and not traits(backend).arenas:
        raise GridError(path, "sweep.arena", f"an arena needs backend = \"sim\", got {backend!r}")
    script = _base_script(raw.get("script"), path)
    axes = _axes(raw.get("grid", {}), path=path, backend=backend, script=script)
    count = math.prod(len(a.values) for a in axes)
    if count > MAX_POINTS:
        raise GridError(path, "grid", f"{count} points; at most {MAX_POINTS} (split the study)")
    points = _expand(axes, script=script, path=path, backend=backend, speed=speed, cycles=cycles,
                     base_arena=dict(base_arena))
    return Grid(path=path, name=name.strip(), notes=notes, backend=backend, speed=speed, cycles=cycles,
                config_path=config, metrics=tuple(metrics), script_name=str(script.get("name", "")),
                axes=axes, points=points)


def _known(table: Mapping[str, Any], known: Sequence[str], *, path: Path, where: str, prefix: str) -> None:
    for key in table:
        if key not in known:
            raise GridError(path, f"{prefix}{key}", f"unknown key in {where}; known keys: {', '.join(known)}")


def _speed(options: Mapping[str, Any], backend: str, path: Path) -> float | None:
    """``max`` as math.inf, a number as it is: its range is the settings' (``check_grid``)."""
    if not traits(backend).faster_than_real_time:
        if "speed" in options:
            raise GridError(path, "sweep.speed", f"the speed is the sim backend's; backend is {backend!r}")
        return None
    value = options.get("speed", "max")
    if isinstance(value, str) and value.strip().lower() == "max":
        return math.inf
    if isinstance(value, bool) or not isinstance(value, int | float):
        raise GridError(path, "sweep.speed", f"must be \"max\" or physics seconds per wall second, "
                        f"got {value!r}")
    return float(value)


def _cycles(value: Any, path: Path) -> float | None:
    from server.trials.script import MAX_CYCLES

    if value is None:
        return None
    if isinstance(value, bool) or not isinstance(value, int | float) or not 0 < value <= MAX_CYCLES:
        raise GridError(path, "sweep.cycles", f"must be a number > 0 and <= {MAX_CYCLES:g}, got {value!r}")
    return float(value)


def _config(value: Any, flag: Path | None, path: Path) -> Path | None:
    if flag is not None:
        key, config = "--config", Path(flag)
    elif value is None:
        return None
    elif not isinstance(value, str) or not value:
        raise GridError(path, "sweep.config", f"must be the path of a robot TOML, got {value!r}")
    else:
        key, config = "sweep.config", path.parent / value
    # Every run reads this file, perhaps on another machine: it must exist here (no silent defaults).
    if not config.is_file():
        raise GridError(path, key, f"robot config {str(config)!r} is not a file")
    return config


def _base_script(value: Any, path: Path) -> dict[str, Any]:
    from server.trials.script import ScriptError, read_script

    if isinstance(value, str):
        try:
            return read_script(path.parent / value)
        except ScriptError as exc:
            raise GridError(path, "script", str(exc)) from None
    if isinstance(value, Mapping):
        return copy.deepcopy(dict(value))
    if value is None:
        raise GridError(path, "script", "the base trial script is missing: script = \"PATH.toml\" "
                        "(relative to this file) or an inline [script] table")
    raise GridError(path, "script", f"must be a path or a [script] table, got {value!r:.80}")


def _gait_steps(script: Mapping[str, Any]) -> list[dict[str, Any]]:
    steps = script.get("step")
    return [s for s in steps if isinstance(s, dict) and "gait" in s] if isinstance(steps, list) else []


def _takes(step: Mapping[str, Any], key: str) -> bool:
    """Whether a gait step's gait uses the API field ``key`` (the bounds table's gaits)."""
    bound = PARAM_BOUNDS.get(key)
    return bound is None or step.get("gait") in bound.gaits


def _axes(table: Any, *, path: Path, backend: str, script: Mapping[str, Any]) -> tuple[Axis, ...]:
    if not isinstance(table, Mapping):
        raise GridError(path, "grid", f"must be a table of axes (key = [values]), got {table!r:.80}")
    axes = []
    gait_steps = _gait_steps(script)
    swept_gaits = table.get("gait")
    gaits = ({str(g) for g in swept_gaits} if isinstance(swept_gaits, list)
             else {str(s.get("gait")) for s in gait_steps})
    for key, values in _flatten(table):
        where = f"grid.{key}"
        head, _, field = key.partition(".")
        if key in _GAIT_AXES:
            if not gait_steps:
                raise GridError(path, where, "the base script has no gait step to set it on")
            if key != "gait" and not any(_takes({"gait": g}, key) for g in gaits):
                raise GridError(path, where, f"no gait step of the base script takes {key} "
                                f"(its gaits: {', '.join(sorted(gaits))}; {key} is for "
                                f"{', '.join(PARAM_BOUNDS[key].gaits)})")
            if key == "G" and any(isinstance(s, dict) and "G" in s and "gait" not in s
                                  for s in script.get("step", [])):
                raise GridError(path, where, "the base script has G steps (a compliance change on the "
                                "running gait), so a swept G is ambiguous; set G in its gait steps instead")
        elif head == "arena" and field:
            if field not in _ARENA_FIELDS:
                raise GridError(path, where, f"unknown arena field; known: {', '.join(_ARENA_FIELDS)}")
            if not traits(backend).arenas:
                raise GridError(path, where, f"an arena needs backend = \"sim\", got {backend!r}")
        elif head == "settings" and field:
            if field not in _CONTROLLER_FIELDS:
                raise GridError(path, where, "unknown controller setting; known: "
                                f"{', '.join(_CONTROLLER_FIELDS)}")
        elif key != "seed":
            raise GridError(path, where, f"unknown axis; known: {', '.join(_GAIT_AXES)}, arena.<field>, "
                            "settings.<controller field>, seed")
        if not isinstance(values, list) or not values:
            raise GridError(path, where, "must be a non-empty list of values (one per point), "
                            f"got {values!r:.80}")
        given = tuple(plain(v) for v in values)
        for i, v in enumerate(given):
            if v in given[:i]:
                raise GridError(path, where, f"the value {cell(v)} is given twice")
        if key == "seed":
            for v in given:
                if isinstance(v, bool) or not isinstance(v, int) or not 0 <= v < 2**32:
                    raise GridError(path, where, f"seeds must be integers in [0, 2^32), got {v!r}")
        if key == "gait":
            for v in given:
                if v not in GAIT_NAMES:
                    raise GridError(path, where, f"must be one of {', '.join(GAIT_NAMES)}, got {v!r}")
        axes.append(Axis(key=key, values=given))
    return tuple(axes)


# ---------------------------------------------------------------------------------------------- expansion


def _expand(axes: tuple[Axis, ...], *, script: Mapping[str, Any], path: Path, backend: str,
            speed: float | None, cycles: float | None, base_arena: dict[str, Any]) -> tuple[Point, ...]:
    import tomli_w

    from server.trials.script import NAME_MAX

    combos = list(itertools.product(*(a.values for a in axes)))
    width = max(4, len(str(len(combos) - 1)))
    points = []
    for index, combo in enumerate(combos):
        pid = f"p{index:0{width}d}"
        params = tuple((a.key, v) for a, v in zip(axes, combo, strict=True))
        point_script = _apply(script, params, cycles=cycles)
        base_name = point_script.get("name")
        if isinstance(base_name, str) and base_name.strip():
            # The trial's name (and id slug) says which point it is; the script's name comes first.
            point_script["name"] = f"{base_name.strip()[:NAME_MAX - len(pid) - 1]} {pid}"
        settings: list[tuple[str, Any]] = [("backend", backend)]
        if traits(backend).arenas:
            swept = {k.removeprefix("arena."): v for k, v in params if k.startswith("arena.")}
            arena = {**base_arena, **swept}
            settings.append(("sim.speed", speed))
            if arena:
                try:
                    Arena(**arena)
                except (TypeError, ValueError) as exc:
                    raise GridError(path, _arena_key(str(exc), params),
                                    f"point {pid} ({_label(params)}): {exc}") from None
                settings.append(("sim.arena", tuple(arena.items())))
        seed = dict(params).get("seed")
        if seed is not None and traits(backend).seeded:
            settings.append(("sim.seed", seed))
        try:
            text = tomli_w.dumps(_toml_value_tree(point_script))
        except (TypeError, ValueError) as exc:
            raise GridError(path, "script", f"point {pid}: cannot be written as TOML: {exc}") from None
        points.append(Point(index=index, point_id=pid, params=params, script_toml=text,
                            settings=tuple(settings)))
    return tuple(points)


def _label(params: tuple[tuple[str, Any], ...]) -> str:
    return ", ".join(f"{k}={cell(v)}" for k, v in params) or "the base script"


def _arena_key(message: str, params: tuple[tuple[str, Any], ...]) -> str:
    """The grid key an Arena error is about (``arena.radius_m must ...``): the axis when swept."""
    field = message.split(" ", 1)[0]
    return f"grid.{field}" if any(k == field for k, _ in params) else "sweep.arena"


def _toml_value_tree(value: Any) -> Any:
    if isinstance(value, Mapping):
        return {k: _toml_value_tree(v) for k, v in value.items()}
    if isinstance(value, list | tuple):
        return [_toml_value_tree(v) for v in value]
    return value


def _apply(script: Mapping[str, Any], params: tuple[tuple[str, Any], ...], *,
           cycles: float | None) -> dict[str, Any]:
    """The base script with the point's values set: gait fields on every gait step that takes them,
    controller settings in ``[settings]``; ``cycles`` replaces each gait step's length."""
    out = copy.deepcopy(dict(script))
    steps = _gait_steps(out)
    values = dict(params)
    if "gait" in values:
        for step in steps:
            step["gait"] = values["gait"]
    for key, value in params:
        if key in _GAIT_AXES and key != "gait":
            for step in steps:
                if _takes(step, key):
                    step[key] = _toml_value(value)
        elif key.startswith("settings."):
            table = out.setdefault("settings", {})
            if isinstance(table, dict):  # anything else: parse_script names it
                table[key.removeprefix("settings.")] = _toml_value(value)
    if cycles is not None:
        for step in steps:
            step.pop("seconds", None)
            step["cycles"] = cycles
    return out
