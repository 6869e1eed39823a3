"""Every check a command passes before it is queued, the same for every front end.

Types, finiteness and bounds (``server.core.bounds``), the bend limit of the configured geometry, motor
speed feasibility (``server.core.feasibility``), names and list lengths, the mode (``server.core.modes``)
and the lease. A refused command raises :class:`Rejected` naming the field, the bound and the value,
and nothing changes. A valid command comes back normalised (a named morphology with its planes).
"""

from __future__ import annotations

import math
from collections.abc import Mapping
from dataclasses import dataclass, replace
from numbers import Real
from typing import Any

import numpy as np

import kinematics as kin
from hardware.arenas import Arena
from hardware.backends import traits
from server.core.bounds import (
    BETA_BOUND,
    BY_ATTR,
    GAIT_NAMES,
    GAIT_OPTIONS,
    PARAM_BOUNDS,
    Bound,
    default_gait,
    gait_bound,
)
from server.core.commands import Command, PatchGait, RebootMotor, SetArena, SetGait, SetMorphology
from server.core.config import TRANSITION_MODES
from server.core.errors import Rejected
from server.core.feasibility import feasibility_problem
from server.core.modes import Motion, Safety, check_allowed


@dataclass(frozen=True)
class Context:
    """What validation needs to know of the controller at the moment of the command."""

    motion: Motion
    safety: Safety
    target: kin.GaitParams
    """The gait target left by the last accepted command (a patch applies to it)."""
    geometry: kin.RobotGeometry
    speed_margin: float
    motor_ids: frozenset[int]
    """Motors of the ID plan (empty: unknown, any ID is tried)."""
    backend: str = "emulator"
    """Which robot: only the physics twin (``sim``) has an arena to change."""


def _number(value: object, *, field: str) -> float:
    # bool is an int in Python; a checkbox value must not pass as 1.0.
    if isinstance(value, bool) or not isinstance(value, Real):
        raise Rejected("invalid", f"{field} must be a number, got {value!r}", field=field)
    return float(value)


def _value(b: Bound, value: object) -> float | tuple[float, ...]:
    """One parameter's SI value checked against its bound: a number, or for a per-joint bound a list."""
    if b.per_joint and isinstance(value, tuple | list):
        if not value:
            raise Rejected("invalid", f"{b.field} must be a number or a list with one per joint, got []",
                           field=b.field)
        out = []
        for i, v in enumerate(value):
            x = _number(v, field=f"{b.field}[{i}]")
            problem = b.problem(b.from_si(x) if math.isfinite(x) else x, name=f"{b.field}[{i}]")
            if problem is not None:
                raise Rejected("invalid", problem, field=f"{b.field}[{i}]")
            out.append(x)
        return tuple(out)
    x = _number(value, field=b.field)
    problem = b.problem(b.from_si(x) if math.isfinite(x) else x)
    if problem is not None:
        raise Rejected("invalid", problem, field=b.field)
    return x


def check_gait(gait: kin.GaitParams, *, geometry: kin.RobotGeometry, speed_margin: float) -> None:
    """Refuse a gait out of bounds, past the bend limit, or faster than the motors (Rejected)."""
    if gait.name not in GAIT_NAMES:
        raise Rejected(
            "invalid", f"name must be one of {', '.join(GAIT_NAMES)}, got {gait.name!r}", field="name"
        )
    for b in PARAM_BOUNDS.values():
        value = _value(b, getattr(gait, b.attr))
        if isinstance(value, tuple) and len(value) != geometry.n_joints:
            raise Rejected("invalid", f"{b.field} must be one number or a list of {geometry.n_joints} "
                           f"(one per joint), got {len(value)} entries", field=b.field)
    template = kin.get_gait(gait.name)
    for r in template.params:
        # The gait's own range (Gait.params), where it is narrower than the table's.
        own = gait_bound(gait.name, r.attr)
        if own is not None and own is not BY_ATTR[r.attr]:
            _value(own, getattr(gait, r.attr))
    limit = math.degrees(float(geometry.bend_limit_rad))
    for attr in ("A", "A_h", "A_v"):
        b = BY_ATTR[attr]
        if b.from_si(getattr(gait, attr)) > limit + 1e-9:
            raise Rejected(
                "invalid",
                f"{b.field} must be <= {limit:g} (bend limit of this robot), "
                f"got {b.from_si(getattr(gait, attr)):g}",
                field=b.field,
            )
    # The wave's peak bend (Gait.peak_bends: A + |offset| for lateral undulation) within the bend limit.
    peak = math.degrees(float(np.max(template.peak_bends(gait, n_joints=geometry.n_joints), initial=0.0)))
    if peak > limit + 1e-9:
        if any(r.attr == "offset" for r in template.params) and gait.offset != 0.0:
            a, off = BY_ATTR["A"].from_si(gait.A), BY_ATTR["offset"].from_si(gait.offset)
            raise Rejected(
                "invalid",
                f"offset_deg must keep |A_deg| + |offset_deg| <= {limit:g} (bend limit), "
                f"got |{a:g}| + |{off:g}| = {abs(a) + abs(off):g}",
                field="offset_deg",
            )
        raise Rejected("invalid", f"gait {gait.name} reaches a bend of {peak:g} deg > {limit:g} (bend limit "
                       "of this robot)", field="gait")
    problem = feasibility_problem(gait, geometry=geometry, margin=speed_margin)
    if problem is not None:
        raise Rejected("invalid", problem[1], field=problem[0])


def patched(target: kin.GaitParams, changes: tuple[tuple[str, object], ...]) -> kin.GaitParams:
    """``target`` with the patch applied, after checking each key and value (``Rejected("invalid")``)."""
    if not changes:
        raise Rejected("invalid", f"a patch must set at least one of {', '.join(PARAM_BOUNDS)}", field="body")
    # Any: the keys are known only at run time, so replace() cannot match the values to fields.
    values: dict[str, Any] = {}
    for attr, value in changes:
        if attr in GAIT_OPTIONS:
            if not isinstance(value, bool):
                raise Rejected("invalid", f"{attr} must be true or false, got {value!r}", field=attr)
            values[attr] = value
            continue
        b = BY_ATTR.get(attr)
        if b is None:
            raise Rejected(
                "invalid",
                f"{attr} is not a gait parameter; known: {', '.join(PARAM_BOUNDS)}",
                field=str(attr),
            )
        values[attr] = _value(b, value)
    return replace(target, **values)


def _numeric(value: object) -> bool:
    def one(v: object) -> bool:
        return isinstance(v, int | float) and not isinstance(v, bool)

    return one(value) or (isinstance(value, list | tuple) and all(one(v) for v in value))


def user_changes(values: Mapping[str, object]) -> tuple[tuple[str, object], ...]:
    """User-unit gait values keyed by their API field (``A_deg``, ``G``, ``flip_compensation`` ...) as SI
    ``(GaitParams attribute, value)`` pairs for :func:`patched`. A key that is not a field, and a value
    that is not a number (or a list of numbers), pass through unconverted, for :func:`patched` to refuse
    by name."""
    out: list[tuple[str, object]] = []
    for key, value in values.items():
        b = PARAM_BOUNDS.get(key)
        if b is None or not _numeric(value):
            out.append((b.attr if b is not None else key, value))
        else:
            out.append((b.attr, b.to_si(value)))
    return tuple(out)


def gait_from_user(name: str, values: Mapping[str, object]) -> kin.GaitParams:
    """The SI gait of user-unit ``values`` (keyed by API field), on the whole-gait defaults
    (``default_gait(name)``) for what they leave out; every key and value checked as in :func:`patched`."""
    changes = user_changes(values)
    base = default_gait(name)
    return patched(base, changes) if changes else base


def morphology(command: SetMorphology, *, n_joints: int) -> SetMorphology:
    """The morphology command with its planes resolved and checked (``Rejected("invalid")``)."""
    if command.name != "custom":
        if command.name not in kin.MORPHOLOGIES:
            raise Rejected(
                "invalid",
                f"name must be one of {', '.join(kin.MORPHOLOGIES)} (or custom with "
                f"beta_deg), got {command.name!r}",
                field="name",
            )
        beta = tuple(float(b) for b in kin.morphology_beta(command.name, n_joints))
        return SetMorphology(name=command.name, beta=beta, transition=command.transition)
    if command.beta is None or len(command.beta) != n_joints:
        got = "none" if command.beta is None else len(command.beta)
        raise Rejected(
            "invalid",
            f"beta_deg must have exactly {n_joints} entries (one per joint), got {got}",
            field="beta_deg",
        )
    for i, value in enumerate(command.beta):
        v = _number(value, field=f"beta_deg[{i}]")
        problem = BETA_BOUND.problem(BETA_BOUND.from_si(v) if math.isfinite(v) else v, name=f"beta_deg[{i}]")
        if problem is not None:
            raise Rejected("invalid", problem, field=f"beta_deg[{i}]")
    beta = tuple(float(b) for b in command.beta)
    return SetMorphology(name="custom", beta=beta, transition=command.transition)


def validate(command: Command, ctx: Context) -> Command:
    """The command as it will be applied, or ``Rejected`` (mode first, then values)."""
    check_allowed(command, motion=ctx.motion, safety=ctx.safety)
    mode = getattr(command, "transition", None)
    if mode is not None and mode not in TRANSITION_MODES:
        raise Rejected("invalid", f"transition must be one of {', '.join(TRANSITION_MODES)}, got {mode!r}",
                       field="transition")
    if isinstance(command, SetGait):
        if not isinstance(command.gait, kin.GaitParams):
            raise Rejected(
                "invalid", f"gait must be a GaitParams, got {type(command.gait).__name__}", field="body"
            )
        check_gait(command.gait, geometry=ctx.geometry, speed_margin=ctx.speed_margin)
        return command
    if isinstance(command, PatchGait):
        target = patched(ctx.target, command.changes)
        check_gait(target, geometry=ctx.geometry, speed_margin=ctx.speed_margin)
        return command
    if isinstance(command, SetMorphology):
        return morphology(command, n_joints=ctx.geometry.n_joints)
    if isinstance(command, SetArena):
        if not traits(ctx.backend).arenas:
            raise Rejected("conflict", f"arena: only the physics twin has one (milr serve --backend sim); "
                           f"this console drives the {ctx.backend} backend")
        if not isinstance(command.arena, Arena):
            raise Rejected("invalid", f"arena must be an Arena, got {type(command.arena).__name__}",
                           field="arena")
        return command
    if isinstance(command, RebootMotor):
        if isinstance(command.motor_id, bool) or not isinstance(command.motor_id, int):
            raise Rejected(
                "invalid", f"motor_id must be an integer, got {command.motor_id!r}", field="motor_id"
            )
        if ctx.motor_ids and command.motor_id not in ctx.motor_ids:
            raise Rejected(
                "not_found",
                f"motor_id must be one of {sorted(ctx.motor_ids)}, got {command.motor_id}",
                field="motor_id",
            )
    return command
