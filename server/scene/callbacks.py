"""How the 3D panel's callbacks run: off viser's event loop, in the order they arrived, and a failure
reported by the callback's name.

A command is a REST round trip to the backend (``server.scene.backend``), feasibility check included:
run on viser's event loop it would hold every viewer's frames and every other client's clicks for as
long as the backend takes. So a :class:`Lane` runs them on one worker thread of its own, in arrival
order (the updates of one drag reach the core in the order they were sent), and the E-STOP has a lane
of its own, so it never waits behind another command. Callbacks that only change this process's scene
(layers, follow, an editor's touch mark) stay on the loop, through :func:`local`.

Either way, an exception of our own callback is logged with its traceback as that callback's failure.
It never reaches :class:`~server.scene.access.ProxyGate`, whose narrow ``except`` is for what viser
raises while it casts a client's value: a malformed message.
"""

from __future__ import annotations

import logging
import threading
from collections.abc import Callable, Coroutine
from concurrent.futures import Future, ThreadPoolExecutor
from typing import Any

import viser

from server.core.ratelog import RateLimitedLog

log = logging.getLogger(__name__)
_full = RateLimitedLog(log)

AsyncCallback = Callable[[viser.GuiEvent], Coroutine[Any, Any, None]]
Handler = Callable[[viser.GuiEvent], object]

MAX_PENDING = 64
"""Callbacks a lane holds waiting, at most; one more is dropped with a (rate-limited) log line. A drag
sends an update a frame at most, and a round trip takes milliseconds: 64 waiting is a backend that stopped
answering, and queueing more would only replay stale values later."""


def run_guarded(handler: Handler, event: viser.GuiEvent, *, what: str) -> None:
    """Run ``handler(event)``; an exception is logged, with its traceback, as ``what`` failing."""
    try:
        handler(event)
    except Exception:
        log.exception("3D panel: %s failed (viser client %s)", what, event.client_id)


def local(handler: Handler, *, what: str) -> AsyncCallback:
    """A callback for work that stays in this process (no backend call): run on viser's loop, guarded."""

    async def cb(event: viser.GuiEvent) -> None:
        run_guarded(handler, event, what=what)

    return cb


class Lane:
    """One worker thread that runs the callbacks handed to it, one at a time, in arrival order."""

    def __init__(self, name: str, *, max_pending: int = MAX_PENDING) -> None:
        self.name = name
        self.max_pending = max_pending
        self._pool = ThreadPoolExecutor(max_workers=1, thread_name_prefix=name)
        # Guards _pending: incremented on viser's loop, decremented on the lane's thread.
        self._lock = threading.Lock()
        self._pending = 0
        self.dropped = 0
        """Callbacks dropped because the lane was full (or closed)."""

    def __repr__(self) -> str:
        return f"Lane({self.name!r}, pending={self._pending}, dropped={self.dropped})"

    def callback(self, handler: Handler, *, what: str) -> AsyncCallback:
        """A viser callback that hands ``handler`` to this lane and returns at once."""

        async def cb(event: viser.GuiEvent) -> None:
            self.submit(handler, event, what=what)

        return cb

    def submit(self, handler: Handler, event: viser.GuiEvent, *, what: str) -> Future[None] | None:
        """Queue ``handler(event)``; its future, or None when it was dropped (logged)."""
        with self._lock:
            full = self._pending >= self.max_pending
            if not full:
                self._pending += 1
        if full:
            self.dropped += 1
            _full.warn(self.name, "3D panel: %s from viser client %s dropped: %d callbacks already wait "
                       "on the %s lane (the console is not answering)", what, event.client_id,
                       self.max_pending, self.name)
            return None
        try:
            return self._pool.submit(self._run, handler, event, what)
        except RuntimeError:  # shut down: the scene is stopping
            with self._lock:
                self._pending -= 1
            self.dropped += 1
            log.info("3D panel: %s from viser client %s dropped: the scene is stopping", what,
                     event.client_id)
            return None

    def _run(self, handler: Handler, event: viser.GuiEvent, what: str) -> None:
        try:
            run_guarded(handler, event, what=what)
        finally:
            with self._lock:
                self._pending -= 1

    def close(self) -> None:
        """Run nothing more; what is waiting is dropped (the scene is stopping)."""
        self._pool.shutdown(wait=False, cancel_futures=True)
