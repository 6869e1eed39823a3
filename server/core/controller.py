"""The controller: the one door to the robot. ``submit``, ``subscribe``, ``snapshot`` and the lease.

Every front end (REST, the WebSocket, the viser panel, scripts, the trial runner) goes through
:meth:`Controller.submit`, which validates the command once (``server.core.validate``) and queues it; the
gait thread (``server.core.loop``) applies it at the next tick boundary. ``submit`` and the lease calls run
on any thread and never wait for the gait thread; the gait thread owns the robot.
"""

from __future__ import annotations

import itertools
import logging
import queue
import threading
import time
from collections.abc import Callable
from concurrent.futures import Future
from concurrent.futures import TimeoutError as FutureTimeout
from dataclasses import dataclass
from typing import Literal

import kinematics as kin
from hardware.interface import Robot
from server.core import motion
from server.core.bounds import default_gait
from server.core.commands import LEASED, Command, EStop, PatchGait, Queued, Reply, SetGait, Stop, command_kind
from server.core.config import ControllerConfig
from server.core.errors import Rejected
from server.core.loop import GaitLoop
from server.core.modes import MOVING
from server.core.safety import LeaseBook, LeaseGrant
from server.core.state import MotorIds, State
from server.core.validate import Context, patched, validate

log = logging.getLogger(__name__)


@dataclass(frozen=True)
class CommandEvent:
    """One ``submit``, accepted or refused, as told to the command observers (trial recording)."""

    seq: int | None
    """The sequence number ``submit`` returned; None for a refused command."""
    kind: str
    """Command type, e.g. SetGait, EStop."""
    source: str
    """Who sent it (``api:<client>``, ``viser:<client>``, ``script``, ...)."""
    outcome: Literal["accepted", "rejected"]
    message: str | None
    """Why it was refused (the ``Rejected`` message), else None."""
    field: str | None
    """The refused field, if one was to blame."""
    t: float
    """Controller clock at submit, s."""
    command: Command | None = None
    """The command (validated when accepted); immutable apart from a reply's future."""


class Controller:
    """The gait loop behind a thread-safe facade. See the module docstring for the threading rules."""

    def __init__(
        self,
        robot: Robot,
        *,
        geometry: kin.RobotGeometry,
        config: ControllerConfig | None = None,
        backend: str = "emulator",
        motor_ids: MotorIds | None = None,
        clock: Callable[[], float] = time.monotonic,
        time_scale: float = 1.0,
    ) -> None:
        if not (time_scale > 0):  # also refuses nan
            raise ValueError(f"time_scale must be > 0 (math.inf: lockstep), got {time_scale!r}")
        self.robot = robot
        self.geometry = geometry
        """``kinematics.RobotGeometry`` of the robot driven (read-only)."""
        self.config = config or ControllerConfig()
        self.backend = backend
        self.n_joints: int = int(geometry.n_joints)
        self.motor_ids = motor_ids
        self.clock = clock
        self._inbox: queue.SimpleQueue[Queued] = queue.SimpleQueue()
        self._leases = LeaseBook(clock=clock, stale_s=self.config.lease_stale_s)
        # Serialises validation: a patch is checked against the target left by the previous accepted
        # command, so two concurrent patches cannot both pass on stale data.
        self._submit_lock = threading.Lock()
        # next() on an itertools.count is atomic under the GIL, so no two commands share an id.
        self._seq = itertools.count(1)
        # Guards the subscriber list (subscribe/unsubscribe from any thread; the gait thread copies it).
        self._subs_lock = threading.Lock()
        self._subscribers: list[Callable[[State], None]] = []
        self._observers: list[Callable[[CommandEvent], None]] = []
        self._observer_failed: set[int] = set()  # ids of observers whose exception was logged
        target = default_gait()
        self._accepted_target = target  # submit-side view of the target, guarded by _submit_lock
        self.loop = GaitLoop(
            robot,
            ctx=motion.PlanContext(config=self.config, geometry=geometry),
            backend=backend,
            motor_ids=motor_ids,
            clock=clock,
            leases=self._leases,
            inbox=self._inbox,
            publish=self._publish,
            next_seq=self._next_seq,
            on_gait_dropped=self._gait_dropped,
            initial_target=target,
            time_scale=time_scale,
        )
        """The gait loop (owned by the gait thread once started; tests may tick it by hand instead)."""
        self._thread: threading.Thread | None = None
        self._stop_event = threading.Event()
        self._started = threading.Event()

    # ------------------------------------------------------------------ lifecycle

    def start(self, *, timeout_s: float = 10.0) -> None:
        """Start the gait thread (it connects the robot first) and wait for its first tick."""
        if self._thread is not None:
            raise RuntimeError("controller already started")
        self._thread = threading.Thread(
            target=self.loop.run, args=(self._stop_event, self._started), name="gait", daemon=True
        )
        self._thread.start()
        if not self._started.wait(timeout_s):
            raise RuntimeError(f"gait thread did not tick within {timeout_s} s")

    def stop(self, *, timeout_s: float | None = None) -> None:
        """Shut down: a controlled stop, then cable torque off and the port closed (``robot.close``)."""
        thread = self._thread
        if thread is None:
            return
        if thread.is_alive() and self.loop.motion in MOVING:
            self._inbox.put(Queued(self._next_seq(), Stop(), "shutdown", self.clock()))
            deadline = time.monotonic() + (timeout_s or self.config.ramp_s + 2.0)
            while self.loop.motion in MOVING and time.monotonic() < deadline and thread.is_alive():
                time.sleep(0.01)
        self._stop_event.set()
        thread.join(timeout=10.0)
        self._thread = None

    # ------------------------------------------------------------------ commands

    def submit(self, command: Command, *, source: str, lease_id: str | None = None) -> int:
        """Validate ``command`` (bounds, types, feasibility, mode, lease), then queue it for the next tick.

        Raises :class:`Rejected` and changes nothing then. Never blocks on the gait thread. Returns the
        command's sequence number (see ``State.last_command``). Stop and EStop are never refused.
        """
        if isinstance(command, EStop | Stop):
            # Nothing to validate: never wait for the submit lock, which a concurrent gait command holds
            # through its feasibility check.
            seq = self._next_seq()
            now = self.clock()
            self._inbox.put(Queued(seq, command, source, now))
            if isinstance(command, EStop):
                self.loop.wake.set()  # cut torque now, not at the next deadline
            self._observe(seq, command, source, now)
            return seq
        try:
            seq = self._submit_checked(command, source=source, lease_id=lease_id)
        except Rejected as exc:
            self._observe(None, command, source, self.clock(), exc)
            raise
        return seq

    def _submit_checked(self, command: Command, *, source: str, lease_id: str | None) -> int:
        if isinstance(command, LEASED):
            self._leases.check(lease_id, action=command_kind(command))
        with self._submit_lock:
            loop = self.loop
            ctx = Context(
                motion=loop.motion,
                safety=loop.safety,
                target=self._accepted_target,
                geometry=self.geometry,
                speed_margin=self.config.speed_margin,
                motor_ids=self.motor_ids.all if self.motor_ids else frozenset(),
                backend=self.backend,
            )
            command = validate(command, ctx)
            if isinstance(command, SetGait):
                self._accepted_target = command.gait
            elif isinstance(command, PatchGait):
                self._accepted_target = patched(self._accepted_target, command.changes)
            seq = self._next_seq()
            now = self.clock()
            leased = lease_id if isinstance(command, LEASED) else None
            self._inbox.put(Queued(seq, command, source, now, lease_id=leased))
        self._observe(seq, command, source, now)
        return seq

    def wait_done(self, command: Reply, *, timeout_s: float | None = None) -> str:
        """Block (never on an event loop) until the gait thread ran ``command``; returns the new mode.

        Raises the command's :class:`Rejected`, or ``Rejected("timeout")`` after ``timeout_s`` (default
        ``command_timeout_s``), in which case the command is withdrawn and will not run later.
        """
        future: Future[str] = command.done
        t = timeout_s or self.config.command_timeout_s
        try:
            return future.result(timeout=t)
        except FutureTimeout:
            if future.cancel():
                raise Rejected(
                    "timeout",
                    f"the gait thread did not start {command_kind(command)} within {t:g} s; it was withdrawn",
                ) from None
            return future.result()  # already running: its answer is moments away

    def snapshot(self) -> State:
        """The latest published State (immutable, SI)."""
        return self.loop.state

    def subscribe(self, callback: Callable[[State], None]) -> Callable[[], None]:
        """Call ``callback(state)`` on the gait thread after every tick; returns the unsubscribe.

        The callback must not block (hand work to another thread); an exception in it is logged once and
        shown as a warning, and the loop carries on.
        """
        with self._subs_lock:
            self._subscribers.append(callback)

        def unsubscribe() -> None:
            with self._subs_lock:
                if callback in self._subscribers:
                    self._subscribers.remove(callback)

        return unsubscribe

    def observe_commands(self, callback: Callable[[CommandEvent], None]) -> Callable[[], None]:
        """Call ``callback(event)`` after every ``submit``, accepted or refused, on the submitting thread;
        returns the unsubscribe. The callback must not block; an exception in it is logged once."""
        with self._subs_lock:
            self._observers.append(callback)

        def unsubscribe() -> None:
            with self._subs_lock:
                if callback in self._observers:
                    self._observers.remove(callback)

        return unsubscribe

    def check_lease(self, lease_id: str | None, *, action: str) -> str:
        """Raise ``Rejected("conflict")`` unless ``lease_id`` is the current lease; returns the holder."""
        return self._leases.check(lease_id, action=action)

    # ------------------------------------------------------------------ the lease

    def acquire_lease(self, name: str, *, owner: str | None = None, takeover: bool = False) -> LeaseGrant:
        """Take the control lease; the same ``owner`` gets its grant back; else conflict naming the holder.

        ``takeover`` takes it from a holder silent for longer than ``lease_stale_s`` (logged and shown; a
        moving robot makes a controlled stop, since its operator changed).
        """
        if not isinstance(name, str) or not name.strip() or len(name) > 64:
            raise Rejected("invalid", f"name must be 1 to 64 characters, got {name!r}", field="name")
        return self._leases.acquire(name, owner=owner, takeover=takeover)

    def lease_for(self, owner: str | None) -> LeaseGrant | None:
        """The current grant if it belongs to ``owner``."""
        return self._leases.lease_for(owner)

    def heartbeat(self, lease_id: str | None) -> None:
        """Keep the lease (and the deadman) alive."""
        self._leases.heartbeat(lease_id)

    def release_lease(self, lease_id: str | None) -> str:
        """Give the lease back; returns the former holder's name."""
        return self._leases.release(lease_id)

    def lease_holder(self) -> str | None:
        h = self._leases.holder()
        return None if h is None else h[0]

    # ------------------------------------------------------------------ internals

    def _next_seq(self) -> int:
        return next(self._seq)

    def _gait_dropped(self, target: kin.GaitParams) -> None:
        with self._submit_lock:
            self._accepted_target = target

    def _observe(self, seq: int | None, command: Command, source: str, now: float,
                 refused: Rejected | None = None) -> None:
        if refused is None:
            event = CommandEvent(seq, command_kind(command), source, "accepted", None, None, now, command)
        else:
            event = CommandEvent(None, command_kind(command), source, "rejected", refused.message,
                                 refused.field, now, command)
        with self._subs_lock:
            observers = list(self._observers)
        for cb in observers:
            try:
                cb(event)
            except Exception:  # a broken observer must not refuse or lose a command
                with self._subs_lock:
                    first = id(cb) not in self._observer_failed
                    self._observer_failed.add(id(cb))
                if first:
                    log.exception("command observer %r raised", cb)  # the traceback once

    def _publish(self, state: State) -> None:
        with self._subs_lock:
            subs = list(self._subscribers)
        for cb in subs:
            try:
                cb(state)
            except Exception as exc:  # a broken watcher must not stop the robot's loop
                msg = f"state subscriber {cb!r} raised {exc!r}"
                if self.loop.issues.warn("subscriber_error", msg, now=self.clock(), quiet=True):
                    log.exception("%s", msg)  # the traceback once, not on every tick
