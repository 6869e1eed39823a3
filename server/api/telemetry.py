"""WebSocket telemetry: the gait thread's States fanned out to clients, latest wins.

From the gait thread the only way in is ``loop.call_soon_threadsafe`` (one call per streamed
snapshot, not per client). On the event loop the State is encoded once and offered to every
client's bounded queue; a full queue drops its oldest entry, so a slow reader loses old
snapshots and never slows the loop or the other clients.
"""

from __future__ import annotations

import asyncio
import json
import logging
from collections.abc import Callable
from typing import Any

from server.core.state import State, user_dict

log = logging.getLogger(__name__)


class TelemetryHub:
    """Per-client bounded queues fed at ``ws_rate_hz`` from the controller's subscription."""

    def __init__(self, *, subscribe: Callable[[Callable[[State], None]], Callable[[], None]],
                 loop_rate_hz: float, ws_rate_hz: float, queue_size: int = 2) -> None:
        self._subscribe = subscribe
        self._every = max(1, round(loop_rate_hz / ws_rate_hz))
        self._queue_size = queue_size
        self._clients: set[asyncio.Queue[str]] = set()
        self._loop: asyncio.AbstractEventLoop | None = None
        self._unsubscribe: Callable[[], None] | None = None
        self._last_tick = -(10**9)
        self.dropped = 0
        """Snapshots dropped for slow clients since start."""

    def attach(self, loop: asyncio.AbstractEventLoop) -> None:
        self._loop = loop
        self._unsubscribe = self._subscribe(self._on_state)

    def detach(self) -> None:
        if self._unsubscribe is not None:
            self._unsubscribe()
            self._unsubscribe = None
        self._loop = None

    def add_client(self) -> asyncio.Queue[str]:
        q: asyncio.Queue[str] = asyncio.Queue(maxsize=self._queue_size)
        self._clients.add(q)
        return q

    def remove_client(self, q: asyncio.Queue[str]) -> None:
        self._clients.discard(q)

    @property
    def n_clients(self) -> int:
        return len(self._clients)

    def _on_state(self, state: State) -> None:
        """Gait thread: pick every k-th tick and hop onto the event loop without waiting."""
        if state.tick - self._last_tick < self._every:
            return
        self._last_tick = state.tick
        loop = self._loop
        if loop is None or not self._clients:
            return
        try:
            loop.call_soon_threadsafe(self._broadcast, state)
        except RuntimeError:  # the event loop closed during shutdown
            self._loop = None

    def _broadcast(self, state: State) -> None:
        """Event loop: encode once, offer to each client, dropping its oldest if full."""
        if not self._clients:
            return
        text = encode_state(state)
        for q in self._clients:
            if q.full():
                q.get_nowait()
                self.dropped += 1
            q.put_nowait(text)


def encode_state(state: State) -> str:
    """The state JSON of ``GET /api/state`` and the WebSocket: user units, compact, no NaN."""
    return json.dumps(user_dict(state), separators=(",", ":"), allow_nan=False, default=_default)


def _default(o: Any) -> Any:
    raise TypeError(f"State field of type {type(o).__name__} is not JSON serialisable: {o!r}")
