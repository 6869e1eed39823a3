"""When the twin's physics has blown up, and how to say where (see docs/twin.md, *Divergence*).

A blown-up step (a stiff contact, an absurd input) grows speeds by orders of magnitude a step, then turns
the state to inf and nan. :func:`blown_up` is the cheap check a read makes after every step; :func:`why`
names what is wrong, and where, for the fault. MuJoCo's own instability warnings (bad qpos, qvel, qacc,
ctrl) count too; its automatic reset is off in the model, so they are never papered over.
"""

from __future__ import annotations

import logging
from typing import Any

import numpy as np

from hardware.errors import HardwareError

log = logging.getLogger("hardware.sim.robot")

MAX_SPEED = 1000.0
"""Largest speed of any degree of freedom that is still physics, m/s or rad/s. The fastest the twin moves
in its physics tests is 13 rad/s (a bend struck by a post) and 0.9 m/s; a step that blows up grows speeds by
orders of magnitude a step, so it crosses this before MuJoCo's own 1e10 alarm and before any inf or nan."""

_MUJOCO_CHECKS = ("QPOS", "QVEL", "QACC", "CTRL")


class SimDivergedError(HardwareError):
    """The physics blew up (a non-finite or absurd state, or a MuJoCo instability warning); the message
    starts "physics diverged:" and names where. Every read raises it until reconnect() or set_arena()."""

    code = "sim_diverged"


def route_mujoco_warnings(mj: Any) -> None:
    """MuJoCo's default warning handler prints and appends to MUJOCO_LOG.TXT in the working directory: log
    them instead (each kind once per world; the robot turns the same condition into its fault). The handler
    is MuJoCo's, process-wide: one already installed by someone else is left alone."""
    if mj.get_mju_user_warning() is None:
        mj.set_mju_user_warning(lambda message: log.warning("MuJoCo: %s", message))


def dof_names(mj: Any, model: Any) -> tuple[str, ...]:
    """The joint each degree of freedom belongs to, by DOF index (a free joint has six)."""
    joint = mj.mjtObj.mjOBJ_JOINT
    return tuple(str(mj.mj_id2name(model, joint, int(model.dof_jntid[k]))) for k in range(model.nv))


def blown_up(data: Any) -> bool:
    """The per-step check, one dot product: a non-finite or absurd speed anywhere (nan fails <=)."""
    qvel = data.qvel
    return not float(np.dot(qvel, qvel)) <= MAX_SPEED * MAX_SPEED


def why(mj: Any, model: Any, data: Any, names: tuple[str, ...]) -> str | None:
    """What is wrong with the state, naming the joint, or None while it is physics."""

    def dof(k: int) -> str:
        return f"joint {names[k]!r}" if 0 <= k < len(names) else f"DOF {k}"

    qvel = data.qvel
    bad = np.flatnonzero(~np.isfinite(qvel))
    if bad.size:
        return f"a non-finite velocity at {dof(int(bad[0]))}"
    speed = np.abs(qvel)
    fast = int(np.argmax(speed)) if speed.size else 0
    if speed.size and speed[fast] > MAX_SPEED:
        return (f"a speed of {speed[fast]:.3g} at {dof(fast)}, over the {MAX_SPEED:g} m/s or rad/s that no "
                f"part of the robot reaches")
    if not np.all(np.isfinite(data.qpos)):
        return "a non-finite position"
    for kind in _MUJOCO_CHECKS:
        w = data.warning[int(getattr(mj.mjtWarning, f"mjWARN_BAD{kind}"))]
        if w.number > 0:
            info = int(w.lastinfo)
            where = (f"actuator {mj.mj_id2name(model, mj.mjtObj.mjOBJ_ACTUATOR, info)!r}" if kind == "CTRL"
                     else dof(info))
            return f"MuJoCo found a nan, inf or huge {kind.lower()} at {where} (unstable)"
    return None
