"""A trial's metadata (``meta.json``): what it holds, how its id is made, and how a stored one is read back.

``meta.json`` is input like any other (it may be damaged, planted or edited by hand): :func:`parse_meta`
takes only an object of the expected fields and types, for the folder it sits in, and names what is
wrong otherwise.
"""

from __future__ import annotations

import json
import math
import re
from collections.abc import Mapping
from dataclasses import asdict, dataclass, fields
from typing import Any, Literal, get_args

from server.core.errors import Rejected

TRIAL_ID = re.compile(r"[0-9]{8}T[0-9]{6}Z-[a-z0-9-]{1,40}")
"""A trial id (matched in full)."""
SLUG_CHARS = 40
MCAP_NAME, META_NAME, REPORT_NAME, HTML_NAME, CSV_NAME = (
    "trial.mcap", "meta.json", "report.json", "report.html", "trial.csv")
MAX_META_BYTES = 4 << 20
"""Largest ``meta.json`` read, bytes (a long trial with thousands of gait changes is about 1 MB)."""

Status = Literal["recording", "done", "recovered", "failed", "damaged"]
STATUSES: tuple[str, ...] = get_args(Status)


@dataclass(frozen=True)
class Segment:
    """A stretch of the trial with one commanded gait (target name and parameters)."""

    gait: dict[str, Any]
    """The gait target, user units (as in the state's ``gait``)."""
    t_start_s: float
    """Trial time of its first tick, s (0 = the first recorded tick)."""
    t_end_s: float
    """Trial time of its last tick, s."""


@dataclass(frozen=True)
class TrialInfo:
    """One trial as listed (``GET /api/trials``) and stored in ``meta.json``."""

    id: str
    name: str
    notes: str
    status: Status
    started_at: str
    """UTC start, ISO 8601."""
    duration_s: float = 0.0
    """Trial time from the first to the last recorded tick, s."""
    segments: tuple[Segment, ...] = ()
    verdict: str | None = None
    """The report's verdict (``pass``, ``fail``, ``not_checkable``); null while recording or without one."""
    error: str | None = None
    """Why the recording failed or is damaged; for a recovered one, what of its file could not be read."""
    dropped: int = 0
    """States the recorder's full queue dropped (never the gait loop's ticks)."""
    ticks: int = 0
    """States recorded."""
    source: str = ""
    """Who started it (``api:<client>``, ``script``, ...)."""
    report_error: str | None = None
    """Why no report could be computed (the recording itself is fine), or null."""

    def to_dict(self) -> dict[str, Any]:
        out = asdict(self)
        out["segments"] = [asdict(s) for s in self.segments]
        return out

    @classmethod
    def from_dict(cls, data: Mapping[str, Any]) -> TrialInfo:
        """From a stored dict; ValueError naming the field when a field is missing or of the wrong type."""
        if not isinstance(data, Mapping):
            raise ValueError(f"expected a JSON object, got {type(data).__name__}")
        values: dict[str, Any] = {}
        for f in fields(cls):
            if f.name not in data:
                if f.name in _REQUIRED:
                    raise ValueError(f"{f.name} is missing")
                continue
            values[f.name] = _checked(f.name, data[f.name])
        return cls(**values)


_REQUIRED = frozenset({"id", "name", "notes", "status", "started_at"})
_TEXT = frozenset({"id", "name", "notes", "started_at", "source"})
_OPTIONAL_TEXT = frozenset({"verdict", "error", "report_error"})


def _checked(name: str, value: Any) -> Any:
    if name in _TEXT or (name in _OPTIONAL_TEXT and value is not None):
        if not isinstance(value, str):
            raise ValueError(f"{name} must be a string, got {type(value).__name__}")
        return value
    if name in _OPTIONAL_TEXT:
        return None
    if name == "status":
        if value not in STATUSES:
            raise ValueError(f"status must be one of {', '.join(STATUSES)}, got {str(value)[:40]!r}")
        return value
    if name in ("dropped", "ticks"):
        if not isinstance(value, int) or isinstance(value, bool) or value < 0:
            raise ValueError(f"{name} must be an integer >= 0, got {str(value)[:40]!r}")
        return value
    if name == "duration_s":
        return _number(name, value)
    if name == "segments":
        if not isinstance(value, list):
            raise ValueError(f"segments must be a list, got {type(value).__name__}")
        out = []
        for k, seg in enumerate(value):
            if not isinstance(seg, dict) or not isinstance(seg.get("gait"), dict):
                raise ValueError(f"segments[{k}] must be an object with a gait object")
            start = _number(f"segments[{k}].t_start_s", seg.get("t_start_s"))
            out.append(Segment(gait=seg["gait"], t_start_s=start,
                               t_end_s=_number(f"segments[{k}].t_end_s", seg.get("t_end_s"))))
        return tuple(out)
    raise AssertionError(name)


def _number(name: str, value: Any) -> float:
    if not isinstance(value, int | float) or isinstance(value, bool) or not math.isfinite(value):
        raise ValueError(f"{name} must be a finite number, got {str(value)[:40]!r}")
    return float(value)


def parse_meta(raw: bytes, *, folder: str) -> TrialInfo:
    """The TrialInfo of ``folder``'s ``meta.json`` bytes; ValueError saying what is wrong (not JSON, nested
    too deep, not an object, a field of the wrong type, or the id of another folder)."""
    if len(raw) > MAX_META_BYTES:
        raise ValueError(f"meta.json is over the bound of {MAX_META_BYTES} bytes")
    try:
        data = json.loads(raw)
    except RecursionError:
        raise ValueError("meta.json is nested too deep") from None
    except (ValueError, UnicodeDecodeError) as exc:
        raise ValueError(f"meta.json is not JSON ({exc})"[:200]) from None
    try:
        json.dumps(data, ensure_ascii=False).encode("utf-8")
    except UnicodeEncodeError:
        raise ValueError("meta.json holds text that is not valid Unicode (a lone surrogate)") from None
    info = TrialInfo.from_dict(data)
    if info.id != folder:
        # A planted or copied file: trusting it would let this folder stand for (and rewrite) another trial.
        raise ValueError(f"meta.json names trial {info.id[:80]!r}, not its own folder")
    return info


def slug(name: str) -> str:
    """The id's tail: lower-case letters, digits and dashes, at most 40 characters (``trial`` if empty)."""
    s = re.sub(r"[^a-z0-9]+", "-", name.lower()).strip("-")[:SLUG_CHARS].strip("-")
    return s or "trial"


def check_trial_id(trial_id: object) -> str:
    """``trial_id`` if it is a well-formed id, else ``Rejected("invalid")`` naming the field and the form."""
    if not isinstance(trial_id, str) or TRIAL_ID.fullmatch(trial_id) is None:
        shown = repr(trial_id)[:80]
        raise Rejected("invalid", f"trial id must look like 20260101T120000Z-my-trial "
                       f"(UTC start, then a slug of a-z, 0-9 and -), got {shown}", field="trial_id")
    return trial_id


class Segments:
    """Builds the gait segments tick by tick (one per run of the same gait target)."""

    def __init__(self) -> None:
        self._t0: float | None = None
        self._done: list[Segment] = []
        self._open: tuple[dict[str, Any], float, float] | None = None

    def add(self, state: Mapping[str, Any]) -> None:
        t = float(state["t"])
        if self._t0 is None:
            self._t0 = t
        rel = t - self._t0
        gait = state["gait"]
        if self._open is not None and self._open[0] == gait:
            self._open = (gait, self._open[1], rel)
            return
        if self._open is not None:
            self._done.append(Segment(*self._open))
        self._open = (gait, rel, rel)

    @property
    def duration_s(self) -> float:
        return 0.0 if self._open is None else self._open[2]

    def segments(self) -> tuple[Segment, ...]:
        return (*self._done, *(() if self._open is None else (Segment(*self._open),)))
