"""Errors the controller raises synchronously from ``submit`` and the lease API."""

from __future__ import annotations


class CommandRejected(Exception):  # noqa: N818 (the team contract name)
    """A command refused before it was queued; nothing changed.

    ``status_code`` is the HTTP status the API answers with: 409 for a conflict with the
    current mode or the lease, 422 for a value the current robot state cannot accept
    (motor-speed feasibility, a beta list of the wrong length).
    """

    def __init__(self, status_code: int, message: str, *, holder: str | None = None) -> None:
        super().__init__(message)
        self.status_code = status_code
        self.message = message
        self.holder = holder
