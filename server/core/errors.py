"""Rejections: a command refused before it changed anything, with the field, the bound and the value."""

from __future__ import annotations

from typing import Literal

RejectKind = Literal["invalid", "conflict", "not_found", "timeout"]
"""Why a command was refused: a bad value, the current mode or lease, an unknown motor, or no answer."""


class Rejected(Exception):  # noqa: N818 (a rejection is an answer, not a crash)
    """A command refused by the core; nothing changed.

    The message is plain words for any user interface: it names the field, the bound and the value,
    or the mode and what to do about it. It never carries a URL or a status code: each front end maps
    ``kind`` to its own (the API: 422, 409, 404, 504).
    """

    def __init__(
        self, kind: RejectKind, message: str, *, field: str | None = None, holder: str | None = None
    ) -> None:
        super().__init__(message)
        self.kind: RejectKind = kind
        self.message = message
        self.field = field
        """The offending input field in API units (``A_deg``, ``beta_deg[4]``), if one is to blame."""
        self.holder = holder
        """The current lease holder, on lease conflicts."""

    def __repr__(self) -> str:
        return f"Rejected({self.kind!r}, {self.message!r}, field={self.field!r})"
