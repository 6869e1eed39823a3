"""The control lease: one holder commands, everyone else observes."""

from __future__ import annotations

import secrets
import threading
import time
from collections.abc import Callable
from dataclasses import dataclass

from server.errors import CommandRejected


@dataclass(frozen=True)
class LeaseGrant:
    """What ``acquire_lease`` hands back: the secret id (for ``X-Lease``) and the holder's name."""

    lease_id: str
    holder: str


@dataclass
class _Held:
    lease_id: str
    holder: str
    last_heartbeat: float


class LeaseBook:
    """Thread-safe lease record shared by the HTTP handlers and the gait thread (deadman)."""

    def __init__(self, *, clock: Callable[[], float] | None = None) -> None:
        # Guards _held: HTTP worker threads acquire/heartbeat while the gait thread checks the deadman.
        self._held_lock = threading.Lock()
        self._held: _Held | None = None
        self._clock = clock or time.monotonic

    def acquire(self, name: str) -> LeaseGrant:
        with self._held_lock:
            if self._held is not None:
                raise CommandRejected(
                    409, f"lease is held by {self._held.holder!r}", holder=self._held.holder
                )
            held = _Held(secrets.token_urlsafe(16), name, self._clock())
            self._held = held
            return LeaseGrant(held.lease_id, held.holder)

    def _require(self, lease_id: str | None, *, action: str) -> _Held:
        held = self._held
        if held is None:
            raise CommandRejected(409, f"{action} needs the control lease; nobody holds it (POST /api/lease)")
        if not lease_id:
            raise CommandRejected(
                409, f"{action} needs the control lease (X-Lease header); it is held by {held.holder!r}",
                holder=held.holder,
            )
        if not secrets.compare_digest(lease_id, held.lease_id):
            raise CommandRejected(
                409, f"{action}: that lease is not current; the lease is held by {held.holder!r}",
                holder=held.holder,
            )
        return held

    def check(self, lease_id: str | None, *, action: str) -> str:
        """Raise 409 unless ``lease_id`` is the current lease; return the holder's name."""
        with self._held_lock:
            return self._require(lease_id, action=action).holder

    def heartbeat(self, lease_id: str | None) -> None:
        with self._held_lock:
            self._require(lease_id, action="heartbeat").last_heartbeat = self._clock()

    def release(self, lease_id: str | None) -> str:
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
