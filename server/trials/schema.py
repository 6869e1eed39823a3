"""JSON schemas of the recorded JSON channels, for the MCAP schema records and Foxglove.

The ``/state`` schema is generated from the State's field plan (``server.core.state_schema``: the
``user`` names, tuples as arrays, None as null), the one ``server.core.state.user_dict`` follows, so
it cannot drift from the recorded JSON; strict (every key required, no others) so a test that
validates the recorded messages against it catches a drift at once.
"""

from __future__ import annotations

import functools
from typing import Any

from server.core import state as core_state
from server.core import state_schema as ss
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


_SIMPLE = {bool: "boolean", int: "integer", float: "number", str: "string"}


def _node_schema(n: ss.Node) -> dict[str, Any]:
    if isinstance(n, ss.Nullable):
        return _nullable(_node_schema(n.inner))
    if isinstance(n, ss.OneOf):
        return {"anyOf": [_node_schema(o) for o in n.options]}
    if isinstance(n, ss.Array):
        return {"type": "array", "items": _node_schema(n.item)}
    if isinstance(n, ss.Fixed):
        items = [_node_schema(o) for o in n.items]
        return {"type": "array", "prefixItems": items, "minItems": len(items), "maxItems": len(items)}
    if isinstance(n, ss.Choice):
        return {"enum": list(n.values)}
    if isinstance(n, ss.Gait):
        return gait_schema()
    if isinstance(n, ss.Record):
        return _record_schema(n.cls)
    if isinstance(n, ss.Scalar):
        return {"type": _SIMPLE[n.py]}
    return {}  # Opaque: any JSON


def _record_schema(cls: type) -> dict[str, Any]:
    props = {spec.user: _node_schema(spec.node) for spec in ss.field_plan(cls)}
    return {"type": "object", "title": cls.__name__, "properties": props, "required": list(props),
            "additionalProperties": False}


@functools.cache
def state_schema(cls: type = core_state.State) -> dict[str, Any]:
    """The schema of one ``/state`` message (``user_dict(State)``); ``cls``: a variant of the State."""
    return {"$schema": "https://json-schema.org/draft/2020-12/schema", **_record_schema(cls),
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
