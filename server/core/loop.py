"""The gait loop: one thread owns the robot and runs read -> update -> write every period.

Each :meth:`GaitLoop.tick` checks the deadman, applies the queued commands at the tick boundary
(``server.core.motion``), writes the goals, reads the robot, builds one immutable :class:`State` and
hands it to the subscribers. A tick is handed the time (an injected clock) instead of reading one, so
tests drive it tick by tick without the thread. :meth:`GaitLoop.run` is the thread: absolute deadlines
t0 + kT, missed periods skipped and counted.
"""

from __future__ import annotations

import logging
import math
import queue
import threading
import time
from collections.abc import Callable
from concurrent.futures import Future
from dataclasses import replace

import numpy as np

import kinematics as kin
from hardware.errors import HardwareError
from hardware.interface import Interruptible, MeasuredState, Robot, WatchdogChecked
from hardware.os_thread import name_os_thread
from server.core import motion, robot_ops
from server.core.commands import (
    LEASED,
    EStop,
    Home,
    PatchGait,
    Queued,
    RebootMotor,
    Reconnect,
    Reset,
    Run,
    SetArena,
    SetGait,
    SetMorphology,
    Stop,
    command_kind,
)
from server.core.errors import Rejected
from server.core.issues import IssueBoard, hardware_issue
from server.core.modes import Motion, Safety, check_allowed, display_mode
from server.core.safety import LeaseBook
from server.core.snapshot import StateBuilder, TickView
from server.core.state import CommandRecord, Issue, MotorIds, State
from server.core.timing import LoopStats, gait_thread_scheduling, next_tick, tick_lateness
from server.core.tracking import TrackingMonitor

log = logging.getLogger(__name__)

_MOTION_COMMANDS = (SetGait, PatchGait, SetMorphology, Run, Stop, Home)


class GaitLoop:
    """The robot's owner. Everything here runs on the gait thread (or a test's single thread)."""

    def __init__(
        self,
        robot: Robot,
        *,
        ctx: motion.PlanContext,
        backend: str,
        motor_ids: MotorIds | None,
        clock: Callable[[], float],
        leases: LeaseBook,
        inbox: queue.SimpleQueue[Queued],
        publish: Callable[[State], None],
        next_seq: Callable[[], int],
        on_gait_dropped: Callable[[kin.GaitParams], None],
        initial_target: kin.GaitParams,
        time_scale: float = 1.0,
    ) -> None:
        self.robot = robot
        self.time_scale = time_scale
        """Loop seconds per wall second: 1 with a real robot; K with a twin run K times faster; math.inf
        for lockstep (no waiting: every tick follows the last at once, none is ever skipped)."""
        self.ctx = ctx
        self.config = ctx.config
        self.backend = backend
        self.motor_ids = motor_ids
        self.clock = clock
        self.leases = leases
        self.inbox = inbox
        self._publish = publish
        self._next_seq = next_seq
        self._on_gait_dropped = on_gait_dropped
        n = ctx.n
        self.plan = motion.initial(initial_target, alpha=np.zeros(n), beta=np.zeros(n), ctx=ctx)
        self.estop_latched = False
        self.close_confirmed: bool | None = None
        """Once the gait thread has ended: whether closing the robot read torque off back from every motor."""
        self.close_problem: str | None = None
        """Why torque off was not confirmed at close, when the close itself failed."""
        self.estop_confirmed: bool | None = None
        """None without an e-stop; False while cable torque-off has not reached the bus (it is retried)."""
        self._next_estop_try = 0.0
        self._estop_written_t: float | None = None
        self.wake = threading.Event()
        """Set by an e-stop submit: the gait thread stops waiting for its deadline and cuts torque now."""
        self.estop_from_signal = False
        """Set by a signal handler, which must take no lock (not even an Event's): the gait thread cuts
        cable torque at its next check, within one period."""
        self._moving_under: str | None = None  # the lease id that started the current motion
        self.tracking = TrackingMonitor(config=self.config, motor_ids=motor_ids)
        self.issues = IssueBoard(ttl_s=self.config.warning_ttl_s)
        self.thresholds = self.config.thresholds
        self.stats = LoopStats(nominal_rate_hz=self.config.rate_hz)
        self.period = 1.0 / self.config.rate_hz
        self.tick_index = 0
        self.scheduling = "not started"
        """What the gait thread runs at: ``SCHED_FIFO <priority>`` or ``normal priority (<why>)``."""
        self.loop_t = 0.0
        """Loop time of the tick being run, s (``State.t``): physics time on a twin run faster than real
        time."""
        self.last_meas: MeasuredState | None = None
        self.last_estimate: kin.AlphaEstimate | None = None
        self.meas_fresh = False
        self._next_fault_read = 0.0
        self.last_cmd: CommandRecord | None = None
        self._cmd_pending_write = False
        self._states = StateBuilder(backend=backend, motor_ids=motor_ids, config=self.config,
                                    bend_limit_rad=ctx.geometry.bend_limit_rad, stats=self.stats,
                                    leases=leases, issues=self.issues)
        self.state = self._build_state(t=0.0)

    # ------------------------------------------------------------------ modes

    @property
    def motion(self) -> Motion:
        return self.plan.motion

    @property
    def safety(self) -> Safety:
        if self.estop_latched:
            return "estop"
        return "fault" if self.issues.faults else "ok"

    @property
    def mode(self) -> str:
        return display_mode(self.motion, self.safety)

    # ------------------------------------------------------------------ connect and the thread

    def connect(self) -> None:
        """Connect the robot and hold the pose it is in; a failure is a fault, shown, not raised."""
        if isinstance(self.robot, Interruptible):
            self.robot.interrupt_with(self._estop_if_woken)
        try:
            self.robot.connect()
            self.hold_measured()
        except HardwareError as exc:
            self._fault(exc, attempted="connect")
        self.state = self._build_state(t=0.0)

    def run(self, stop: threading.Event, started: threading.Event) -> None:
        """The gait thread's body: connect, then tick on absolute deadlines until ``stop``; then close."""
        name_os_thread("milr-gait")
        self.scheduling = gait_thread_scheduling(int(self.config.realtime_priority),
                                                 time_scale=self.time_scale, backend=self.backend)
        self.connect()
        try:
            period = self.period
            lockstep = math.isinf(self.time_scale)
            # Deadlines are in wall time; the loop's own time (State.t, dt) runs time_scale times faster.
            wall = 0.0 if lockstep else period / self.time_scale
            t0 = time.monotonic()
            k = prev_k = 0
            while not stop.is_set():
                deadline = t0 + k * wall  # lockstep: t0, already past, so no wait (an e-stop still acts)
                self._wait_until(deadline)
                start = time.monotonic()
                self.tick(t=k * period, dt=(k - prev_k) * period, index=k)
                started.set()
                prev_k = k
                end = time.monotonic()
                if lockstep:
                    # No deadlines: the achieved rate is counted in loop time (nominal while it runs).
                    self.stats.record(start=t0 + k * period, lateness=0.0, skipped=0)
                    k += 1
                    continue
                nxt, skipped = next_tick(k, t0=t0, period=wall, now=end)
                late = tick_lateness(start=start, end=end, deadline=deadline, period=wall, skipped=skipped)
                # The achieved rate is in loop time; lateness stays wall time (what the hardware would see).
                self.stats.record(start=t0 + (start - t0) * self.time_scale, lateness=late, skipped=skipped)
                k = nxt
        finally:
            try:
                self.close_confirmed = bool(self.robot.close())
            except HardwareError as exc:
                self.close_confirmed = False
                self.close_problem = str(exc)
                log.error("robot.close() failed during shutdown: %s", exc)

    def _wait_until(self, deadline: float) -> None:
        """Sleep until ``deadline``, but cut cable torque at once if an e-stop arrives meanwhile."""
        while True:
            remaining = deadline - time.monotonic()
            if remaining <= 0:
                self._estop_if_woken()
                return
            if self.wake.wait(remaining):
                self._estop_if_woken()

    def _estop_if_woken(self) -> None:
        """The urgent half of an e-stop: torque off now; the queued EStop records it at the next drain.

        Called between ticks, after a tick's goal write, and between the bus transactions of its read
        (:class:`hardware.interface.Interruptible`), so an e-stop waits for at most one transaction.
        """
        if not (self.wake.is_set() or self.estop_from_signal):
            return
        self.wake.clear()
        self.estop_from_signal = False
        if not (self.estop_latched and self.estop_confirmed):
            self._estop()

    # ------------------------------------------------------------------ one tick

    def tick(self, *, t: float, dt: float, index: int | None = None) -> State:
        """One read -> update -> write cycle at loop time ``t``, ``dt`` after the previous one."""
        self.tick_index = self.tick_index + 1 if index is None else index
        self.loop_t = t
        try:
            self._tick(dt)
        except Exception as exc:
            # A bug must not leave the robot driven by a dead loop: log it, hold, show it.
            log.exception("gait tick %d failed", self.tick_index)
            self.issues.fault(Issue("internal_error", f"gait tick raised {type(exc).__name__}: {exc}"))
            self.plan = motion.halt(self.plan)
        self.state = self._build_state(t=t)
        self._publish(self.state)
        return self.state

    def _tick(self, dt: float) -> None:
        now = self.clock()
        self._check_operator(now)
        self._drain()
        latched = self.estop_latched
        if self.estop_latched and not self.estop_confirmed and now >= self._next_estop_try:
            self._estop()
        if self.safety == "ok":
            est = self.last_estimate
            straight = est is not None and kin.joints_straight(est.alpha, est.observable)
            self.plan, warnings = motion.step(self.plan, dt, ctx=self.ctx, straight=straight)
            for code, message in warnings:
                self.issues.warn(code, message, now=now)
            try:
                self.robot.command(
                    np.asarray(self.plan.cable_left),
                    np.asarray(self.plan.cable_right),
                    kin.relative_roll(self.plan.beta_cmd),
                )
                if self._cmd_pending_write and self.last_cmd is not None:
                    self.last_cmd = replace(self.last_cmd, written_t=self.clock())
                    self._cmd_pending_write = False
            except HardwareError as exc:
                self._fault(exc, attempted="write goal positions")
            self._estop_if_woken()
        self._read(now)
        if self.estop_latched and not latched:
            self._drain()  # an e-stop cut in mid-tick: its queued EStop, so this tick's state shows both

    def _read(self, now: float) -> None:
        self.meas_fresh = False
        if self.safety == "fault" and now < self._next_fault_read:
            return
        try:
            meas = self.robot.read()
        except HardwareError as exc:
            self._fault(exc, attempted="read present state")
            self._next_fault_read = now + self.config.fault_retry_s
            return
        self._estop_if_woken()  # before the estimate and the state: the torque off cannot wait for them
        self._accept_read(meas)
        if self.safety == "ok":
            # Off-goal time is the robot's: loop time (a twin at --sim-speed K runs faster than the wall).
            self._check_tracking(meas, self.loop_t)

    def _accept_read(self, meas: MeasuredState) -> None:
        self.last_meas = meas
        self.last_estimate = kin.estimate_alpha(
            meas.cable_left_m,
            meas.cable_right_m,
            meas.load_left,
            meas.load_right,
            self.plan.alpha_cmd,
            geometry=self.ctx.geometry,
            thresholds=self.thresholds,
        )
        self.meas_fresh = True

    def hold_measured(self) -> None:
        """Take the measured pose as the command, so torque-on does not snap the body.

        A joint the cables do not pin down is held at the allowed bend nearest the last command: a pose
        to hold, not a measurement, so it is never published as one.
        """
        meas = self.robot.read()
        self._accept_read(meas)
        assert self.last_estimate is not None
        beta = kin.absolute_roll(np.asarray(meas.roll_rel_rad))
        alpha = self.last_estimate.nearest_allowed(self.plan.alpha_cmd)
        self.plan = motion.hold(self.plan, alpha=alpha, beta=beta, ctx=self.ctx)

    # ------------------------------------------------------------------ safety

    def _check_operator(self, now: float) -> None:
        """Motion needs its operator: a lapsed deadman, a release or a takeover means a controlled stop.

        The deadman (``deadman_s`` > 0) drops a lease whose heartbeats stopped. Whatever that setting,
        motion started under one lease stops when that lease is gone.
        """
        while True:
            try:
                self.issues.warn("lease_takeover", self.leases.takeovers.get_nowait(), now=now, quiet=True)
            except queue.Empty:
                break
        dm = self.config.deadman_s
        lapsed = self.leases.expire(dm) if dm > 0 else None
        moving = self.motion in ("running", "transitioning")
        what = ""
        if moving and not self._lease_live(self._moving_under):
            self.plan, what = motion.halt_unattended(self.plan)
        if lapsed is not None:
            msg = f"deadman: no heartbeat from lease holder {lapsed!r} for {dm:g} s; "
            msg += f"{what}, lease released" if what else "lease released"
            self.issues.warn("deadman", msg, now=now)
            self._record(CommandRecord(self._next_seq(), "Stop", "deadman", now))
        elif what:
            holder = self.leases.holder()
            why = "released" if holder is None else f"taken over by {holder[0]!r}"
            self.issues.warn("lease_lost", f"the lease that started this motion was {why}; {what}", now=now)
            self._record(CommandRecord(self._next_seq(), "Stop", "lease_lost", now))

    def _lease_live(self, lease_id: str | None) -> bool:
        """Whether ``lease_id`` is the live lease; never true for None (no motion without a holder)."""
        return lease_id is not None and lease_id == self.leases.current_id()

    def _check_tracking(self, meas: MeasuredState, now: float) -> None:
        issue = self.tracking.check(meas, self.plan, now=now)
        if issue is not None:
            try:  # a fired Bus Watchdog explains a motor not following: fault with the cause, not the symptom
                if isinstance(self.robot, WatchdogChecked):
                    self.robot.check_watchdog()
            except HardwareError as exc:
                self._fault(exc, attempted="Bus Watchdog check (98)")
            else:
                self.issues.fault(issue)
                self.plan = motion.halt(self.plan)

    def _fault(self, exc: HardwareError, *, attempted: str) -> None:
        self.issues.fault(hardware_issue(exc, attempted=attempted))
        self.plan = motion.halt(self.plan)

    def _estop(self) -> None:
        """Latch the e-stop and cut cable torque; a failed write is shown, and retried every fault_retry_s."""
        first = not self.estop_latched
        self.estop_latched = True
        if first:
            self.estop_confirmed = False
            self.plan = motion.halt(self.plan)
        try:
            self.robot.estop()
        except HardwareError as exc:
            self._next_estop_try = self.clock() + self.config.fault_retry_s
            self.issues.fault(hardware_issue(exc, attempted="e-stop (cable torque off)"))
            msg = (f"e-stop: cable torque off has not reached the motors ({exc}); retrying every "
                   f"{self.config.fault_retry_s:g} s")
            self.issues.fault(Issue("estop_unconfirmed", msg))
            return
        self._estop_written_t = self.clock()
        if not self.estop_confirmed:
            self.estop_confirmed = True
            if self.issues.clear_code("estop_unconfirmed"):
                self.issues.warn("estop_confirmed", "e-stop: cable torque off confirmed", now=self.clock())

    # ------------------------------------------------------------------ commands

    def _drain(self) -> None:
        while True:
            try:
                item = self.inbox.get_nowait()
            except queue.Empty:
                return
            self._apply(item)

    def _record(self, rec: CommandRecord) -> None:
        self.last_cmd = replace(rec, applied_tick=self.tick_index)
        self._cmd_pending_write = True

    def _apply(self, item: Queued) -> None:
        cmd = item.command
        kind = command_kind(cmd)
        done: Future[str] | None = getattr(cmd, "done", None)
        now = self.clock()
        if done is not None and not done.set_running_or_notify_cancel():
            # The caller gave up waiting and withdrew it: running it now would contradict that answer.
            self.issues.warn(
                "command_withdrawn",
                f"{kind} from {item.source} withdrawn: its caller stopped waiting for it",
                now=now,
            )
            return
        try:
            # The mode may have changed between submit and this tick (an e-stop landed first).
            check_allowed(cmd, motion=self.motion, safety=self.safety)
        except Rejected as exc:
            self._drop(item, kind, exc.message, now=now)
            return
        if isinstance(cmd, LEASED) and not self._lease_live(item.lease_id):
            # Checked at submit, but the lease may have been released, lapsed or taken over since: a
            # command acts only for the operator who is still in control at the tick it would act.
            self._drop(item, kind, "the lease it was sent under is no longer current", now=now)
            return
        self._record(CommandRecord(item.seq, kind, item.source, item.submitted_t))
        if isinstance(cmd, EStop):
            if not (self.estop_latched and self.estop_confirmed):
                self._estop()
            # Usually the woken thread already cut torque between ticks: stamp when that write completed
            # (an e-stop sent while torque was already off is "written" when it arrived).
            if self.estop_confirmed and self.last_cmd is not None and self._estop_written_t is not None:
                self.last_cmd = replace(self.last_cmd, written_t=max(self._estop_written_t, item.submitted_t))
                self._cmd_pending_write = False
        elif isinstance(cmd, _MOTION_COMMANDS):
            was_idle = self.plan.motion == "idle"
            self.plan = motion.apply(self.plan, cmd, ctx=self.ctx)
            if not isinstance(cmd, Stop) and (was_idle or self._moving_under is None):
                # Motion belongs to the lease that sent the command that started it, not to whoever holds
                # the lease now (Stop needs no lease and changes no owner).
                self._moving_under = item.lease_id
        elif isinstance(cmd, Reset | RebootMotor | Reconnect | SetArena):
            robot_ops.answer(self, cmd)

    def _drop(self, item: Queued, kind: str, why: str, *, now: float) -> None:
        """A queued command that may no longer act: shown as a warning, its caller told, the submit-side
        gait target put back."""
        msg = f"{kind} from {item.source} dropped: {why}"
        self.issues.warn("command_dropped", msg, now=now)
        done: Future[str] | None = getattr(item.command, "done", None)
        if done is not None:
            done.set_exception(Rejected("conflict", msg))
        if isinstance(item.command, SetGait | PatchGait):
            self._on_gait_dropped(self.plan.target)

    # ------------------------------------------------------------------ the snapshot

    def _build_state(self, *, t: float) -> State:
        return self._states.build(TickView(
            t=t, now=self.clock(), tick=self.tick_index, plan=self.plan, safety=self.safety,
            estop_confirmed=self.estop_confirmed, meas=self.last_meas, estimate=self.last_estimate,
            meas_fresh=self.meas_fresh, last_cmd=self.last_cmd, arena=getattr(self.robot, "arena", None),
        ))
