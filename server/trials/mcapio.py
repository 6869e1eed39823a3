"""Reading trial MCAP files (finished or cut short), recovering a cut one, and the CSV export.

Files are written by the Foxglove SDK (``recorder.py``); everything here uses the ``mcap`` package.
Reading streams the records in file order, which is log-time order for these files (one thread logs
them), and stops cleanly where a file that was never finished (the server was killed) ends: a record
cut in half, a chunk never completed. What was flushed before that is all there.
"""

from __future__ import annotations

import csv
import json
import os
import struct
from collections.abc import Iterable, Iterator, Mapping, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import IO, Any

import mcap.records as rec
from mcap.exceptions import EndOfFile, McapError
from mcap.reader import make_reader
from mcap.stream_reader import StreamReader
from mcap.writer import CompressionType, Writer

from server.core.bounds import PARAM_BOUNDS
from server.trials.channels import STATE_TOPIC

_TRUNCATED = (EndOfFile, struct.error, McapError)
"""What the stream reader raises where an unfinished file stops (a partial record or chunk)."""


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


class _Stream:
    """The records of a file in order, up to where it stops; ``truncated`` says whether it stopped early."""

    def __init__(self, f: IO[bytes]) -> None:
        self._f = f
        self.truncated = False

    def __iter__(self) -> Iterator[rec.McapRecord]:
        try:
            yield from StreamReader(self._f, skip_magic=False).records
        except _TRUNCATED:
            self.truncated = True  # the rest of the file was never written


def is_complete(path: Path) -> bool:
    """Whether ``path`` is a finished MCAP (its summary and footer readable)."""
    try:
        with open(path, "rb") as f:
            make_reader(f).get_summary()
            f.seek(-8, os.SEEK_END)
            return f.read(8) == b"\x89MCAP0\r\n"
    except (OSError, *_TRUNCATED):
        return False


def _messages(f: IO[bytes], topics: Iterable[str] | None) -> Iterator[Message]:
    wanted = None if topics is None else set(topics)
    schemas: dict[int, rec.Schema] = {}
    channels: dict[int, rec.Channel] = {}
    for r in _Stream(f):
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


def read_messages(path: Path, topics: Iterable[str] | None = None) -> Iterator[Message]:
    """The messages of ``topics`` (all when None), in file order, finished file or not."""
    with open(path, "rb") as f:
        yield from _messages(f, topics)


def read_states(path: Path) -> Iterator[tuple[int, dict[str, Any]]]:
    """``(log_time_ns, state dict)`` for every recorded tick, in order (``user_dict(state)`` shape)."""
    for m in read_messages(path, (STATE_TOPIC,)):
        yield m.log_time_ns, json.loads(m.data)


def read_metadata(path: Path) -> dict[str, dict[str, str]]:
    """The MCAP metadata records by name (the recorder writes them first, so a cut file has them)."""
    out: dict[str, dict[str, str]] = {}
    with open(path, "rb") as f:
        for r in _Stream(f):
            if isinstance(r, rec.Metadata):
                out[r.name] = dict(r.metadata)
    return out


def recover_file(src: Path, dst: Path) -> Recovered:
    """Rewrite what ``src`` holds (a file whose writer died) as a finished MCAP at ``dst``.

    Schemas, channels, metadata and every message up to where ``src`` stops are copied; ``dst`` is
    written beside and renamed into place, so a crash during recovery leaves ``src`` untouched.
    """
    tmp = dst.with_name(dst.name + ".tmp")
    count, first, last = 0, None, None
    with open(src, "rb") as f, open(tmp, "wb") as out:
        stream = _Stream(f)
        writer = Writer(out, compression=CompressionType.ZSTD)
        writer.start(profile="", library="milr recovery (mcap python)")
        schema_ids: dict[int, int] = {}
        channel_ids: dict[int, int] = {}
        for r in stream:
            if isinstance(r, rec.Schema):
                schema_ids[r.id] = writer.register_schema(r.name, r.encoding, r.data)
            elif isinstance(r, rec.Channel):
                channel_ids[r.id] = writer.register_channel(r.topic, r.message_encoding,
                                                            schema_ids.get(r.schema_id, 0), dict(r.metadata))
            elif isinstance(r, rec.Metadata):
                writer.add_metadata(r.name, dict(r.metadata))
            elif isinstance(r, rec.Message) and r.channel_id in channel_ids:
                writer.add_message(channel_ids[r.channel_id], r.log_time, r.data, r.publish_time,
                                   sequence=r.sequence)
                count += 1
                first = r.log_time if first is None else first
                last = r.log_time
        writer.finish()
        out.flush()
        os.fsync(out.fileno())
    os.replace(tmp, dst)
    return Recovered(count, first, last, stream.truncated)


# ------------------------------------------------------------------ CSV

_JOINT_COLUMNS: tuple[tuple[str, str], ...] = (
    ("alpha_cmd_deg", "alpha_cmd_deg"),
    ("alpha_meas_deg", "alpha_meas_deg"),
    ("observable", "observable"),
    ("beta_cmd_deg", "beta_cmd_deg"),
    ("beta_meas_deg", "beta_meas_deg"),
    ("cable_left_cmd_mm", "cable_left_cmd_mm"),
    ("cable_right_cmd_mm", "cable_right_cmd_mm"),
    ("cable_left_meas_mm", "cable_left_meas_mm"),
    ("cable_right_meas_mm", "cable_right_meas_mm"),
)
"""Per-joint CSV columns (``<name>_<i>``) and the ``joints`` key each comes from."""

TICK_COLUMNS: tuple[str, ...] = ("time_s", "log_time_ns", "tick", "mode", "motion", "safety", "gait",
                                 "morphology", "envelope", "phase_rad", "measured_fresh",
                                 *(f"gait_{k}" for k in PARAM_BOUNDS))
"""The CSV columns before the per-joint ones (``gait_<field>``: the effective parameters)."""


def csv_columns(n_joints: int) -> list[str]:
    """Every CSV column, in order, for ``n_joints`` joints."""
    return [*TICK_COLUMNS, *(f"{name}_{i}" for i in range(n_joints) for name, _ in _JOINT_COLUMNS)]


def _cell(value: Any) -> str:
    if value is None:
        return ""
    if isinstance(value, bool):
        return "1" if value else "0"
    if isinstance(value, list):
        return ";".join(_cell(v) for v in value)
    if isinstance(value, float):
        return repr(value)
    return str(value)


def _joint_value(joints: Mapping[str, Any], key: str, i: int) -> Any:
    values: Sequence[Any] | None = joints.get(key)
    return None if values is None or i >= len(values) else values[i]


def csv_row(log_time_ns: int, state: Mapping[str, Any], n_joints: int) -> list[str]:
    """One tick's CSV row (columns of :func:`csv_columns`)."""
    eff = state["gait_effective"]
    head = [state["t"], log_time_ns, state["tick"], state["mode"], state["motion"], state["safety"],
            state["gait"]["name"], state["morphology"]["name"], state["envelope"], state["phase_rad"],
            state["joints"]["measured_fresh"], *(eff.get(k) for k in PARAM_BOUNDS)]
    joints = state["joints"]
    observable = joints.get("observable")
    per_joint: list[Any] = []
    for i in range(n_joints):
        for _, key in _JOINT_COLUMNS:
            v = _joint_value(joints, key, i)
            if key == "alpha_meas_deg" and observable is not None and not observable[i]:
                v = None  # the contract: empty when the joint is not observable
            per_joint.append(v)
    return [_cell(v) for v in (*head, *per_joint)]


def write_csv(states: Iterable[tuple[int, Mapping[str, Any]]], path: Path) -> int:
    """Write one row per recorded tick to ``path`` (atomically); returns the row count."""
    tmp = path.with_name(path.name + ".tmp")
    rows = 0
    with open(tmp, "w", newline="") as f:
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
    os.replace(tmp, path)
    return rows
