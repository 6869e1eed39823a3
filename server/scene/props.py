"""Setting viser props and poses without paying for the ones that did not change, or for checks that
our own values never need."""

from __future__ import annotations

import time
from collections.abc import Callable, Sequence
from typing import Any

import numpy as np
import viser

from server import compat_viser

# viser's pose setters cast the value, then compare it with ``np.allclose`` (about 40-90 us a call on
# a two-core machine), then queue one message. A frame moves up to 13 nodes, so the checks were most
# of the scene's draw time, on a thread that shares the GIL with the gait loop. Our poses are already
# float64 from our own kinematics, so the fast path writes the node's state and queues the same
# message the setter would, through the same owner-stamping queue. It is taken only where this viser
# has what it needs (``server.compat_viser``); otherwise the public setter is used (tests/test_scene.py
# checks both reach a client).
_POSE_MESSAGES = compat_viser.POSE_MESSAGES

FAST_POSES = all(cls is not None for cls, _ in _POSE_MESSAGES.values()) and compat_viser.SCENE_QUEUE
"""Whether :func:`set_pose` queues pose messages itself (False: through viser's public setters)."""


def assign(handle: Any, name: str, value: Any) -> None:
    """Set ``handle.name`` to ``value`` only when it differs from what the server holds.

    viser casts every assigned value against the prop's type hints before it notices that nothing
    changed, which costs tens of microseconds a prop; the panel re-asserts every widget ten times a
    second, on a thread that shares the GIL with the gait loop. What the server holds includes what
    any client last set, so a widget a viewer moved is still put back.
    """
    if getattr(handle, name) != value:
        setattr(handle, name, value)


_NOTHING = object()


class Shown:
    """What a panel's sync last put in each of its widgets, so that sync never overwrites a client's value.

    viser stores the value a client sends in the widget, then runs the widget's callback on its event
    loop. A sync on another thread in between would write the State's value over it before the callback
    read it: the move lost, the widget snapping back. So sync writes a widget only while it still holds
    what sync last put there. A callback settles its widget with :meth:`take` (the client's value is now
    accounted for) or :meth:`forget` (sync may put its own back); a client's value that nothing settles
    within ``pending_s`` (a callback that never ran) is taken back all the same. Single dict reads and
    writes from viser's loop and the sync thread, which the GIL keeps whole.
    """

    def __init__(self, *, pending_s: float = 2.0, clock: Callable[[], float] = time.monotonic) -> None:
        self.pending_s = pending_s
        self._clock = clock
        self._last: dict[str, Any] = {}
        self._pending_since: dict[str, float] = {}

    def show(self, key: str, handle: Any, value: Any) -> bool:
        """Sync's write: put ``value`` in ``handle`` unless a client's value waits for its callback.
        Returns whether the widget now shows ``value``."""
        current = handle.value
        last = self._last.get(key, _NOTHING)
        if last is not _NOTHING and current != last:
            since = self._pending_since.setdefault(key, self._clock())
            if self._clock() - since < self.pending_s:
                return False
        self._pending_since.pop(key, None)
        if current != value:
            handle.value = value
        self._last[key] = handle.value  # as viser holds it (its setter may cast)
        return True

    def put(self, key: str, handle: Any, value: Any) -> None:
        """A write that is not sync's (a refused move put back): shown at once, and known as shown."""
        self._pending_since.pop(key, None)
        handle.value = value
        self._last[key] = handle.value

    def take(self, key: str, value: Any) -> None:
        """A callback read the client's ``value``: sync may write the widget again (after its own hold)."""
        self._pending_since.pop(key, None)
        self._last[key] = value

    def forget(self, key: str) -> None:
        """Whatever the widget holds, the next sync puts its own value there."""
        self._pending_since.pop(key, None)
        self._last.pop(key, None)


def set_pose(node: viser.SceneNodeHandle, *, wxyz: Sequence[float] | np.ndarray | None = None,
             position: Sequence[float] | np.ndarray | None = None) -> None:
    """Move ``node`` to orientation ``wxyz`` (a unit quaternion) and/or ``position`` (m), sending only
    what changed. Same effect for every client as assigning ``node.wxyz`` / ``node.position``."""
    for field, value in (("wxyz", wxyz), ("position", position)):
        if value is not None:
            _set(node, field, value)


def _set(node: viser.SceneNodeHandle, field: str, value: Sequence[float] | np.ndarray) -> None:
    message, length = _POSE_MESSAGES[field]
    impl = compat_viser.node_state(node)
    current = getattr(impl, field, None)
    if message is None or not FAST_POSES or not isinstance(current, np.ndarray) or current.shape != (length,):
        setattr(node, field, value)
        return
    assert impl is not None  # its pose array was found above
    if len(value) != length:
        raise ValueError(f"{field} of {impl.name}: expected {length} numbers, got {len(value)}")
    if impl.removed:
        raise RuntimeError(f"cannot move the removed scene node {impl.name}")
    cast = tuple(float(v) for v in value)
    if tuple(current.tolist()) == cast:
        return
    current[:] = cast
    compat_viser.queue_scene_message(impl, message(impl.name, cast))
