"""Trial files for tests and benchmarks, made quickly without running a robot.

- :func:`write_trial_mcap`: an MCAP of synthetic recorded states (a lateral undulation whose measured
  bend follows the command 40 ms late), finished or cut short. ``write_trial_mcap(p, seconds=600)`` is a
  10-minute trial at 100 Hz (60000 states, about 40 MB) in well under a minute: a CSV-export load test.
- :func:`make_trial` / :func:`make_data_dir`: trial folders with a ``meta.json`` (and optionally an
  MCAP); ``make_data_dir(root, 5000)`` is a 5000-trial data directory in a few seconds.
- hostile records: :func:`chunk_record` (a chunk with any declared sizes), :func:`zstd_bomb` (a few KB
  that inflate to more than 1 GiB), :func:`zero_tail` (a power cut's zero-filled tail).

The states have exactly the keys of ``user_dict(state)`` that the report and the CSV read (docs/trials.md).
"""

from __future__ import annotations

import json
import math
import struct
from datetime import UTC, datetime, timedelta
from pathlib import Path
from typing import Any

import numpy as np
import zstandard
from mcap.writer import CompressionType, Writer

import kinematics as kin
from server.core.bounds import gait_to_user
from server.trials.channels import STATE_TOPIC
from server.trials.store import MCAP_NAME, META_NAME, TrialInfo

MAGIC = b"\x89MCAP0\r\n"


def states(seconds: float, *, rate_hz: float = 100.0, gait_name: str = "lateral_undulation",
           text: dict[str, str] | None = None) -> list[dict[str, Any]]:
    """``seconds`` of recorded states at ``rate_hz``; ``text`` overrides string fields (``mode``, ``motion``,
    ``safety``, ``gait`` (its name), ``morphology`` (its name)) to put any text in the CSV."""
    gait = gait_to_user(kin.GaitParams(name=gait_name))
    p = kin.GaitParams(name=gait_name)
    t = np.arange(1, round(seconds * rate_hz) + 1) / rate_hz
    alpha, beta = kin.joint_angles(p.name, t, p, beta0=np.zeros(5))
    late, _ = kin.joint_angles(p.name, t - 0.04, p, beta0=np.zeros(5))
    cmd, meas, bcmd = np.degrees(alpha), np.degrees(late), np.degrees(beta)
    text = text or {}
    shown_gait = {**gait, "name": text.get("gait", gait["name"])}
    morphology = {"name": text.get("morphology", "planar"), "beta_deg": [0.0] * 5}
    out = []
    for k in range(t.shape[0]):
        out.append({
            "t": float(t[k]), "tick": k + 1, "mode": text.get("mode", "running"),
            "motion": text.get("motion", "running"), "safety": text.get("safety", "ok"),
            "gait": shown_gait, "gait_effective": gait, "envelope": 1.0, "phase_rad": 0.0,
            "roll_angle_rad": 0.0, "morphology": morphology, "transition": None,
            "joints": {"alpha_cmd_deg": cmd[k].tolist(), "alpha_meas_deg": meas[k].tolist(),
                       "observable": [True] * 5, "beta_cmd_deg": bcmd[k].tolist(),
                       "beta_meas_deg": bcmd[k].tolist(), "measured_fresh": True},
        })
    return out


def write_trial_mcap(path: Path, *, seconds: float = 2.0, rate_hz: float = 100.0, finish: bool = True,
                     recorded: list[dict[str, Any]] | None = None, chunk_size: int = 256 * 1024) -> int:
    """An MCAP of ``recorded`` states (default :func:`states`) on ``/state``; returns the count. Not
    ``finish``-ed, it stops after its last full chunk, as a killed recorder leaves it."""
    recorded = states(seconds, rate_hz=rate_hz) if recorded is None else recorded
    with open(path, "wb") as f:
        w = Writer(f, compression=CompressionType.ZSTD, chunk_size=chunk_size)
        w.start(profile="", library="tests.trial_fixtures")
        w.add_metadata("trial", {"file": MCAP_NAME})
        schema = w.register_schema("State", "jsonschema", b"{}")
        channel = w.register_channel(STATE_TOPIC, "json", schema)
        t0 = 1_700_000_000_000_000_000
        for k, s in enumerate(recorded):
            ns = t0 + round(s["t"] * 1e9)
            w.add_message(channel, ns, json.dumps(s, separators=(",", ":")).encode(), ns, sequence=k)
        if finish:
            w.finish()
        else:
            f.flush()
            # The writer holds its open chunk in memory: what is on disk ends after the last full chunk.
    return len(recorded)


def trial_id(k: int, *, name: str = "trial", start: datetime | None = None) -> str:
    """The id of the ``k``-th trial (one second apart), newest last."""
    when = (start or datetime(2026, 1, 1, tzinfo=UTC)) + timedelta(seconds=k)
    return f"{when:%Y%m%dT%H%M%SZ}-{name}"


def make_trial(root: Path, tid: str, *, status: str = "done", seconds: float | None = None,
               finish: bool = True, name: str | None = None, chunk_size: int = 32 * 1024,
               **fields: Any) -> Path:
    """A trial folder ``root/tid`` with its ``meta.json`` (and an MCAP of ``seconds`` at 50 Hz in chunks
    of ``chunk_size`` when given)."""
    folder = root / tid
    folder.mkdir(parents=True)
    fields.setdefault("notes", "")
    info = TrialInfo(id=tid, name=name or tid.split("-", 1)[1], status=status,  # type: ignore[arg-type]
                     started_at=f"{tid[:4]}-{tid[4:6]}-{tid[6:8]}T{tid[9:11]}:{tid[11:13]}:{tid[13:15]}.000Z",
                     **fields)
    (folder / META_NAME).write_text(json.dumps(info.to_dict()))
    if seconds is not None:
        write_trial_mcap(folder / MCAP_NAME, seconds=seconds, finish=finish, rate_hz=50.0,
                         chunk_size=chunk_size)
    return folder


def make_data_dir(root: Path, n: int, *, status: str = "done") -> list[str]:
    """``n`` trial folders with small ``meta.json`` files (no MCAP); their ids, oldest first."""
    ids = [trial_id(k) for k in range(n)]
    root.mkdir(parents=True, exist_ok=True)
    for tid in ids:
        (root / tid).mkdir()
        meta = {"id": tid, "name": "trial", "notes": "", "status": status,
                "started_at": "2026-01-01T00:00:00.000Z", "duration_s": 1.0, "ticks": 100}
        (root / tid / META_NAME).write_text(json.dumps(meta))
    return ids


def chunk_record(records: bytes, *, compression: str = "zstd", declared_size: int | None = None,
                 compressed: bytes | None = None) -> bytes:
    """One MCAP chunk record holding ``records`` (compressed with ``compression`` unless ``compressed`` is
    given), declaring ``declared_size`` inflated bytes (default the true size)."""
    if compressed is None:
        compressed = zstandard.ZstdCompressor().compress(records) if compression == "zstd" else records
    size = len(records) if declared_size is None else declared_size
    name = compression.encode()
    body = (struct.pack("<QQQI", 0, 0, size, 0) + struct.pack("<I", len(name)) + name
            + struct.pack("<Q", len(compressed)) + compressed)
    return struct.pack("<BQ", 0x06, len(body)) + body


def zstd_bomb(total: int = (1 << 30) + (1 << 26)) -> bytes:
    """A few KB of zstd that inflate to ``total`` zero bytes (one compressed frame of 16 MiB, repeated)."""
    piece = 16 << 20
    frame = zstandard.ZstdCompressor(level=19).compress(bytes(piece))
    return frame * math.ceil(total / piece)


def head_of(path: Path) -> bytes:
    """The magic and the records before the first chunk of an MCAP made by :func:`write_trial_mcap`."""
    data = path.read_bytes()
    pos = len(MAGIC)
    while pos < len(data):
        opcode, length = struct.unpack_from("<BQ", data, pos)
        if opcode == 0x06:
            return data[:pos]
        pos += 9 + length
    return data


def zero_tail(path: Path, fraction: float) -> None:
    """Zero the last ``fraction`` of ``path``, as a power cut leaves a file whose size was written before
    its data (the file keeps its length)."""
    data = bytearray(path.read_bytes())
    cut = int(len(data) * (1 - fraction))
    data[cut:] = bytes(len(data) - cut)
    path.write_bytes(bytes(data))
