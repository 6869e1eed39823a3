"""The recorded channels: topics, and the JSON messages of ``/commands`` and ``/events``.

A trial's MCAP and the live Foxglove stream carry the same four channels:

- ``/state``: every tick's ``user_dict(state)`` (the JSON of ``GET /api/state``);
- ``/commands``: every submitted command, accepted or refused, with its source and outcome;
- ``/events``: mode and safety changes, faults and warnings raised or cleared, gait changes;
- ``/tf``: ``foxglove.FrameTransforms`` of the commanded and measured module frames (``frames.py``).

The messages here are built from the immutable State and ``CommandEvent`` values, off the gait thread.
"""

from __future__ import annotations

import math
from collections.abc import Mapping
from typing import Any

from server.core.bounds import GAIT_OPTIONS, PARAM_BOUNDS, gait_to_user
from server.core.commands import PatchGait, RebootMotor, SetGait, SetMorphology
from server.core.controller import CommandEvent
from server.core.state import State, user_dict

STATE_TOPIC = "/state"
COMMANDS_TOPIC = "/commands"
EVENTS_TOPIC = "/events"
TF_TOPIC = "/tf"
TOPICS: tuple[str, ...] = (STATE_TOPIC, COMMANDS_TOPIC, EVENTS_TOPIC, TF_TOPIC)
"""Every recorded topic."""

METADATA_NAMES: tuple[str, ...] = ("trial", "software", "settings", "calibration", "gait")
"""The MCAP metadata records a recording writes at its start (``name -> {key: str}``)."""


def state_message(state: State) -> dict[str, Any]:
    """The ``/state`` message: ``user_dict(state)``, the JSON of ``GET /api/state``."""
    out: dict[str, Any] = user_dict(state)
    return out


def command_params(command: object | None) -> dict[str, Any]:
    """What a command asked for, in user units (the API's field names)."""
    if isinstance(command, SetGait):
        out: dict[str, Any] = {"gait": gait_to_user(command.gait)}
        if command.transition is not None:
            out["transition"] = command.transition
        return out
    if isinstance(command, PatchGait):
        by_attr = {b.attr: (k, b) for k, b in PARAM_BOUNDS.items()}
        changes: dict[str, Any] = {}
        for attr, value in command.changes:
            if attr in GAIT_OPTIONS:
                changes[attr] = bool(value)
            elif attr in by_attr:
                name, bound = by_attr[attr]
                changes[name] = ([bound.from_si(v) for v in value] if isinstance(value, tuple | list)
                                 else bound.from_si(value))
        return {"changes": changes}
    if isinstance(command, SetMorphology):
        beta = None if command.beta is None else [math.degrees(b) for b in command.beta]
        return {"name": command.name, "beta_deg": beta, "transition": command.transition}
    if isinstance(command, RebootMotor):
        return {"motor_id": command.motor_id}
    transition = getattr(command, "transition", None)
    return {} if transition is None else {"transition": transition}


def command_message(event: CommandEvent) -> dict[str, Any]:
    """The ``/commands`` message of one submit (accepted or refused)."""
    return {
        "seq": event.seq,
        "kind": event.kind,
        "source": event.source,
        "outcome": event.outcome,
        "message": event.message,
        "field": event.field,
        "submitted_t": event.t,
        "params": command_params(event.command),
    }


def applied_only_message(record: Mapping[str, Any]) -> dict[str, Any]:
    """A ``/commands`` message for a command the gait thread made itself (the deadman's or a lost lease's
    stop), seen only as the state's ``last_command``."""
    return {
        "seq": record["id"],
        "kind": record["kind"],
        "source": record["source"],
        "outcome": "accepted",
        "message": None,
        "field": None,
        "submitted_t": record["submitted_t"],
        "params": {},
    }


def _issue_key(issue: Mapping[str, Any]) -> tuple[Any, ...]:
    return issue.get("code"), issue.get("message"), issue.get("motor_id")


def _event(state: Mapping[str, Any], kind: str, action: str, *, frm: str | None = None,
           to: str | None = None, code: str | None = None, message: str | None = None,
           motor_id: int | None = None) -> dict[str, Any]:
    return {"t_s": state["t"], "tick": state["tick"], "kind": kind, "action": action, "code": code,
            "message": message, "motor_id": motor_id, "from": frm, "to": to}


def state_events(prev: Mapping[str, Any] | None, cur: Mapping[str, Any]) -> list[dict[str, Any]]:
    """The ``/events`` messages between two consecutive recorded states (user dicts).

    With no previous state (the first of a recording) the current mode, safety and gait are reported as
    ``initial`` and every live fault and warning as ``raised``.
    """
    out: list[dict[str, Any]] = []
    action = "initial" if prev is None else "changed"
    for key in ("motion", "safety"):
        before = None if prev is None else prev[key]
        if before != cur[key]:
            out.append(_event(cur, key, action, frm=before, to=cur[key]))
    gait_before = None if prev is None else prev["gait"]
    if gait_before != cur["gait"]:
        name_before = None if gait_before is None else gait_before["name"]
        diff = None if gait_before is None else _gait_diff(gait_before, cur["gait"])
        out.append(_event(cur, "gait", action, message=diff, frm=name_before, to=cur["gait"]["name"]))
    morph_before = None if prev is None else prev["morphology"]["name"]
    if morph_before != cur["morphology"]["name"]:
        out.append(_event(cur, "morphology", action, frm=morph_before, to=cur["morphology"]["name"]))
    for key, kind in (("faults", "fault"), ("warnings", "warning")):
        before = {} if prev is None else {_issue_key(i): i for i in prev[key]}
        now = {_issue_key(i): i for i in cur[key]}
        for k, issue in now.items():
            if k not in before:
                out.append(_event(cur, kind, "raised", code=issue.get("code"), message=issue.get("message"),
                                  motor_id=issue.get("motor_id")))
        for k, issue in before.items():
            if k not in now:
                out.append(_event(cur, kind, "cleared", code=issue.get("code"), message=issue.get("message"),
                                  motor_id=issue.get("motor_id")))
    return out


def _gait_diff(before: Mapping[str, Any], after: Mapping[str, Any]) -> str:
    changed = [f"{k} {before.get(k)!r} -> {v!r}" for k, v in after.items() if before.get(k) != v]
    return ", ".join(changed)


def note_event(state: Mapping[str, Any] | None, kind: str, message: str) -> dict[str, Any]:
    """An ``/events`` message the recorder adds itself (``trial`` start/stop, ``dropped`` states)."""
    base = state or {"t": None, "tick": None}
    return _event(base, kind, "note", message=message)
