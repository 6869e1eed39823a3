"""A small bounded pool of child processes for the trials' bulk work (reports, CSV exports).

The console's process shares one interpreter lock with the gait thread, so a report (seconds of numpy)
or a CSV export (tens of seconds of JSON) runs in a child. At most ``size`` children run at once; up to
``max_waiting`` callers wait for a place, in order; past that a call is refused at once with
:class:`PoolBusyError` saying how many run and wait. :meth:`ChildPool.shutdown` (safe in a signal
handler: it takes no lock) ends the running children and refuses the waiting ones, so every caller
gets an answer promptly when the server stops.
"""

from __future__ import annotations

import contextlib
import logging
import os
import subprocess
import threading
import time
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path

log = logging.getLogger(__name__)

POOL_SIZE = 2
"""Children at once (the machine may have two cores; the gait thread needs one)."""
MAX_WAITING = 8
"""Callers that may wait for a place; the next is refused."""
_POLL_S = 0.1  # a waiter looks at the shutdown flag this often (the signal handler cannot notify it)


class PoolBusyError(RuntimeError):
    """No place in the pool (all running and the queue full, or no place within the wait)."""


class PoolClosedError(RuntimeError):
    """The pool is shutting down; the message says why."""


@dataclass(frozen=True)
class ChildResult:
    """What one child did."""

    returncode: int
    stdout: str
    stderr: str
    stopped: str | None = None
    """Why the pool ended the child (shutdown), or None."""


def child_env() -> dict[str, str]:
    """The environment of a child: this one, with the package importable."""
    env = dict(os.environ)
    root = str(Path(__file__).resolve().parents[2])
    env["PYTHONPATH"] = os.pathsep.join(p for p in (root, env.get("PYTHONPATH", "")) if p)
    return env


class ChildPool:
    """Runs commands in at most ``size`` children at once (thread-safe)."""

    def __init__(self, *, size: int = POOL_SIZE, max_waiting: int = MAX_WAITING,
                 what: str = "report") -> None:
        if size < 1 or max_waiting < 0:
            raise ValueError(f"pool size must be >= 1 and max_waiting >= 0, got {size} and {max_waiting}")
        self.size = size
        self.max_waiting = max_waiting
        self.what = what
        self._cond = threading.Condition()
        self._running: set[subprocess.Popen[str]] = set()
        self._waiting = 0
        self._closing: str | None = None
        self.peak = 0
        """Most children that ran at once so far."""
        self.started = 0
        """Children started so far."""

    @property
    def running(self) -> int:
        """Children running now."""
        return len(self._running)

    @property
    def waiting(self) -> int:
        """Callers waiting for a place now."""
        return self._waiting

    def _place(self, wait_s: float) -> None:
        """Wait (under the condition) for a place; raise why there is none."""
        if self._closing is not None:
            raise PoolClosedError(self._closing)
        if len(self._running) >= self.size and self._waiting >= self.max_waiting:
            raise PoolBusyError(f"{len(self._running)} {self.what} processes are running and "
                                f"{self._waiting} waiting (bounds {self.size} and {self.max_waiting})")
        self._waiting += 1
        deadline = time.monotonic() + wait_s
        try:
            while len(self._running) >= self.size and self._closing is None:
                left = deadline - time.monotonic()
                if left <= 0:
                    raise PoolBusyError(f"no {self.what} process became free within {wait_s:g} s "
                                        f"({len(self._running)} running, bound {self.size})")
                self._cond.wait(min(left, _POLL_S))
        finally:
            self._waiting -= 1
        if self._closing is not None:
            raise PoolClosedError(self._closing)

    def run(self, cmd: Sequence[str], *, stdin: str = "", timeout_s: float, wait_s: float) -> ChildResult:
        """Run ``cmd`` in a child with ``stdin`` as its input, once a place is free (at most ``wait_s``).

        :class:`PoolBusyError` or :class:`PoolClosedError` when it cannot start; OSError when the child
        cannot be made; ``subprocess.TimeoutExpired`` (the child killed) past ``timeout_s``."""
        with self._cond:
            self._place(wait_s)
            proc = subprocess.Popen(list(cmd), stdin=subprocess.PIPE, stdout=subprocess.PIPE,
                                    stderr=subprocess.PIPE, text=True, env=child_env())
            self._running.add(proc)
            self.started += 1
            self.peak = max(self.peak, len(self._running))
        try:
            try:
                out, err = proc.communicate(stdin, timeout=timeout_s)
            except subprocess.TimeoutExpired:
                proc.kill()
                proc.communicate()
                raise
        finally:
            with self._cond:
                self._running.discard(proc)
                self._cond.notify_all()
        stopped = self._closing if proc.returncode != 0 else None
        return ChildResult(proc.returncode, out, err, stopped)

    def shutdown(self, reason: str) -> None:
        """Refuse new work and end the running children (``reason`` is what their callers are told).

        Takes no lock (it may run in a signal handler, between two bytecodes of a thread holding one):
        waiters see the flag within ``_POLL_S``, and each caller of a child ended here gets its answer
        when the child exits."""
        self._closing = reason
        for proc in tuple(self._running):
            with contextlib.suppress(OSError):
                proc.terminate()
