"""The control lease and the deadman, on an injected clock (so they are tested without sleeping).

One holder commands, everyone else observes. The holder proves it is alive with heartbeats; the
gait thread asks :meth:`LeaseBook.expire` every tick and makes a controlled stop when the holder has
gone quiet for longer than the deadman time. An ``owner`` key ties several front ends of one operator
together (the console page and the 3D panel embedded in it): the same owner asking again gets the same
lease instead of a conflict.
"""

from __future__ import annotations

import logging
import queue
import secrets
import threading
from collections.abc import Callable
from dataclasses import dataclass

from server.core.errors import Rejected

log = logging.getLogger(__name__)


@dataclass(frozen=True)
class LeaseGrant:
    """What ``acquire`` hands back: the secret id (sent with every motion command) and the holder's name."""

    lease_id: str
    holder: str


@dataclass
class _Held:
    lease_id: str
    holder: str
    owner: str | None
    last_heartbeat: float


class LeaseBook:
    """Thread-safe lease record shared by the front ends (any thread) and the gait thread (deadman)."""

    def __init__(self, *, clock: Callable[[], float], stale_s: float = 2.0) -> None:
        # Guards _held: front-end threads acquire and heartbeat while the gait thread checks the deadman.
        self._held_lock = threading.Lock()
        self._held: _Held | None = None
        self._clock = clock
        self.stale_s = stale_s
        """How long a holder must have been silent before another operator may take the lease over, s."""
        self.takeovers: queue.SimpleQueue[str] = queue.SimpleQueue()
        """One message per takeover, for the gait thread to show as a warning (it owns the warnings)."""

    def acquire(self, name: str, *, owner: str | None = None, takeover: bool = False) -> LeaseGrant:
        """Take the lease; the same non-None ``owner`` gets its current grant back (and a heartbeat).

        Held by someone else: a conflict naming them, unless ``takeover`` and they have been silent for
        longer than ``stale_s`` (a vanished holder, e.g. with the deadman off): then the lease changes
        hands and the takeover is logged. The gait thread sees the holder change and makes a controlled stop.
        """
        with self._held_lock:
            held = self._held
            now = self._clock()
            if held is not None:
                if owner is not None and held.owner == owner:
                    held.last_heartbeat = now
                    return LeaseGrant(held.lease_id, held.holder)
                silent = now - held.last_heartbeat
                if not takeover:
                    raise Rejected("conflict", f"the control lease is held by {held.holder!r}",
                                   holder=held.holder)
                if silent <= self.stale_s:
                    raise Rejected("conflict", f"the control lease is held by {held.holder!r}, heard from "
                                   f"{silent:.1f} s ago; a takeover needs {self.stale_s:g} s of silence",
                                   holder=held.holder)
                msg = f"{name!r} took over the control lease from {held.holder!r} (silent {silent:.1f} s)"
                log.warning("%s", msg)
                self.takeovers.put(msg)
            held = _Held(secrets.token_urlsafe(16), name, owner, now)
            self._held = held
            return LeaseGrant(held.lease_id, held.holder)

    def current_id(self) -> str | None:
        """The current lease id (for the gait thread's check that motion still has its operator)."""
        held = self._held
        return None if held is None else held.lease_id

    def lease_for(self, owner: str | None) -> LeaseGrant | None:
        """The current grant if it belongs to ``owner`` (never for ``None``), else None."""
        with self._held_lock:
            held = self._held
            if owner is None or held is None or held.owner != owner:
                return None
            return LeaseGrant(held.lease_id, held.holder)

    def _require(self, lease_id: str | None, *, action: str) -> _Held:
        held = self._held
        if held is None:
            raise Rejected(
                "conflict", f"{action} needs the control lease; nobody holds it (take control first)"
            )
        if not lease_id:
            raise Rejected(
                "conflict",
                f"{action} needs the control lease; it is held by {held.holder!r}",
                holder=held.holder,
            )
        if not isinstance(lease_id, str) or not secrets.compare_digest(
            lease_id.encode(), held.lease_id.encode()
        ):
            raise Rejected(
                "conflict",
                f"{action}: that lease is not current; the lease is held by {held.holder!r}",
                holder=held.holder,
            )
        return held

    def check(self, lease_id: str | None, *, action: str) -> str:
        """Raise ``Rejected("conflict")`` unless ``lease_id`` is current; return the holder."""
        with self._held_lock:
            return self._require(lease_id, action=action).holder

    def heartbeat(self, lease_id: str | None) -> None:
        with self._held_lock:
            self._require(lease_id, action="heartbeat").last_heartbeat = self._clock()

    def release(self, lease_id: str | None) -> str:
        """Give the lease back; returns the former holder's name."""
        with self._held_lock:
            held = self._require(lease_id, action="release")
            self._held = None
            return held.holder

    def expire(self, timeout_s: float) -> str | None:
        """Drop the lease if its heartbeat is older than ``timeout_s``; return the lapsed holder."""
        with self._held_lock:
            held = self._held
            if held is None or self._clock() - held.last_heartbeat <= timeout_s:
                return None
            self._held = None
            return held.holder

    def holder(self) -> tuple[str, float] | None:
        """(holder name, seconds since the last heartbeat), or None."""
        held = self._held
        if held is None:
            return None
        return held.holder, self._clock() - held.last_heartbeat
