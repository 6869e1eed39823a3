"""JSON schemas of the recorded JSON channels, for the MCAP schema records and Foxglove.

The ``/state`` schema is generated from the ``server.core.state`` dataclasses the way
``server.core.state.user_dict`` walks them (their ``user`` names, tuples as arrays, None as null), so
it cannot drift from the recorded JSON; strict (every key required, no others) so a test that
validates the recorded messages against it catches a drift at once.
"""

from __future__ import annotations

import functools
import types
from dataclasses import fields, is_dataclass
from typing import Any, Literal, Union, get_args, get_origin, get_type_hints

import kinematics as kin
from server.core import state as core_state
from server.core.bounds import GAIT_NAMES, GAIT_OPTIONS, PARAM_BOUNDS

_NUMBER = {"type": "number"}
_NULL = {"type": "null"}


def _nullable(schema: dict[str, Any]) -> dict[str, Any]:
    return {"anyOf": [schema, _NULL]}


def gait_schema() -> dict[str, Any]:
    """A gait in user units: ``name``, every bounds-table field, every gait switch."""
    props: dict[str, Any] = {"name": {"type": "string", "enum": list(GAIT_NAMES)}}
    for key, b in PARAM_BOUNDS.items():
        props[key] = {"anyOf": [_NUMBER, {"type": "array", "items": _NUMBER}]} if b.per_joint else _NUMBER
    for key in GAIT_OPTIONS:
        props[key] = {"type": "boolean"}
    return {"type": "object", "properties": props, "required": list(props), "additionalProperties": False}


def _type_schema(tp: Any) -> dict[str, Any]:
    origin = get_origin(tp)
    if origin in (Union, types.UnionType):
        args = get_args(tp)
        parts = [_type_schema(a) for a in args if a is not type(None)]
        inner = parts[0] if len(parts) == 1 else {"anyOf": parts}
        return _nullable(inner) if type(None) in args else inner
    if origin is tuple:
        return {"type": "array", "items": _type_schema(get_args(tp)[0])}
    if origin is dict:
        return {"type": "object"}
    if origin is Literal:
        return {"enum": list(get_args(tp))}
    if tp is kin.GaitParams:
        return gait_schema()
    if isinstance(tp, type) and is_dataclass(tp):
        return _dataclass_schema(tp)
    simple = {bool: "boolean", int: "integer", float: "number", str: "string"}
    if tp in simple:
        return {"type": simple[tp]}
    if tp is Any:
        return {}
    raise TypeError(f"no JSON schema for State field type {tp!r}")


def _dataclass_schema(cls: type) -> dict[str, Any]:
    hints = get_type_hints(cls)
    props = {f.metadata.get("user", f.name): _type_schema(hints[f.name]) for f in fields(cls)}
    return {"type": "object", "title": cls.__name__, "properties": props, "required": list(props),
            "additionalProperties": False}


@functools.cache
def state_schema() -> dict[str, Any]:
    """The schema of one ``/state`` message (``user_dict(State)``)."""
    return {"$schema": "https://json-schema.org/draft/2020-12/schema", **_dataclass_schema(core_state.State),
            "title": "milr.State"}


def _object(title: str, props: dict[str, Any]) -> dict[str, Any]:
    return {"$schema": "https://json-schema.org/draft/2020-12/schema", "title": title, "type": "object",
            "properties": props, "required": list(props), "additionalProperties": False}


_STR_OR_NULL = _nullable({"type": "string"})


@functools.cache
def command_schema() -> dict[str, Any]:
    """The schema of one ``/commands`` message (``channels.command_message``)."""
    return _object("milr.Command", {
        "seq": _nullable({"type": "integer"}),
        "kind": {"type": "string"},
        "source": {"type": "string"},
        "outcome": {"type": "string", "enum": ["accepted", "rejected"]},
        "message": _STR_OR_NULL,
        "field": _STR_OR_NULL,
        "submitted_t": _NUMBER,
        "params": {"type": "object"},
    })


EVENT_KINDS: tuple[str, ...] = ("motion", "safety", "gait", "morphology", "fault", "warning", "trial",
                                "dropped")
"""What an ``/events`` message is about."""


@functools.cache
def event_schema() -> dict[str, Any]:
    """The schema of one ``/events`` message (``channels.state_events``, ``channels.note_event``)."""
    return _object("milr.Event", {
        "t_s": _nullable(_NUMBER),
        "tick": _nullable({"type": "integer"}),
        "kind": {"type": "string", "enum": list(EVENT_KINDS)},
        "action": {"type": "string", "enum": ["initial", "changed", "raised", "cleared", "note"]},
        "code": _STR_OR_NULL,
        "message": _STR_OR_NULL,
        "motor_id": _nullable({"type": "integer"}),
        "from": _STR_OR_NULL,
        "to": _STR_OR_NULL,
    })
