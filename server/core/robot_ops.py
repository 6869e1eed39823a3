"""The commands that act on the robot itself rather than on the plan: reset, reboot, reconnect, arena.

Each runs on the gait thread, between ticks, and answers its caller's Future (``Controller.wait_done``)
with the mode it left, or with a :class:`Rejected` that says why it failed. They are the loop's
non-real-time work: each is one backend call, or a few, outside the tick's read -> update -> write.
"""

from __future__ import annotations

from collections.abc import Callable
from concurrent.futures import Future
from typing import Protocol

from hardware.arenas import Arena
from hardware.errors import HardwareError
from hardware.interface import Robot
from server.core.commands import RebootMotor, Reconnect, Reset, SetArena
from server.core.errors import Rejected
from server.core.issues import IssueBoard
from server.core.modes import Safety
from server.core.state import Issue
from server.core.tracking import TrackingMonitor


class RobotOwner(Protocol):
    """What these commands use of the loop that owns the robot (:class:`server.core.loop.GaitLoop`)."""

    estop_latched: bool
    estop_confirmed: bool | None

    @property
    def robot(self) -> Robot: ...
    @property
    def backend(self) -> str: ...
    @property
    def issues(self) -> IssueBoard: ...
    @property
    def tracking(self) -> TrackingMonitor: ...
    @property
    def mode(self) -> str: ...
    @property
    def safety(self) -> Safety: ...
    def clock(self) -> float: ...
    def hold_measured(self) -> None: ...


def answer(loop: RobotOwner, cmd: Reset | RebootMotor | Reconnect | SetArena) -> None:
    """Run ``cmd`` on ``loop``'s robot and resolve ``cmd.done``."""
    if isinstance(cmd, Reset):
        _reply(cmd.done, lambda: reset(loop))
    elif isinstance(cmd, RebootMotor):
        _reply(cmd.done, lambda: reboot(loop, cmd.motor_id))
    elif isinstance(cmd, Reconnect):
        _reply(cmd.done, lambda: reconnect(loop))
    else:
        _reply(cmd.done, lambda: set_arena(loop, cmd.arena))


def _reply(done: Future[str], fn: Callable[[], str]) -> None:
    try:
        done.set_result(fn())
    except HardwareError as exc:
        done.set_exception(Rejected("conflict", f"failed: {exc}"))
    except Rejected as exc:
        done.set_exception(exc)
    except ValueError as exc:  # e.g. a motor ID outside the plan
        done.set_exception(Rejected("invalid", str(exc)))
    except Exception as exc:
        # A bug: answer the waiting caller now (not after its timeout), then let tick() fault.
        done.set_exception(exc)
        raise


def reset(loop: RobotOwner) -> str:
    """Leave e-stop or fault: hold the measured pose, torque on, faults and the latch cleared."""
    loop.hold_measured()
    loop.robot.enable()
    loop.issues.clear_faults()
    loop.estop_latched = False
    loop.estop_confirmed = None
    loop.tracking.clear()
    return loop.mode


def set_arena(loop: RobotOwner, arena: Arena) -> str:
    """Rebuild the twin's world with ``arena``."""
    rebuild = getattr(loop.robot, "set_arena", None)
    if rebuild is None:
        raise Rejected("conflict", f"arena: the {loop.backend} backend has no arena")
    rebuild(arena)
    # The body starts again straight at the start pose: hold that, not the pose it had.
    loop.hold_measured()
    loop.tracking.clear()
    return loop.mode


def reboot(loop: RobotOwner, motor_id: int) -> str:
    loop.robot.reboot(motor_id)
    # The motor came back with torque off: nothing may run until a reset torques it on again.
    loop.issues.fault(Issue("motor_rebooted", f"motor {motor_id} was rebooted: its torque is off until reset",
                            motor_id))
    return loop.mode


def reconnect(loop: RobotOwner) -> str:
    loop.robot.reconnect()
    loop.issues.warn("reconnect", "port reopened; reset to resume", now=loop.clock())
    if loop.safety == "ok":
        loop.hold_measured()
    return loop.mode
