"""The trials directory (``--data-dir``, default ``./trials``): one folder per trial, its metadata, listing,
the report and CSV files, and recovery of trials the server never finished.

Layout: ``<root>/<id>/meta.json`` (written atomically), ``trial.mcap``, ``report.json``, ``report.html``,
``trial.csv`` (made on first request). A trial id is ``YYYYMMDDTHHMMSSZ-<slug of the name>`` (UTC start);
anything else is refused before a path is built, and every path is checked to stay inside the root.
"""

from __future__ import annotations

import json
import logging
import os
import re
import subprocess
import sys
import threading
from collections.abc import Iterable, Iterator, Mapping
from dataclasses import asdict, dataclass, replace
from datetime import UTC, datetime
from pathlib import Path
from typing import Any, Literal

from server.core.errors import Rejected
from server.trials import mcapio

log = logging.getLogger(__name__)

TRIAL_ID = re.compile(r"[0-9]{8}T[0-9]{6}Z-[a-z0-9-]{1,40}")
"""A trial id (matched in full)."""
SLUG_CHARS = 40
MCAP_NAME, META_NAME, REPORT_NAME, HTML_NAME, CSV_NAME = (
    "trial.mcap", "meta.json", "report.json", "report.html", "trial.csv")

Status = Literal["recording", "done", "recovered", "failed"]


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
    """Why the recording failed, or null."""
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
        known = {f for f in cls.__dataclass_fields__}
        values = {k: v for k, v in data.items() if k in known}
        values["segments"] = tuple(Segment(**s) for s in data.get("segments", ()))
        return cls(**values)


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


def _write_json(path: Path, data: Any, *, sync: bool = False) -> None:
    """Write beside and rename into place, so a reader (or a crash) never sees half a file."""
    tmp = path.with_name(path.name + ".tmp")
    with open(tmp, "w") as f:
        json.dump(data, f, indent=1, allow_nan=False)
        if sync:
            f.flush()
            os.fsync(f.fileno())
    os.replace(tmp, path)


def _write_text(path: Path, text: str) -> None:
    tmp = path.with_name(path.name + ".tmp")
    tmp.write_text(text)
    os.replace(tmp, path)


class TrialStore:
    """The data directory. Thread-safe; creates the root only when a trial is first recorded."""

    def __init__(self, root: Path) -> None:
        self.root = Path(root)
        self._lock = threading.Lock()
        self._unsaved: dict[str, TrialInfo] = {}  # infos whose meta.json could not be written (disk full)

    # ------------------------------------------------------------------ paths

    def _dir(self, trial_id: str) -> Path:
        check_trial_id(trial_id)
        root = self.root.resolve()
        path = (root / trial_id).resolve()
        if path.parent != root:  # a symlinked trial folder pointing elsewhere
            raise Rejected("not_found", f"trial {trial_id} is not inside the trials directory")
        return path

    def _existing(self, trial_id: str) -> Path:
        path = self._dir(trial_id)
        if not (path / META_NAME).is_file() and trial_id not in self._unsaved:
            raise Rejected("not_found", f"no trial {trial_id}")
        return path

    def mcap_path(self, trial_id: str) -> Path:
        return self._existing(trial_id) / MCAP_NAME

    def report_json_path(self, trial_id: str) -> Path:
        return self._existing(trial_id) / REPORT_NAME

    def report_html_path(self, trial_id: str) -> Path:
        path = self._existing(trial_id) / HTML_NAME
        if not path.is_file():
            why = self._no_report(trial_id)
            raise Rejected("not_found", f"trial {trial_id} has no report page ({why})")
        return path

    def csv_path(self, trial_id: str) -> Path:
        """The trial's CSV, written from its MCAP on first request (one row per recorded tick)."""
        info = self.get(trial_id)
        path = self._existing(trial_id) / CSV_NAME
        if info.status == "recording":
            raise Rejected("conflict", f"trial {trial_id} is still recording; stop it first for its CSV")
        mcap = path.with_name(MCAP_NAME)
        if not mcap.is_file():
            raise Rejected("not_found", f"trial {trial_id} has no recording ({info.error or 'no file'})")
        with self._lock:
            if not path.is_file() or path.stat().st_mtime < mcap.stat().st_mtime:
                mcapio.write_csv(mcapio.read_states(mcap), path)
        return path

    def _no_report(self, trial_id: str) -> str:
        info = self.get(trial_id)
        if info.status == "recording":
            return "it is still recording"
        return info.report_error or info.error or "no report was computed"

    # ------------------------------------------------------------------ metadata

    def create(self, name: str, notes: str, *, source: str, now: datetime | None = None) -> TrialInfo:
        """A new trial folder and its ``meta.json`` (status ``recording``). Raises OSError when the data
        directory cannot take it."""
        now = (now or datetime.now(UTC)).astimezone(UTC)
        stamp, tail = f"{now:%Y%m%dT%H%M%SZ}", slug(name)
        with self._lock:
            self.root.mkdir(parents=True, exist_ok=True)
            trial_id, k = f"{stamp}-{tail}", 1
            while (self.root / trial_id).exists():  # the same name twice within a second
                k += 1
                trial_id = f"{stamp}-{tail[: SLUG_CHARS - len(str(k)) - 1]}-{k}"
            check_trial_id(trial_id)
            (self.root / trial_id).mkdir()
            info = TrialInfo(id=trial_id, name=name, notes=notes, status="recording",
                             started_at=now.isoformat(timespec="milliseconds").replace("+00:00", "Z"),
                             source=source)
            _write_json(self.root / trial_id / META_NAME, info.to_dict(), sync=True)
        return info

    def save(self, info: TrialInfo, *, sync: bool = False) -> None:
        """Store ``info`` in its ``meta.json``. When that fails (a full disk) it is kept in memory, so the
        listing still tells the truth until the server stops, and the OSError is raised."""
        path = self._dir(info.id) / META_NAME
        with self._lock:
            try:
                _write_json(path, info.to_dict(), sync=sync)
            except OSError:
                self._unsaved[info.id] = info
                raise
            self._unsaved.pop(info.id, None)

    def get(self, trial_id: str) -> TrialInfo:
        path = self._existing(trial_id) / META_NAME
        with self._lock:
            if trial_id in self._unsaved:
                return self._unsaved[trial_id]
        return TrialInfo.from_dict(json.loads(path.read_text()))

    def list(self) -> list[TrialInfo]:
        """Every trial, newest first."""
        return sorted(self._infos(), key=lambda i: i.id, reverse=True)

    def _infos(self) -> Iterator[TrialInfo]:
        seen: set[str] = set()
        if self.root.is_dir():
            for entry in self.root.iterdir():
                if TRIAL_ID.fullmatch(entry.name) and (entry / META_NAME).is_file():
                    try:
                        info = self.get(entry.name)
                    except (OSError, ValueError, TypeError, Rejected) as exc:
                        log.warning("trials: skipping %s: %s", entry, exc)
                        continue
                    seen.add(info.id)
                    yield info
        with self._lock:
            unsaved = [i for k, i in self._unsaved.items() if k not in seen]
        yield from unsaved

    def report(self, trial_id: str) -> dict[str, Any] | None:
        """The stored report JSON, or None when there is none."""
        path = self._existing(trial_id) / REPORT_NAME
        return json.loads(path.read_text()) if path.is_file() else None

    # ------------------------------------------------------------------ finishing

    def finish(self, info: TrialInfo, *, status: Status, tolerance_deg: float | None = None) -> TrialInfo:
        """Segments, duration and the report (at ``tolerance_deg``, default the report's) from the trial's
        MCAP; ``meta.json`` saved with ``status``.

        The reading and the analysis run in a child process (:func:`summarize`, ``python -m
        server.trials.store``): a long trial's report is seconds to tens of seconds of Python and numpy
        (about 1.5 s per 9000 ticks), which in this process would share the GIL with the gait thread."""
        summary = summarize_in_child(self._dir(info.id), title=f"{info.name} ({info.id})",
                                     tolerance_deg=tolerance_deg)
        info = replace(info, status=status, segments=tuple(Segment(**seg) for seg in summary["segments"]),
                       duration_s=summary["duration_s"], ticks=summary["ticks"],
                       verdict=summary["verdict"], report_error=summary["report_error"])
        self.save(info, sync=True)
        return info

    def recover_unfinished(self) -> list[TrialInfo]:
        """Trials whose ``meta.json`` still says ``recording`` (the server died): the MCAP is rewritten as a
        valid file with everything flushed before the end, listed ``recovered``, and its report computed."""
        out: list[TrialInfo] = []
        for info in self.list():
            if info.status != "recording":
                continue
            mcap = self._dir(info.id) / MCAP_NAME
            try:
                result = mcapio.recover_file(mcap, mcap) if mcap.is_file() else None
            except OSError as exc:
                log.error("trials: cannot recover %s: %s", info.id, exc)
                out.append(self._failed(info, f"recovery failed: {exc}"))
                continue
            if result is None or result.messages == 0:
                out.append(self._failed(info, "the server stopped before anything was written to disk"))
                continue
            done = self.finish(info, status="recovered")
            log.warning("trials: recovered %s (%d messages, %d ticks, %.1f s)", info.id, result.messages,
                        done.ticks, done.duration_s)
            out.append(done)
        return out

    def _failed(self, info: TrialInfo, why: str) -> TrialInfo:
        failed = replace(info, status="failed", error=why)
        self.save(failed, sync=True)
        return failed


FINISH_TIMEOUT_S = 600.0
"""How long the child that computes a trial's report may take, s (a 30-minute trial takes about 30 s)."""


def summarize(folder: Path, *, title: str, tolerance_deg: float | None = None) -> dict[str, Any]:
    """Read ``folder``'s MCAP, write ``report.json`` and ``report.html``, and return the JSON summary
    ``{segments, duration_s, ticks, verdict, report_error}`` (run in a child by :meth:`TrialStore.finish`)."""
    segs = Segments()
    states: list[dict[str, Any]] = []
    for _, state in mcapio.read_states(folder / MCAP_NAME):
        segs.add(state)
        states.append(state)
    verdict: str | None = None
    problem: str | None = None
    if not states:
        problem = "no state was recorded"
    else:
        try:
            metadata = mcapio.read_metadata(folder / MCAP_NAME)
            report, html = compute_report(states, title=title, tolerance_deg=tolerance_deg, metadata=metadata)
        except Exception as exc:  # the recording stays good; the report's failure is shown, not hidden
            log.exception("trials: no report for %s", folder.name)
            problem = f"the report could not be computed: {exc!r}"
        else:
            _write_json(folder / REPORT_NAME, report)
            _write_text(folder / HTML_NAME, html)
            verdict = report.get("verdict") if isinstance(report.get("verdict"), str) else None
    return {"segments": [asdict(seg) for seg in segs.segments()], "duration_s": segs.duration_s,
            "ticks": len(states), "verdict": verdict, "report_error": problem}


def summarize_in_child(folder: Path, *, title: str, tolerance_deg: float | None = None) -> dict[str, Any]:
    """:func:`summarize` in a child process; a child that fails gives a summary naming why."""
    cmd = [sys.executable, "-m", "server.trials.store", str(folder), "--title", title]
    if tolerance_deg is not None:
        cmd += ["--tolerance-deg", repr(float(tolerance_deg))]
    env = dict(os.environ)
    root = str(Path(__file__).resolve().parents[2])  # the package's parent, importable by the child
    env["PYTHONPATH"] = os.pathsep.join(p for p in (root, env.get("PYTHONPATH", "")) if p)
    try:
        done = subprocess.run(cmd, capture_output=True, text=True, timeout=FINISH_TIMEOUT_S, env=env,
                              check=False)
    except (OSError, subprocess.TimeoutExpired) as exc:
        why = f"the report process did not finish: {exc}"
    else:
        lines = done.stdout.strip().splitlines()
        if done.returncode == 0 and lines:
            return dict(json.loads(lines[-1]))
        tail = (done.stderr.strip().splitlines() or ["no output"])[-1]
        why = f"the report process failed (exit {done.returncode}): {tail}"
    log.error("trials: %s: %s", folder.name, why)
    return {"segments": [], "duration_s": 0.0, "ticks": 0, "verdict": None, "report_error": why}


def compute_report(states: Iterable[Mapping[str, Any]], *, title: str, tolerance_deg: float | None = None,
                   metadata: Mapping[str, Mapping[str, Any]] | None = None) -> tuple[dict[str, Any], str]:
    """The report JSON and its HTML page for recorded states (``server.trials.report`` and ``html``);
    ``metadata`` (the recording's) gives the body length and mass of the locomotion metrics."""
    from server.trials.html import render_html
    from server.trials.report import build_report
    from server.trials.series import TrialSeries

    states = list(states)
    options: dict[str, Any] = {} if tolerance_deg is None else {"tolerance_deg": tolerance_deg}
    report = build_report(states, metadata=metadata, **options)
    return report, render_html(report, TrialSeries.from_states(states), title=title)


def main(argv: list[str] | None = None) -> int:
    """``python -m server.trials.store FOLDER --title T [--tolerance-deg X]``: :func:`summarize` as one
    JSON line on stdout (the child of :meth:`TrialStore.finish`)."""
    import argparse

    p = argparse.ArgumentParser(prog="python -m server.trials.store")
    p.add_argument("folder", type=Path)
    p.add_argument("--title", required=True)
    p.add_argument("--tolerance-deg", type=float, default=None)
    args = p.parse_args(argv)
    summary = summarize(args.folder, title=args.title, tolerance_deg=args.tolerance_deg)
    print(json.dumps(summary, allow_nan=False), flush=True)
    return 0


if __name__ == "__main__":
    sys.exit(main())
