"""The one walk over the State dataclasses: what each field is called, in what unit, of what type, with
what description and in which CSV column, read once from the dataclass and its field metadata.

Every view of a State is derived from :func:`field_plan` and the type tree of :func:`node`, so a field
added to a dataclass of ``server.core.state`` (with its metadata: :func:`meta`) shows everywhere from that
one edit: the JSON of ``GET /api/state`` (``state.user_dict``) and its inverse (``state.from_user_dict``),
the OpenAPI models (``server.api.schemas``), the MCAP JSON schema (``server.trials.schema``), the trial
CSV (:func:`csv_plan`, written by ``server.trials.mcapio``) and the replay reader
(``server.scene.replay_player``). Nothing here parses source: a field's description is its metadata.

The walk is generic over dataclasses (it never imports ``server.core.state``), so it serves a variant of
the State too, and ``kinematics.GaitParams`` is one leaf (:class:`Gait`): its JSON is the bounds table's.
"""

from __future__ import annotations

import functools
import inspect
import itertools
import types
import typing
from dataclasses import MISSING, dataclass, fields, is_dataclass
from typing import Any, Literal

import kinematics as kin


@dataclass(frozen=True)
class Csv:
    """Where a field goes in the trial CSV (``server.trials.mcapio``): a field without one is not there."""

    rank: int
    """Its place: among the per-tick columns, or among the per-joint ones for a per-joint field (a
    tuple, one entry per joint, written ``<name>_<i>``). The CSV's own ``log_time_ns`` has rank 1."""
    name: str | None = None
    """Column name; the field's user name when None."""
    gait: Literal["name", "params"] | None = None
    """A gait field: its ``name`` (one column), or every bounds-table parameter (``<name><param>``)."""
    blank_unless: str | None = None
    """A per-joint field written empty where this sibling per-joint flag is false (``observable``)."""


def meta(doc: str, *, user: str | None = None, scale: float | None = None, csv: Csv | None = None
         ) -> dict[str, Any]:
    """The metadata of a State field: its description (SI units), and optionally its user-facing name
    (``user``, whose value is SI / ``scale``) and its CSV column."""
    out: dict[str, Any] = {"doc": inspect.cleandoc(doc)}
    if user is not None:
        out["user"] = user
    if scale is not None:
        out["scale"] = scale
    if csv is not None:
        out["csv"] = csv
    return out


# ------------------------------------------------------------------ the type tree


@dataclass(frozen=True)
class Scalar:
    """A JSON number, integer, string or boolean."""

    py: type


@dataclass(frozen=True)
class Nullable:
    """``T | None``: null or ``inner``."""

    inner: Node


@dataclass(frozen=True)
class OneOf:
    """A union of several (non-null) types: the first that fits (per-joint G: a number or a list)."""

    options: tuple[Node, ...]


@dataclass(frozen=True)
class Array:
    """``tuple[T, ...]``: a JSON list of ``item``."""

    item: Node


@dataclass(frozen=True)
class Fixed:
    """``tuple[A, B]``: a JSON list of exactly these."""

    items: tuple[Node, ...]


@dataclass(frozen=True)
class Choice:
    """A ``Literal``: one of ``values``."""

    values: tuple[Any, ...]


@dataclass(frozen=True)
class Gait:
    """A ``kinematics.GaitParams``, whose JSON is the bounds table's (``bounds.gait_to_user``)."""


@dataclass(frozen=True)
class Record:
    """A dataclass: a JSON object of its :func:`field_plan`."""

    cls: type


@dataclass(frozen=True)
class Opaque:
    """``Any``: whatever JSON."""


Node = Scalar | Nullable | OneOf | Array | Fixed | Choice | Gait | Record | Opaque
"""A field's type as the JSON sees it."""

_SCALARS = (bool, int, float, str)


def node(tp: Any) -> Node:
    """The type tree of a (resolved) type hint; ``TypeError`` naming it for a type no JSON carries."""
    origin = typing.get_origin(tp)
    if origin is typing.Union or origin is types.UnionType:
        args = typing.get_args(tp)
        parts = tuple(node(a) for a in args if a is not type(None))
        inner = parts[0] if len(parts) == 1 else OneOf(parts)
        return Nullable(inner) if type(None) in args else inner
    if origin is tuple:
        args = typing.get_args(tp)
        if len(args) == 2 and args[1] is Ellipsis:
            return Array(node(args[0]))
        return Fixed(tuple(node(a) for a in args))
    if origin is Literal:
        return Choice(typing.get_args(tp))
    if tp is kin.GaitParams:
        return Gait()
    if isinstance(tp, type) and is_dataclass(tp):
        return Record(tp)
    if tp in _SCALARS:
        return Scalar(tp)
    if tp is Any:
        return Opaque()
    raise TypeError(f"no JSON for a State field of type {tp!r}")


def per_joint(n: Node) -> Node | None:
    """The entry type of a per-joint field (a tuple, possibly null), else None."""
    if isinstance(n, Nullable):
        n = n.inner
    return n.item if isinstance(n, Array) else None


# ------------------------------------------------------------------ the field plan


@dataclass(frozen=True)
class FieldSpec:
    """One field of a State dataclass, as every view of it sees it."""

    attr: str
    """The Python attribute (SI)."""
    user: str
    """Its JSON name (the ``user`` metadata, else the attribute)."""
    scale: float | None
    """SI per user unit (the JSON holds SI / scale), or None: the JSON holds the SI value."""
    hint: Any
    """The resolved type hint."""
    node: Node
    """The type as the JSON sees it."""
    doc: str
    """Description, SI units (the ``doc`` metadata; empty for a dataclass outside the State that has none)."""
    required: bool
    """No default: the JSON must carry it."""
    csv: Csv | None
    """Its CSV column, or None."""


@functools.cache
def field_plan(cls: type) -> tuple[FieldSpec, ...]:
    """Every field of the dataclass ``cls``, in order (cached per class)."""
    if not (isinstance(cls, type) and is_dataclass(cls)):
        raise TypeError(f"{cls!r} is not a dataclass")
    hints = typing.get_type_hints(cls)

    def typed(name: str) -> Node:
        try:
            return node(hints[name])
        except TypeError as e:
            raise TypeError(f"{cls.__name__}.{name}: {e}") from e

    return tuple(
        FieldSpec(attr=f.name, user=f.metadata.get("user", f.name), scale=f.metadata.get("scale"),
                  hint=hints[f.name], node=typed(f.name), doc=f.metadata.get("doc", ""),
                  required=f.default is MISSING and f.default_factory is MISSING, csv=f.metadata.get("csv"))
        for f in fields(cls)
    )


def records(cls: type) -> tuple[type, ...]:
    """``cls`` and every dataclass reachable from its fields, each once, depth first (``GaitParams`` is a
    leaf, not a record)."""
    seen: dict[type, None] = {}

    def visit(n: Node) -> None:
        if isinstance(n, Record) and n.cls not in seen:
            seen[n.cls] = None
            for spec in field_plan(n.cls):
                visit(spec.node)
        elif isinstance(n, Nullable):
            visit(n.inner)
        elif isinstance(n, Array):
            visit(n.item)
        elif isinstance(n, OneOf):
            for o in n.options:
                visit(o)
        elif isinstance(n, Fixed):
            for o in n.items:
                visit(o)

    visit(Record(cls))
    return tuple(seen)


# ------------------------------------------------------------------ the CSV


@dataclass(frozen=True)
class CsvColumn:
    """One field's CSV column(s), with the path of user names that reaches its value in a state dict."""

    name: str
    """Column name (per joint: ``<name>_<i>``; a gait's ``params``: ``<name><param>``)."""
    path: tuple[str, ...]
    """User names from the state dict down to the value."""
    rank: int
    per_joint: bool
    gait: Literal["name", "params"] | None = None
    blank_unless: tuple[str, ...] | None = None
    """Path of the per-joint flag that blanks the entry where false."""


@functools.cache
def csv_plan(cls: type, *, extra: tuple[CsvColumn, ...] = ()) -> tuple[CsvColumn, ...]:
    """The CSV columns of the State dataclass ``cls``, with the writer's own ``extra`` ones: every field
    carrying a :class:`Csv`, at any depth (a nested record's field is reached through its parent), the
    per-tick columns then the per-joint ones, each block ordered by rank (a tie: ``ValueError`` naming
    both columns)."""
    out: list[CsvColumn] = list(extra)

    def visit(c: type, prefix: tuple[str, ...]) -> None:
        for spec in field_plan(c):
            path = (*prefix, spec.user)
            if spec.csv is not None:
                joint = per_joint(spec.node) is not None
                blank = None if spec.csv.blank_unless is None else (*prefix, spec.csv.blank_unless)
                out.append(CsvColumn(name=spec.csv.name or spec.user, path=path, rank=spec.csv.rank,
                                     per_joint=joint, gait=spec.csv.gait, blank_unless=blank))
            if isinstance(spec.node, Record):
                visit(spec.node.cls, path)

    visit(cls, ())
    out.sort(key=lambda col: (col.per_joint, col.rank))
    for a, b in itertools.pairwise(out):
        if (a.per_joint, a.rank) == (b.per_joint, b.rank):
            raise ValueError(f"CSV columns {a.name!r} and {b.name!r} share rank {a.rank}")
    return tuple(out)
