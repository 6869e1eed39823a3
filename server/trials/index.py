"""The trials index: the ids of the data directory, newest first, and their parsed ``meta.json``.

A listing must not open every ``meta.json`` (5000 trials took 5 s of the interpreter lock the gait
thread needs). The ids are the folder names, read with one ``scandir`` and kept sorted until the
directory changes (its mtime) or ``RESCAN_S`` passes; a ``meta.json`` is parsed once and kept while its
``lstat`` stamp (inode, size, mtime) is unchanged (looked at again at most every ``RESCAN_S``), so a
repeated page costs dictionary lookups, and opens only the files that changed. A bad entry is
remembered by its stamp too, and warned about once.
"""

from __future__ import annotations

import bisect
import logging
import os
import stat
import threading
import time
from collections.abc import Iterator
from pathlib import Path

from server.trials import safefs
from server.trials.info import MAX_META_BYTES, META_NAME, TRIAL_ID, TrialInfo, parse_meta

log = logging.getLogger(__name__)

RESCAN_S = 2.0
"""Longest time the ids are kept without looking at the directory again, s (another process, such as
``milr trial --out`` into the same directory, may add a trial within the directory's mtime step)."""

Stamp = tuple[int, int, int]


class BadEntryError(ValueError):
    """A trial folder whose ``meta.json`` cannot be trusted; the message names the folder and why."""


class TrialIndex:
    """Ids and cached metadata of one data directory (thread-safe)."""

    def __init__(self, root: Path, *, rescan_s: float = RESCAN_S) -> None:
        self.root = root
        self.rescan_s = rescan_s
        self._lock = threading.Lock()
        self._asc: list[str] = []  # ids, oldest first
        self._dir_stamp: int | None = None
        self._scanned_at = -float("inf")
        self._root_str = os.fspath(root)
        # id -> (meta.json's stamp, what it parsed to, when the stamp was last checked)
        self._infos: dict[str, tuple[Stamp, TrialInfo | BadEntryError, float]] = {}
        self._warned_links: set[str] = set()
        self.meta_reads = 0
        """``meta.json`` files opened so far (for tests and benchmarks: a page opens only what changed)."""
        self.scans = 0
        """Directory scans so far."""

    # ------------------------------------------------------------------ ids

    def _fresh(self) -> list[str]:
        try:
            mtime = os.stat(self.root).st_mtime_ns
        except OSError:
            return []
        now = time.monotonic()
        if mtime == self._dir_stamp and now - self._scanned_at < self.rescan_s:
            return self._asc
        ids: list[str] = []
        try:
            with os.scandir(self.root) as entries:
                for entry in entries:
                    if TRIAL_ID.fullmatch(entry.name) is None:
                        continue
                    if entry.is_symlink():
                        if entry.name not in self._warned_links:
                            self._warned_links.add(entry.name)
                            log.warning("trials: skipping %s: a symlink (links in the data directory are "
                                        "not followed)", self.root / entry.name)
                        continue
                    if entry.is_dir(follow_symlinks=False):
                        ids.append(entry.name)
        except OSError as exc:
            log.error("trials: cannot list %s: %s", self.root, exc)
            return self._asc
        ids.sort()
        self._asc, self._dir_stamp, self._scanned_at = ids, mtime, now
        self.scans += 1
        gone = set(self._infos).difference(ids)
        for trial_id in gone:
            del self._infos[trial_id]
        return ids

    def added(self, trial_id: str) -> None:
        """The store made ``trial_id``: list it now (the directory's mtime may not have moved)."""
        with self._lock:
            k = bisect.bisect_left(self._asc, trial_id)
            if k == len(self._asc) or self._asc[k] != trial_id:
                self._asc = [*self._asc[:k], trial_id, *self._asc[k:]]

    def newest_first(self, *, before: str | None = None) -> Iterator[str]:
        """The ids, newest first, only those sorting before ``before`` when given."""
        with self._lock:
            asc = self._fresh()
        end = len(asc) if before is None else bisect.bisect_left(asc, before)
        for k in range(end - 1, -1, -1):
            yield asc[k]

    def __len__(self) -> int:
        with self._lock:
            return len(self._fresh())

    # ------------------------------------------------------------------ metadata

    def info(self, trial_id: str) -> TrialInfo:
        """The parsed ``meta.json`` of ``trial_id`` (re-read only when its stamp changed; the stamp itself
        looked at again at most every ``rescan_s``, as the ids are: the store's own writes update the
        cache at once through :meth:`stored`); :class:`BadEntryError` naming the folder when it cannot be
        trusted, OSError when it is absent."""
        now = time.monotonic()
        with self._lock:
            cached = self._infos.get(trial_id)
        if cached is not None and now - cached[2] < self.rescan_s:
            return self._answer(cached[1])
        path = os.path.join(self._root_str, trial_id, META_NAME)  # str paths: a page makes 50 of them
        st = os.lstat(path)
        stamp = (st.st_ino, st.st_size, st.st_mtime_ns)
        if cached is not None and cached[0] == stamp:
            with self._lock:
                self._infos[trial_id] = (stamp, cached[1], now)
            return self._answer(cached[1])
        result: TrialInfo | BadEntryError
        try:
            if not stat.S_ISREG(st.st_mode):
                raise ValueError("meta.json is a symlink or not a regular file (links are not followed)")
            if not safefs.real_dir(self.root / trial_id):
                raise ValueError("the folder is a symlink (links are not followed)")
            self.meta_reads += 1
            result = parse_meta(safefs.read_bounded(path, MAX_META_BYTES), folder=trial_id)
        except (OSError, ValueError) as exc:
            result = BadEntryError(f"{self.root / trial_id}: {exc}")
            log.warning("trials: skipping %s", result)
        with self._lock:
            self._infos[trial_id] = (stamp, result, now)
        return self._answer(result)

    @staticmethod
    def _answer(result: TrialInfo | BadEntryError) -> TrialInfo:
        if isinstance(result, BadEntryError):
            raise result
        return result

    def stored(self, info: TrialInfo) -> None:
        """``info`` was just written to its ``meta.json``: keep it under the file's new stamp."""
        try:
            st = os.lstat(self.root / info.id / META_NAME)
        except OSError:
            return
        with self._lock:
            self._infos[info.id] = ((st.st_ino, st.st_size, st.st_mtime_ns), info, time.monotonic())
