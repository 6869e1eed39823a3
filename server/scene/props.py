"""Setting viser props and poses without paying for the ones that did not change, or for checks that
our own values never need."""

from __future__ import annotations

from collections.abc import Sequence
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
