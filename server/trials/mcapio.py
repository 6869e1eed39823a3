"""Reading trial MCAP files (finished or cut short), recovering a cut one, and the CSV export.

Files are written by the Foxglove SDK (``recorder.py``); they are read here through the bounded reader
(``server.trials.mcapread``), in file order, which is log-time order for these files (one thread logs
them). A file that was never finished (the server was killed) ends cleanly where it stops: what was
flushed before that is all there. A file that is not a readable recording (no MCAP magic, a zero-filled
tail, a hostile record) raises :class:`UnreadableError` naming the file and the reason, after what
came before it.
"""

from __future__ import annotations

import csv
import io
import json
import os
from collections.abc import Callable, Iterable, Iterator, Mapping
from dataclasses import dataclass
from pathlib import Path
from typing import IO, Any

import mcap.records as rec
from mcap.writer import CompressionType, Writer

from server.core import state_schema
from server.core.bounds import PARAM_BOUNDS
from server.core.state import State
from server.trials import safefs
from server.trials.channels import STATE_TOPIC
from server.trials.mcapread import READ_LIMITS, RECOVERY_LIMITS, BoundedReader, Limits, UnreadableError
from server.trials.mcapread import is_complete as is_complete

__all__ = ["READ_LIMITS", "RECOVERY_LIMITS", "Limits", "UnreadableError", "is_complete"]


@dataclass(frozen=True)
class Message:
    """One message read back."""

    topic: str
    log_time_ns: int
    data: bytes
    schema_name: str
    encoding: str


@dataclass(frozen=True)
class Recovered:
    """What :func:`recover_file` rewrote."""

    messages: int
    """Messages kept."""
    first_ns: int | None
    """Log time of the first message kept, ns."""
    last_ns: int | None
    """Log time of the last message kept, ns."""
    truncated: bool
    """True when the original stopped mid-record (the normal case for a killed server)."""
    damage: str | None = None
    """Why the rest of the original could not be read (a zero-filled tail, a malformed record), or None
    when it was only cut short."""


def _open(path: Path, follow: bool) -> IO[bytes]:
    return open(path, "rb") if follow else os.fdopen(safefs.open_regular(path), "rb")


def _messages(f: IO[bytes], path: Path, topics: Iterable[str] | None, limits: Limits) -> Iterator[Message]:
    wanted = None if topics is None else set(topics)
    schemas: dict[int, rec.Schema] = {}
    channels: dict[int, rec.Channel] = {}
    for r in BoundedReader(f, path=path, limits=limits):
        if isinstance(r, rec.Schema):
            schemas[r.id] = r
        elif isinstance(r, rec.Channel):
            channels[r.id] = r
        elif isinstance(r, rec.Message):
            ch = channels.get(r.channel_id)
            if ch is None or (wanted is not None and ch.topic not in wanted):
                continue
            schema = schemas.get(ch.schema_id)
            yield Message(ch.topic, r.log_time, r.data, schema.name if schema else "", ch.message_encoding)


def read_messages(path: Path, topics: Iterable[str] | None = None, *, limits: Limits = READ_LIMITS,
                  follow: bool = True) -> Iterator[Message]:
    """The messages of ``topics`` (all when None), in file order, finished file or not. ``follow=False``
    refuses a symlink at ``path`` (files of the data directory)."""
    with _open(Path(path), follow) as f:
        yield from _messages(f, Path(path), topics, limits)


def read_states(path: Path, *, limits: Limits = READ_LIMITS, follow: bool = True
                ) -> Iterator[tuple[int, dict[str, Any]]]:
    """``(log_time_ns, state dict)`` for every recorded tick, in order (``user_dict(state)`` shape).
    A state that is not a JSON object is :class:`UnreadableError`."""
    for m in read_messages(path, (STATE_TOPIC,), limits=limits, follow=follow):
        try:
            state = json.loads(m.data)
        except (ValueError, RecursionError) as exc:
            raise UnreadableError(path, f"a {STATE_TOPIC} message is not JSON ({exc})"[:200]) from None
        if not isinstance(state, dict):
            raise UnreadableError(path, f"a {STATE_TOPIC} message is not a JSON object")
        yield m.log_time_ns, state


def read_metadata(path: Path, *, limits: Limits = READ_LIMITS,
                  follow: bool = True) -> dict[str, dict[str, str]]:
    """The MCAP metadata records by name (the recorder writes them first, so a cut file has them).
    Chunks are skipped, not inflated."""
    out: dict[str, dict[str, str]] = {}
    with _open(Path(path), follow) as f:
        for r in BoundedReader(f, path=Path(path), limits=limits, chunks=False):
            if isinstance(r, rec.Metadata):
                out[r.name] = dict(r.metadata)
    return out


def recover_file(src: Path, dst: Path, *, limits: Limits = RECOVERY_LIMITS,
                 should_stop: Callable[[], bool] | None = None) -> Recovered:
    """Rewrite what ``src`` holds (a file whose writer died) as a finished MCAP at ``dst``.

    Schemas, channels, metadata and every message up to where ``src`` stops (its end, or the first
    record that cannot be read: ``Recovered.damage``) are copied; ``dst`` is written beside and renamed
    into place, so a crash during recovery leaves ``src`` untouched. :class:`UnreadableError` (and ``src``
    untouched) when nothing in it can be read, or when a bound of ``limits`` or ``should_stop`` ends
    the read before its end."""
    count, first, last = 0, None, None
    damage: str | None = None
    with safefs.open_read(src) as f, safefs.atomic_writer(dst, sync=True) as out:
        reader = BoundedReader(f, path=src, limits=limits, should_stop=should_stop)
        writer = Writer(out, compression=CompressionType.ZSTD)
        writer.start(profile="", library="milr recovery (mcap python)")
        schema_ids: dict[int, int] = {}
        channel_ids: dict[int, int] = {}
        try:
            for r in reader:
                if isinstance(r, rec.Schema):
                    schema_ids[r.id] = writer.register_schema(r.name, r.encoding, r.data)
                elif isinstance(r, rec.Channel):
                    schema_id = schema_ids.get(r.schema_id, 0)
                    channel_ids[r.id] = writer.register_channel(r.topic, r.message_encoding, schema_id,
                                                                dict(r.metadata))
                elif isinstance(r, rec.Metadata):
                    writer.add_metadata(r.name, dict(r.metadata))
                elif isinstance(r, rec.Message) and r.channel_id in channel_ids:
                    writer.add_message(channel_ids[r.channel_id], r.log_time, r.data, r.publish_time,
                                       sequence=r.sequence)
                    count += 1
                    first = r.log_time if first is None else first
                    last = r.log_time
        except UnreadableError as exc:
            if count == 0 or exc.budget:
                raise  # nothing to keep, or the read did not reach the end: the original stays as it is
            damage = exc.reason
        writer.finish()
    return Recovered(count, first, last, reader.cut or damage is not None, damage)


# ------------------------------------------------------------------ CSV

LOG_TIME = state_schema.CsvColumn(name="log_time_ns", path=(), rank=1, per_joint=False)
"""The CSV's own column: the message's MCAP log time, ns."""


def csv_plan(cls: type = State) -> tuple[state_schema.CsvColumn, ...]:
    """The CSV columns of the State (or a variant ``cls``): its fields that carry a ``Csv`` (their
    metadata in ``server.core.state``), with ``log_time_ns``; per-tick columns, then the per-joint ones."""
    return state_schema.csv_plan(cls, extra=(LOG_TIME,))


def _tick_names(col: state_schema.CsvColumn) -> list[str]:
    # a gait's parameters: one column per bounds-table field (``gait_<field>``: the effective parameters)
    return [f"{col.name}{k}" for k in PARAM_BOUNDS] if col.gait == "params" else [col.name]


TICK_COLUMNS: tuple[str, ...] = tuple(n for c in csv_plan() if not c.per_joint for n in _tick_names(c))
"""The CSV columns before the per-joint ones (``gait_<field>``: the effective parameters)."""


def csv_columns(n_joints: int, *, cls: type = State) -> list[str]:
    """Every CSV column, in order, for ``n_joints`` joints (of the State or a variant ``cls``)."""
    plan = csv_plan(cls)
    joint = [c.name for c in plan if c.per_joint]
    return [*(n for c in plan if not c.per_joint for n in _tick_names(c)),
            *(f"{name}_{i}" for i in range(n_joints) for name in joint)]


FORMULA_START = ("=", "+", "-", "@", "\t", "\r")
"""What a spreadsheet reads as the start of a formula (OWASP, CSV injection)."""


def _text(value: str) -> str:
    # OWASP's advice: a text cell that a spreadsheet would run as a formula gets a leading ' (it is
    # then shown as the text it is). Numbers are written by repr below, so "-12.5" stays a number.
    return "'" + value if value.startswith(FORMULA_START) else value


def _cell(value: Any) -> str:
    if value is None:
        return ""
    if isinstance(value, bool):
        return "1" if value else "0"
    if isinstance(value, list):
        return ";".join(_cell(v) for v in value)
    if isinstance(value, float):
        return repr(value)
    if isinstance(value, int):
        return str(value)
    return _text(str(value))


def _get(state: Mapping[str, Any], path: tuple[str, ...], *, strict: bool = True) -> Any:
    """The value at ``path``; strict: a missing key is KeyError (a per-tick value), else None."""
    value: Any = state
    for key in path:
        value = value[key] if strict else None if value is None else value.get(key)
    return value


def _tick_cells(col: state_schema.CsvColumn, log_time_ns: int, state: Mapping[str, Any]) -> list[Any]:
    if col is LOG_TIME:
        return [log_time_ns]
    value = _get(state, col.path)
    if col.gait == "name":
        return [value["name"]]
    if col.gait == "params":
        return [value.get(k) for k in PARAM_BOUNDS]
    return [value]


def csv_row(log_time_ns: int, state: Mapping[str, Any], n_joints: int, *, cls: type = State) -> list[str]:
    """One tick's CSV row (columns of :func:`csv_columns`)."""
    plan = csv_plan(cls)
    head = [v for c in plan if not c.per_joint for v in _tick_cells(c, log_time_ns, state)]
    joint = [(_get(state, c.path, strict=False),
              None if c.blank_unless is None else _get(state, c.blank_unless, strict=False))
             for c in plan if c.per_joint]
    per_joint: list[Any] = []
    for i in range(n_joints):
        for values, flags in joint:
            v = None if values is None or i >= len(values) else values[i]
            if flags is not None and not flags[i]:
                v = None  # the contract: alpha_meas empty when the joint is not observable
            per_joint.append(v)
    return [_cell(v) for v in (*head, *per_joint)]


def write_csv(states: Iterable[tuple[int, Mapping[str, Any]]], path: Path) -> int:
    """Write one row per recorded tick to ``path`` (atomically, through an exclusively created temporary
    file: never a planted one); returns the row count."""
    rows = 0
    with safefs.atomic_writer(path) as raw:
        f = io.TextIOWrapper(raw, encoding="utf-8", newline="")
        try:
            out = csv.writer(f)
            n_joints: int | None = None
            for log_time_ns, state in states:
                if n_joints is None:
                    n_joints = len(state["joints"]["alpha_cmd_deg"])
                    out.writerow(csv_columns(n_joints))
                out.writerow(csv_row(log_time_ns, state, n_joints))
                rows += 1
            if n_joints is None:
                out.writerow(list(TICK_COLUMNS))
        finally:
            f.flush()
            f.detach()  # the atomic writer closes (and renames) the file itself
    return rows
