"""The trials directory (``--data-dir``, default ``./trials``): one folder per trial, its metadata, the
paged listing, the report and CSV files, and recovery of trials the server never finished.

Layout: ``<root>/<id>/meta.json`` (written atomically), ``trial.mcap``, ``report.json``, ``report.html``,
``trial.csv`` (made on first request). A trial id is ``YYYYMMDDTHHMMSSZ-<slug of the name>`` (UTC start);
anything else is refused before a path is built. Nothing under the root is followed through a symlink
(``server.trials.safefs``), and a ``meta.json`` is trusted only for its own folder
(``server.trials.info.parse_meta``). Reports and CSV exports run in a small pool of child processes
(``server.trials.pool``), never in this process.
"""

from __future__ import annotations

import builtins  # the class's own list() method shadows the type in its body
import contextlib
import json
import logging
import os
import signal
import threading
from collections.abc import Callable, Iterator
from dataclasses import replace
from datetime import UTC, datetime
from pathlib import Path
from typing import Any

from server.core.errors import Rejected
from server.trials import mcapio, safefs
from server.trials.index import BadEntryError, TrialIndex
from server.trials.info import (
    CSV_NAME,
    HTML_NAME,
    MCAP_NAME,
    META_NAME,
    REPORT_NAME,
    SLUG_CHARS,
    TRIAL_ID,
    Segment,
    Segments,
    Status,
    TrialInfo,
    check_trial_id,
    slug,
)
from server.trials.pool import ChildPool
from server.trials.summary import CSV_TIMEOUT_S, JobError, run_job, summarize_in_child

__all__ = [
    "CSV_NAME",
    "HTML_NAME",
    "MCAP_NAME",
    "META_NAME",
    "REPORT_NAME",
    "TRIAL_ID",
    "ExportError",
    "Segment",
    "Segments",
    "Status",
    "TrialInfo",
    "TrialStore",
    "check_trial_id",
    "slug",
]

log = logging.getLogger(__name__)

PAGE_DEFAULT, PAGE_MAX = 50, 200
"""Trials in one page of the listing: by default, and at most."""
PAGE_SKIP_MAX = 200
"""Unreadable entries a page may pass over before it ends early (its ``next`` cursor goes on)."""
MAX_REPORT_BYTES = 16 << 20
"""Largest ``report.json`` read back, bytes."""
CSV_WAIT_S = 30.0
"""How long a CSV request waits for a place in the pool before it is refused (503), s."""


class ExportError(RuntimeError):
    """A CSV export that could not be made; ``busy`` when it may succeed later (the API answers 503, else
    500), the message says why."""

    def __init__(self, message: str, *, busy: bool) -> None:
        super().__init__(message)
        self.busy = busy


class TrialStore:
    """The data directory. Thread-safe; creates the root only when a trial is first recorded."""

    def __init__(self, root: Path, *, pool: ChildPool | None = None) -> None:
        self.root = Path(root)
        self.pool = pool or ChildPool()
        """Children for reports and CSV exports (at most ``pool.size`` at once)."""
        self.index = TrialIndex(self.root)
        self._lock = threading.Lock()
        self._csv_locks: dict[str, threading.Lock] = {}
        self._unsaved: dict[str, TrialInfo] = {}  # infos whose meta.json could not be written (disk full)
        self._stopping: str | None = None

    # ------------------------------------------------------------------ paths

    def _dir(self, trial_id: str) -> Path:
        check_trial_id(trial_id)
        return self.root / trial_id

    def _existing(self, trial_id: str) -> Path:
        path = self._dir(trial_id)
        if trial_id in self._unsaved:
            return path
        if not safefs.real_dir(path):
            why = " (a symlink: links are not followed)" if os.path.islink(path) else ""
            raise Rejected("not_found", f"no trial {trial_id}{why}")
        if not safefs.regular_file(path / META_NAME):
            raise Rejected("not_found", f"no trial {trial_id}")
        return path

    def mcap_path(self, trial_id: str) -> Path:
        return self._existing(trial_id) / MCAP_NAME

    def report_json_path(self, trial_id: str) -> Path:
        return self._existing(trial_id) / REPORT_NAME

    def report_html_path(self, trial_id: str) -> Path:
        path = self._existing(trial_id) / HTML_NAME
        if not safefs.regular_file(path):
            raise Rejected("not_found", f"trial {trial_id} has no report page ({self._no_report(trial_id)})")
        return path

    def open_file(self, trial_id: str, name: str) -> tuple[int, int]:
        """A read-only descriptor of one of the trial's files and its size; never through a symlink.
        ``Rejected("not_found")`` naming why when it is absent or not a regular file."""
        path = self._existing(trial_id) / name
        try:
            fd = safefs.open_regular(path)
        except OSError as exc:
            info = self.get(trial_id)
            why = info.error if name == MCAP_NAME and info.error else (exc.strerror or str(exc))
            raise Rejected("not_found", f"trial {trial_id} has no {name} ({why})") from None
        return fd, os.fstat(fd).st_size

    def csv_path(self, trial_id: str) -> Path:
        """The trial's CSV, written from its MCAP on first request by a child of the pool (one row per
        recorded tick). :class:`ExportError` when the pool has no place within ``CSV_WAIT_S`` or the export
        fails."""
        info = self.get(trial_id)
        folder = self._existing(trial_id)
        if info.status == "recording":
            raise Rejected("conflict", f"trial {trial_id} is still recording; stop it first for its CSV")
        if info.status == "damaged":
            raise Rejected("not_found", f"trial {trial_id} has no CSV: its recording is damaged "
                           f"({info.error})")
        mcap, path = folder / MCAP_NAME, folder / CSV_NAME
        if not safefs.regular_file(mcap):
            raise Rejected("not_found", f"trial {trial_id} has no recording ({info.error or 'no file'})")
        with self._lock:
            lock = self._csv_locks.setdefault(trial_id, threading.Lock())
        with lock:  # one export per trial at a time; a second request then finds the file made
            if not safefs.regular_file(path) or os.lstat(path).st_mtime < os.lstat(mcap).st_mtime:
                try:
                    run_job({"job": "csv", "folder": str(folder)}, pool=self.pool, timeout_s=CSV_TIMEOUT_S,
                            wait_s=CSV_WAIT_S)
                except JobError as exc:
                    log.error("trials: no CSV for %s: %s", trial_id, exc)
                    raise ExportError(f"trial {trial_id}: {exc}", busy=exc.busy) from None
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
            while os.path.lexists(self.root / trial_id):  # the same name twice within a second
                k += 1
                trial_id = f"{stamp}-{tail[: SLUG_CHARS - len(str(k)) - 1]}-{k}"
            check_trial_id(trial_id)
            (self.root / trial_id).mkdir()
            info = TrialInfo(id=trial_id, name=name, notes=notes, status="recording",
                             started_at=now.isoformat(timespec="milliseconds").replace("+00:00", "Z"),
                             source=source)
            self._write_meta(info, sync=True)
            self.index.added(trial_id)
        return info

    def _write_meta(self, info: TrialInfo, *, sync: bool) -> None:
        folder = self._dir(info.id)
        safefs.check_real_dir(folder)
        data = json.dumps(info.to_dict(), indent=1, allow_nan=False).encode()
        safefs.write_atomic(folder / META_NAME, data, sync=sync)
        self.index.stored(info)

    def save(self, info: TrialInfo, *, sync: bool = False) -> None:
        """Store ``info`` in its ``meta.json``. When that fails (a full disk) it is kept in memory, so the
        listing still tells the truth until the server stops, and the OSError is raised."""
        with self._lock:
            try:
                self._write_meta(info, sync=sync)
            except OSError:
                self._unsaved[info.id] = info
                raise
            self._unsaved.pop(info.id, None)

    def get(self, trial_id: str) -> TrialInfo:
        """The trial's metadata; ``Rejected("not_found")`` naming why when it is absent or untrusted."""
        check_trial_id(trial_id)
        with self._lock:
            if trial_id in self._unsaved:
                return self._unsaved[trial_id]
        self._existing(trial_id)
        try:
            return self.index.info(trial_id)
        except BadEntryError as exc:
            raise Rejected("not_found", f"trial {trial_id} has unreadable metadata: {exc}") from None
        except OSError as exc:
            raise Rejected("not_found", f"no trial {trial_id} ({exc.strerror or exc})") from None

    def page(self, *, limit: int = PAGE_DEFAULT,
             before: str | None = None) -> tuple[list[TrialInfo], str | None]:
        """Up to ``limit`` trials, newest first, older than ``before`` (an id) when given, and the cursor of
        the next page (None at the end). An entry that cannot be read is skipped with one warning
        naming its folder; the page never fails as a whole. Work: ``limit`` + ``PAGE_SKIP_MAX`` entries
        at most, each an ``lstat`` and a read only when its ``meta.json`` changed."""
        if not 1 <= limit <= PAGE_MAX:
            raise Rejected("invalid", f"limit must be 1 to {PAGE_MAX}, got {limit}", field="limit")
        if before is not None and (not isinstance(before, str) or TRIAL_ID.fullmatch(before) is None):
            raise Rejected("invalid", f"before must be a trial id such as 20260101T120000Z-my-trial, got "
                           f"{str(before)[:80]!r}", field="before")
        with self._lock:
            unsaved = dict(self._unsaved)
        ids = self.index.newest_first(before=before)
        if unsaved:
            extra = sorted((k for k in unsaved if before is None or k < before), reverse=True)
            ids = iter(sorted(set(ids).union(extra), reverse=True))
        out: list[TrialInfo] = []
        skipped = 0
        last: str | None = None
        for trial_id in ids:
            if len(out) == limit or skipped > PAGE_SKIP_MAX:
                return out, last
            last = trial_id
            if trial_id in unsaved:
                out.append(unsaved[trial_id])
                continue
            try:
                out.append(self.index.info(trial_id))
            except (BadEntryError, OSError):
                skipped += 1  # warned once by the index
        return out, None

    def list(self) -> list[TrialInfo]:
        """Every trial, newest first (reads every changed ``meta.json``: prefer :meth:`page`)."""
        out: list[TrialInfo] = []
        before: str | None = None
        while True:
            page, before = self.page(limit=PAGE_MAX, before=before)
            out.extend(page)
            if before is None:
                return out

    def report(self, trial_id: str) -> dict[str, Any] | None:
        """The stored report JSON, or None when there is none (or it cannot be read: logged)."""
        path = self._existing(trial_id) / REPORT_NAME
        if not safefs.regular_file(path):
            return None
        try:
            raw = safefs.read_bounded(path, MAX_REPORT_BYTES)
            if len(raw) > MAX_REPORT_BYTES:
                raise ValueError(f"over the bound of {MAX_REPORT_BYTES} bytes")
            report = json.loads(raw)
            if not isinstance(report, dict):
                raise ValueError("not a JSON object")
        except (OSError, ValueError, RecursionError) as exc:
            log.warning("trials: ignoring the report of %s: %s", trial_id, exc)
            return None
        return report

    # ------------------------------------------------------------------ finishing

    def finish(self, info: TrialInfo, *, status: Status, tolerance_deg: float | None = None) -> TrialInfo:
        """Segments, duration and the report (at ``tolerance_deg``, default the report's) from the trial's
        MCAP; ``meta.json`` saved with ``status``.

        The reading and the analysis run in a child of the pool (``server.trials.summary``): a long
        trial's report is seconds to tens of seconds of Python and numpy (about 1.5 s per 9000 ticks),
        which in this process would share the interpreter lock with the gait thread. When the pool is
        full or shutting down the trial is saved all the same, ``report_error`` saying why."""
        summary = summarize_in_child(self._dir(info.id), title=f"{info.name} ({info.id})",
                                     tolerance_deg=tolerance_deg, pool=self.pool)
        info = replace(info, status=status, segments=tuple(Segment(**seg) for seg in summary["segments"]),
                       duration_s=summary["duration_s"], ticks=summary["ticks"],
                       verdict=summary["verdict"], report_error=summary["report_error"])
        self.save(info, sync=True)
        return info

    @property
    def stopping(self) -> str | None:
        """Why :meth:`shutdown` was called (None while the server runs)."""
        return self._stopping

    def shutdown(self, reason: str) -> None:
        """The server is stopping: end the report and CSV children (their callers are answered at once,
        the trial saved with ``reason`` as why its report is missing) and stop recovery after the file
        it is in. Safe in a signal handler (no lock)."""
        self._stopping = reason
        self.pool.shutdown(reason)

    def recover_unfinished(self, *, limits: mcapio.Limits = mcapio.RECOVERY_LIMITS,
                           on_progress: Callable[[str], None] | None = None) -> builtins.list[TrialInfo]:
        """Trials whose ``meta.json`` still says ``recording`` (the server died): the MCAP is rewritten as a
        valid file with everything readable before the end, listed ``recovered``, and its report computed.

        Never raises for an entry: a file it cannot read (bounds in ``limits``: bytes and time per file)
        is listed ``damaged`` with the reason, its original left as it was; an entry it cannot trust is
        skipped with a warning. SIGINT or SIGTERM (or :meth:`shutdown`) stops it after the current step;
        the trials not reached stay ``recording`` for the next start. ``on_progress(id)`` is called after
        each trial (tests)."""
        out: list[TrialInfo] = []
        with self._stop_on_signals():
            for trial_id in list(self.index.newest_first()):
                if self._stopping is not None:
                    log.warning("trials: recovery stopped (%s); unfinished trials are left for the next "
                                "start", self._stopping)
                    break
                try:
                    info = self.index.info(trial_id)
                except (BadEntryError, OSError):
                    continue  # warned once by the index; an untrusted entry is never written
                if info.status != "recording":
                    continue
                try:
                    done = self._recover(info, limits)
                except Exception as exc:  # one bad entry never stops the console from starting
                    log.exception("trials: recovering %s failed", self.root / trial_id)
                    done = self._mark(info, "damaged", f"recovery failed: {type(exc).__name__}: {exc}")
                if done is not None:
                    out.append(done)
                if on_progress is not None:
                    on_progress(trial_id)
        return out

    def _recover(self, info: TrialInfo, limits: mcapio.Limits) -> TrialInfo | None:
        mcap = self._dir(info.id) / MCAP_NAME
        if not safefs.regular_file(mcap):
            if os.path.lexists(mcap):
                return self._mark(info, "damaged", f"{MCAP_NAME} is not a regular file (a symlink?); "
                                  f"links in the data directory are not followed")
            return self._mark(info, "failed", "the server stopped before anything was written to disk")
        try:
            result = mcapio.recover_file(mcap, mcap, limits=limits,
                                         should_stop=lambda: self._stopping is not None)
        except mcapio.UnreadableError as exc:
            if exc.budget and self._stopping is not None:
                return None  # left as it is: the next start recovers it
            log.error("trials: %s is damaged: %s", mcap, exc.reason)
            return self._mark(info, "damaged", f"{MCAP_NAME} is not a readable recording: {exc.reason}")
        except OSError as exc:
            log.error("trials: cannot recover %s: %s", info.id, exc)
            return self._mark(info, "failed", f"recovery failed: {exc.strerror or exc}")
        if result.messages == 0:
            return self._mark(info, "failed", "the server stopped before anything was written to disk")
        done = self.finish(info, status="recovered")
        if result.damage is not None:
            done = replace(done, error=f"kept what came before the damage: {result.damage}")
            self.save(done, sync=True)
        log.warning("trials: recovered %s (%d messages, %d ticks, %.1f s)", info.id, result.messages,
                    done.ticks, done.duration_s)
        return done

    def _mark(self, info: TrialInfo, status: Status, why: str) -> TrialInfo:
        marked = replace(info, status=status, error=why,
                         report_error=f"no report: the recording is damaged ({why})" if status == "damaged"
                         else info.report_error)
        try:
            self.save(marked, sync=True)
        except OSError as exc:  # kept in memory by save: listed all the same
            log.error("trials: cannot save %s as %s: %s", info.id, status, exc)
        return marked

    @contextlib.contextmanager
    def _stop_on_signals(self) -> Iterator[None]:
        """While recovering on the main thread: SIGINT and SIGTERM also stop the recovery (then reach the
        handler that was in place, as before). A signal left at its default ends the process anyway."""
        if threading.current_thread() is not threading.main_thread():
            yield
            return
        previous: dict[int, Any] = {}

        def handler(signum: int, frame: Any) -> None:
            self.shutdown(f"the server is shutting down ({signal.Signals(signum).name})")
            prev = previous.get(signum)
            if callable(prev):
                prev(signum, frame)

        for sig in (signal.SIGINT, signal.SIGTERM):
            current = signal.getsignal(sig)
            if callable(current):
                previous[sig] = current
                signal.signal(sig, handler)
        try:
            yield
        finally:
            for signum, prev in previous.items():
                signal.signal(signum, prev)

