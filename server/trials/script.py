"""Trial scripts: a TOML file of steps (gait, morphology, G, wait), parsed and checked before anything moves.

Every gait value goes through the core's own checks (``server.core.validate``: the bounds table, the bend
limit, motor-speed feasibility), so a script gets exactly the API's message for the same value; the
script's own fields (durations, step kinds, ``[settings]``) are checked here. Any error is a
:class:`ScriptError` naming the file, the step (1-based) and the field. The format is documented in
``docs/trials.md`` ("Scripted trials").
"""

from __future__ import annotations

import math
import tomllib
from collections.abc import Mapping
from dataclasses import dataclass, fields
from pathlib import Path
from types import MappingProxyType
from typing import Any

import kinematics as kin
from hardware.config import TomlTooLargeError, read_toml_text
from server.core.bounds import BETA_BOUND, GAIT_NAMES, GAIT_OPTIONS, PARAM_BOUNDS, default_gait, gait_to_user
from server.core.commands import SetMorphology
from server.core.config import TRANSITION_MODES, ControllerConfig
from server.core.errors import Rejected
from server.core.validate import check_gait, gait_from_user, morphology, patched, user_changes

MAX_CYCLES = 10_000.0
"""Longest step in cycles a script may ask for (a typo guard, not a physical limit)."""
MAX_SECONDS = 86_400.0
"""Longest step or wait in seconds (one day)."""
NAME_MAX = 64
"""Longest trial name, characters."""

_TOP_KEYS = ("name", "notes", "tolerance_deg", "settings", "step")
_DURATION_KEYS = ("cycles", "seconds")
_GAIT_KEYS = ("gait", "transition", *_DURATION_KEYS, *PARAM_BOUNDS, *GAIT_OPTIONS)
_MORPH_KEYS = ("morphology", "beta_deg", "transition")
_G_KEYS = ("G", *_DURATION_KEYS)
_WAIT_KEYS = ("wait",)
_STOP_KEYS = ("stop",)
_CONTROLLER_FIELDS = tuple(f.name for f in fields(ControllerConfig))


class ScriptError(ValueError):
    """A script that cannot run: the file, the step (None: the script's top level) and the field."""

    def __init__(self, path: Path | str, message: str, *, step: int | None = None,
                 field: str | None = None) -> None:
        where = str(path) if step is None else f"{path}: step {step}"
        text = message if field is None or message.startswith(field) else f"{field}: {message}"
        super().__init__(f"{where}: {text}")
        self.path = Path(path)
        self.step = step
        self.field = field
        self.message = text


@dataclass(frozen=True)
class GaitStep:
    """Set the whole gait (omitted parameters take the API's defaults) and run it for a while."""

    gait: kin.GaitParams
    transition: str | None
    cycles: float | None
    """Full-amplitude cycles of the joint wave (1/omega each) to run, or None to run ``seconds``."""
    seconds: float | None


@dataclass(frozen=True)
class MorphologyStep:
    """Move the bending planes; the step lasts as long as the transition."""

    name: str
    """A morphology name, or ``custom`` with ``beta``."""
    beta: tuple[float, ...]
    """Absolute plane angles, rad (resolved from the name)."""
    transition: str | None


@dataclass(frozen=True)
class ComplianceStep:
    """Change G (one value or one per joint) on the current gait, then optionally hold."""

    G: float | tuple[float, ...]
    cycles: float | None
    seconds: float | None


@dataclass(frozen=True)
class WaitStep:
    """Let the robot carry on as it is for ``seconds``."""

    seconds: float


@dataclass(frozen=True)
class StopStep:
    """A controlled stop: the wave ramps out, the body ends straight, idle (the planes stay)."""


Step = GaitStep | MorphologyStep | ComplianceStep | WaitStep | StopStep


@dataclass(frozen=True)
class TrialScript:
    """A parsed and checked script."""

    path: Path
    name: str
    notes: str
    tolerance_deg: float | None
    """The report's tolerance, deg (None: the report's default, 5)."""
    settings: Mapping[str, Any]
    """Controller-setting overrides (``ControllerConfig`` field -> value); ``deadman_s`` is always 0."""
    steps: tuple[Step, ...]


def describe(step: Step) -> str:
    """A short label for the progress bar and logs."""
    if isinstance(step, GaitStep):
        return step.gait.name
    if isinstance(step, MorphologyStep):
        return f"morphology {step.name}"
    if isinstance(step, ComplianceStep):
        g = PARAM_BOUNDS["G"].from_si(step.G)
        return f"G = {g}"
    return "stop" if isinstance(step, StopStep) else "wait"


def read_script(path: Path | str) -> dict[str, Any]:
    """The raw TOML of a script (ScriptError when it cannot be read or parsed)."""
    p = Path(path)
    try:
        text = read_toml_text(p)  # size-bounded before it is parsed (hardware.config.MAX_TOML_BYTES)
    except TomlTooLargeError as exc:
        raise ScriptError(p, str(exc)) from None
    except OSError as exc:
        raise ScriptError(p, f"cannot read the script: {exc.strerror or exc}") from None
    except UnicodeDecodeError as exc:
        raise ScriptError(p, f"not UTF-8 text: {exc}") from None
    try:
        return tomllib.loads(text)
    except tomllib.TOMLDecodeError as exc:
        raise ScriptError(p, f"not valid TOML: {exc}") from None


def load_script(path: Path | str, *, geometry: kin.RobotGeometry | None = None,
                speed_margin: float | None = None) -> TrialScript:
    """Parse and check the script at ``path`` for a robot of ``geometry`` whose motors may use
    ``speed_margin`` of their no-load speed (defaults: the built-in geometry, and the script's own
    ``[settings] speed_margin`` or the controller's default)."""
    p = Path(path)
    raw = read_script(p)
    return parse_script(raw, path=p, geometry=geometry, speed_margin=speed_margin)


def parse_script(raw: Mapping[str, Any], *, path: Path, geometry: kin.RobotGeometry | None = None,
                 speed_margin: float | None = None) -> TrialScript:
    """The checked script of an already-parsed TOML document (see :func:`load_script`)."""
    _unknown(raw, _TOP_KEYS, path=path, where="the script's top level")
    name = raw.get("name")
    if not isinstance(name, str) or not name.strip() or len(name) > NAME_MAX:
        raise ScriptError(path, f"name must be a string of 1 to {NAME_MAX} characters, got {name!r}",
                          field="name")
    notes = raw.get("notes", "")
    if not isinstance(notes, str):
        raise ScriptError(path, f"notes must be a string, got {notes!r}", field="notes")
    tolerance = raw.get("tolerance_deg")
    if tolerance is not None:
        tolerance = _positive(tolerance, hi=45.0, path=path, step=None, field="tolerance_deg")
    settings = parse_settings(raw.get("settings", {}), path=path)
    geometry = geometry or kin.RobotGeometry()
    margin = speed_margin if speed_margin is not None else settings.get(
        "speed_margin", ControllerConfig().speed_margin)
    entries = raw.get("step")
    if not isinstance(entries, list) or not entries:
        raise ScriptError(path, "step must be a non-empty array of tables ([[step]] entries), "
                          f"got {entries!r:.80}", field="step")
    target = default_gait()  # the controller's target when a trial starts
    steps: list[Step] = []
    for number, entry in enumerate(entries, start=1):
        if not isinstance(entry, Mapping):
            raise ScriptError(path, f"each step must be a table, got {entry!r:.80}", step=number,
                              field="step")
        try:
            step, target = _step(entry, target=target, geometry=geometry, margin=margin)
        except Rejected as exc:
            raise ScriptError(path, exc.message, step=number, field=exc.field) from None
        except _FieldError as exc:
            raise ScriptError(path, exc.message, step=number, field=exc.field) from None
        steps.append(step)
    return TrialScript(path=path, name=name.strip(), notes=notes, tolerance_deg=tolerance,
                       settings=MappingProxyType(settings), steps=tuple(steps))


class _FieldError(Exception):
    def __init__(self, field: str, message: str) -> None:
        super().__init__(message)
        self.field = field
        self.message = message


def _unknown(table: Mapping[str, Any], known: tuple[str, ...], *, path: Path, where: str,
             step: int | None = None) -> None:
    for key in table:
        if key not in known:
            raise ScriptError(path, f"unknown key {key!r} in {where}; known keys: {', '.join(known)}",
                              step=step, field=str(key))


def _number(value: Any, field: str) -> float:
    if isinstance(value, bool) or not isinstance(value, int | float) or not math.isfinite(value):
        raise _FieldError(field, f"{field} must be a finite number, got {value!r}")
    return float(value)


def _positive(value: Any, *, hi: float, path: Path, step: int | None, field: str) -> float:
    try:
        x = _number(value, field)
    except _FieldError as exc:
        raise ScriptError(path, exc.message, step=step, field=field) from None
    if not 0 < x <= hi:
        raise ScriptError(path, f"{field} must be > 0 and <= {hi:g}, got {x:g}", step=step, field=field)
    return x


def parse_settings(table: Any, *, path: Path) -> dict[str, Any]:
    """The checked `[settings]` table: controller overrides, with `deadman_s` 0 always."""
    if not isinstance(table, Mapping):
        raise ScriptError(path, f"settings must be a table, got {table!r:.80}", field="settings")
    out: dict[str, Any] = {}
    for key, value in table.items():
        field = f"settings.{key}"
        if key not in _CONTROLLER_FIELDS:
            raise ScriptError(path, f"unknown controller setting {key!r}; known: "
                              f"{', '.join(_CONTROLLER_FIELDS)}", field=field)
        if key == "deadman_s" and value != 0:
            raise ScriptError(path, f"deadman_s must be 0 in a script (a scripted trial has no operator "
                              f"heartbeat, so it runs with the deadman off), got {value!r}", field=field)
        try:
            # A one-field ControllerConfig checks one value with the controller's own message.
            getattr(ControllerConfig(**{key: value}), key)
        except (ValueError, TypeError) as exc:
            raise ScriptError(path, str(exc), field=field) from None
        out[key] = value
    out["deadman_s"] = 0.0
    return out


def _transition(entry: Mapping[str, Any]) -> str | None:
    mode = entry.get("transition")
    if mode is not None and mode not in TRANSITION_MODES:
        raise _FieldError("transition",
                          f"transition must be one of {', '.join(TRANSITION_MODES)}, got {mode!r}")
    return mode


def _duration(entry: Mapping[str, Any], gait: kin.GaitParams, *,
              required: bool) -> tuple[float | None, float | None]:
    given = [k for k in _DURATION_KEYS if k in entry]
    if len(given) > 1:
        raise _FieldError("cycles", "give cycles or seconds, not both")
    if not given:
        if required:
            raise _FieldError("cycles", "a gait step needs its length: cycles (of the joint wave) or seconds")
        return None, None
    key = given[0]
    x = _number(entry[key], key)
    hi = MAX_CYCLES if key == "cycles" else MAX_SECONDS
    if not 0 < x <= hi:
        raise _FieldError(key, f"{key} must be > 0 and <= {hi:g}, got {x:g}")
    if key == "cycles":
        if not kin.get_gait(gait.name).wave:
            raise _FieldError("cycles", f"cycles: {gait.name} has no joint wave to count; give seconds")
        if gait.omega == 0.0:
            raise _FieldError("cycles", "cycles: at omega_hz = 0 the wave does not advance; give seconds")
        return x, None
    return None, x


def _step(entry: Mapping[str, Any], *, target: kin.GaitParams, geometry: kin.RobotGeometry,
          margin: float) -> tuple[Step, kin.GaitParams]:
    """One step, checked, and the controller's gait target after it."""
    kinds = [k for k in ("gait", "morphology", "beta_deg", "wait", "stop") if k in entry]
    if "morphology" in kinds and "beta_deg" in kinds:
        kinds.remove("beta_deg")
    if len(kinds) > 1:
        raise _FieldError(kinds[1], f"a step does one thing; this one has both {kinds[0]!r} and {kinds[1]!r}")
    kind = kinds[0] if kinds else ("G" if "G" in entry else None)
    if kind is None:
        raise _FieldError("step", "a step needs one of gait, morphology (or beta_deg), G, wait or stop; "
                          f"got keys {sorted(entry)}")
    known = {"gait": _GAIT_KEYS, "morphology": _MORPH_KEYS, "beta_deg": _MORPH_KEYS, "G": _G_KEYS,
             "wait": _WAIT_KEYS, "stop": _STOP_KEYS}[kind]
    for key in entry:
        if key not in known:
            raise _FieldError(str(key), f"unknown key {key!r} in a {kind} step; "
                              f"known keys: {', '.join(known)}")
    if kind == "gait":
        name = entry["gait"]
        if name not in GAIT_NAMES:
            raise _FieldError("gait", f"gait must be one of {', '.join(GAIT_NAMES)}, got {name!r}")
        values = {k: entry[k] for k in (*PARAM_BOUNDS, *GAIT_OPTIONS) if k in entry}
        gait = gait_from_user(name, values)
        check_gait(gait, geometry=geometry, speed_margin=margin)
        cycles, seconds = _duration(entry, gait, required=True)
        return GaitStep(gait, _transition(entry), cycles, seconds), gait
    if kind in ("morphology", "beta_deg"):
        mode = _transition(entry)
        if "beta_deg" in entry:
            if "morphology" in entry and entry["morphology"] != "custom":
                raise _FieldError("beta_deg", "beta_deg goes with morphology = \"custom\" (or alone), "
                                  f"not with {entry['morphology']!r}")
            beta = entry["beta_deg"]
            if not isinstance(beta, list):
                raise _FieldError("beta_deg", f"beta_deg must be a list of numbers, got {beta!r:.80}")
            si = tuple(BETA_BOUND.to_si(_number(b, f"beta_deg[{i}]")) for i, b in enumerate(beta))
            command = SetMorphology(name="custom", beta=si, transition=mode)
        else:
            if not isinstance(entry["morphology"], str):
                raise _FieldError("morphology", f"morphology must be a name, got {entry['morphology']!r}")
            command = SetMorphology(name=entry["morphology"], transition=mode)
        checked = morphology(command, n_joints=geometry.n_joints)
        assert checked.beta is not None
        return MorphologyStep(checked.name, checked.beta, mode), target
    if kind == "G":
        new = patched(target, user_changes({"G": entry["G"]}))
        check_gait(new, geometry=geometry, speed_margin=margin)
        cycles, seconds = _duration(entry, new, required=False)
        return ComplianceStep(new.G, cycles, seconds), new
    if kind == "stop":
        if entry["stop"] is not True:
            raise _FieldError("stop", f"stop must be true, got {entry['stop']!r}")
        return StopStep(), target
    seconds = _number(entry["wait"], "wait")
    if not 0 < seconds <= MAX_SECONDS:
        raise _FieldError("wait", f"wait must be > 0 and <= {MAX_SECONDS:g} s, got {seconds:g}")
    return WaitStep(seconds), target


def summary(script: TrialScript) -> list[str]:
    """One line per step, in user units (printed before the robot moves)."""
    lines = []
    for i, step in enumerate(script.steps, start=1):
        if isinstance(step, GaitStep):
            user = gait_to_user(step.gait)
            keys = [b.field for b in PARAM_BOUNDS.values() if step.gait.name in b.gaits or b.field == "G"]
            params = ", ".join(f"{k}={user[k]}" for k in keys)
            length = f"{step.cycles:g} cycles" if step.cycles is not None else f"{step.seconds:g} s"
            lines.append(f"step {i}: {step.gait.name} ({params}) for {length}")
        elif isinstance(step, MorphologyStep):
            beta = [round(math.degrees(b), 3) for b in step.beta]
            lines.append(f"step {i}: morphology {step.name} (beta_deg={beta}, "
                         f"transition {step.transition or 'default'})")
        elif isinstance(step, ComplianceStep):
            hold = (f", hold {step.cycles:g} cycles" if step.cycles is not None
                    else f", hold {step.seconds:g} s" if step.seconds is not None else "")
            lines.append(f"step {i}: {describe(step)}{hold}")
        elif isinstance(step, StopStep):
            lines.append(f"step {i}: controlled stop (body straight, idle)")
        else:
            lines.append(f"step {i}: wait {step.seconds:g} s")
    return lines
