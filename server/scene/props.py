"""Setting viser props without paying for the ones that did not change."""

from __future__ import annotations

from typing import Any


def assign(handle: Any, name: str, value: Any) -> None:
    """Set ``handle.name`` to ``value`` only when it differs from what the server holds.

    viser casts every assigned value against the prop's type hints before it notices that nothing
    changed, which costs tens of microseconds a prop; the panel re-asserts every widget ten times a
    second, on a thread that shares the GIL with the gait loop. What the server holds includes what
    any client last set, so a widget a viewer moved is still put back.
    """
    if getattr(handle, name) != value:
        setattr(handle, name, value)
