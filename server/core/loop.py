"""The gait loop: one thread owns the robot and runs read -> update -> write every period.

Each :meth:`GaitLoop.tick` checks the deadman, applies the queued commands at the tick boundary
(``server.core.motion``), writes the goals, reads the robot, builds one immutable :class:`State` and
hands it to the subscribers. A tick is handed the time (an injected clock) instead of reading one, so
tests drive it tick by tick without the thread. :meth:`GaitLoop.run` is the thread: absolute deadlines
t0 + kT, missed periods skipped and counted.
"""

from __future__ import annotations

import logging
import queue
import sys
import threading
import time
from collections.abc import Callable
from concurrent.futures import Future
from dataclasses import dataclass, replace

import numpy as np

import kinematics as kin
from hardware.errors import HardwareError
from hardware.interface import MeasuredState, Robot
from server.core import motion
from server.core.commands import (
    Command,
    EStop,
    Home,
    PatchGait,
    RebootMotor,
    Reconnect,
    Reset,
    Run,
    SetGait,
    SetMorphology,
    Stop,
    command_kind,
)
from server.core.errors import Rejected
from server.core.issues import IssueBoard, hardware_issue
from server.core.modes import Motion, Safety, check_allowed, display_mode
from server.core.safety import LeaseBook
from server.core.state import (
    CommandRecord,
    Issue,
    JointsState,
    LeaseState,
    LoopState,
    MorphologyState,
    MotorState,
    State,
    TransitionState,
)
from server.core.timing import LoopStats, next_tick, sleep_until

log = logging.getLogger(__name__)

_MOTION_COMMANDS = (SetGait, PatchGait, SetMorphology, Run, Stop, Home)


@dataclass(frozen=True)
class MotorIds:
    """The motor ID plan: which Dynamixel ID drives what, per joint i = 0..N-1 from the head."""

    cable_left: tuple[int, ...]
    cable_right: tuple[int, ...]
    roll: tuple[int, ...]

    @property
    def all(self) -> frozenset[int]:
        return frozenset((*self.cable_left, *self.cable_right, *self.roll))


@dataclass(frozen=True)
class Queued:
    """A command accepted by ``submit``, waiting for the next tick."""

    seq: int
    """Sequence number returned to the caller."""
    command: Command
    """The validated command (SI units)."""
    source: str
    """Who sent it (``api:host:port``, ``viser:<client>``, ``script``, ``deadman``, ``shutdown``)."""
    submitted_t: float
    """Controller clock when it was accepted, s."""


def _name_os_thread(name: str) -> None:
    """Name the OS thread (Linux prctl PR_SET_NAME) so top, psutil and the benchmarks can tell it apart."""
    if not sys.platform.startswith("linux"):
        return
    try:
        import ctypes

        ctypes.CDLL(None, use_errno=True).prctl(15, name.encode()[:15], 0, 0, 0)
    except (OSError, AttributeError) as exc:  # cosmetic only; say so and carry on
        log.debug("could not name the gait thread: %r", exc)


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
    ) -> None:
        self.robot = robot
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
        self.issues = IssueBoard(ttl_s=self.config.warning_ttl_s)
        self.stats = LoopStats(nominal_rate_hz=self.config.rate_hz)
        self.period = 1.0 / self.config.rate_hz
        self.tick_index = 0
        self._last_meas: MeasuredState | None = None
        self._last_estimate: kin.AlphaEstimate | None = None
        self._meas_fresh = False
        self._next_fault_read = 0.0
        self._last_cmd: CommandRecord | None = None
        self._cmd_pending_write = False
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
        try:
            self.robot.connect()
            self._hold_measured()
        except HardwareError as exc:
            self._fault(exc, attempted="connect")
        self.state = self._build_state(t=0.0)

    def run(self, stop: threading.Event, started: threading.Event) -> None:
        """The gait thread's body: connect, then tick on absolute deadlines until ``stop``; then close."""
        _name_os_thread("milr-gait")
        self.connect()
        try:
            period = self.period
            t0 = time.monotonic()
            k = prev_k = 0
            while not stop.is_set():
                deadline = t0 + k * period
                sleep_until(deadline)
                start = time.monotonic()
                self.tick(t=k * period, dt=(k - prev_k) * period, index=k)
                started.set()
                prev_k = k
                nxt, skipped = next_tick(k, t0=t0, period=period, now=time.monotonic())
                self.stats.record(start=start, lateness=start - deadline, skipped=skipped)
                k = nxt
        finally:
            try:
                self.robot.close()
            except HardwareError:
                log.exception("robot.close() failed during shutdown")

    # ------------------------------------------------------------------ one tick

    def tick(self, *, t: float, dt: float, index: int | None = None) -> State:
        """One read -> update -> write cycle at loop time ``t``, ``dt`` after the previous one."""
        self.tick_index = self.tick_index + 1 if index is None else index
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
        self._check_deadman(now)
        self._drain()
        if self.safety == "ok":
            self.plan, warnings = motion.step(self.plan, dt, ctx=self.ctx)
            for w in warnings:
                self.issues.warn("bend_limit", w, now=now)
            try:
                self.robot.command(
                    np.asarray(self.plan.cable_left),
                    np.asarray(self.plan.cable_right),
                    kin.relative_roll(self.plan.beta_cmd),
                )
                if self._cmd_pending_write and self._last_cmd is not None:
                    self._last_cmd = replace(self._last_cmd, written_t=self.clock())
                    self._cmd_pending_write = False
            except HardwareError as exc:
                self._fault(exc, attempted="write goal positions")
        self._read(now)

    def _read(self, now: float) -> None:
        self._meas_fresh = False
        if self.safety == "fault" and now < self._next_fault_read:
            return
        try:
            meas = self.robot.read()
        except HardwareError as exc:
            self._fault(exc, attempted="read present state")
            self._next_fault_read = now + self.config.fault_retry_s
            return
        self._accept_read(meas)

    def _accept_read(self, meas: MeasuredState) -> None:
        self._last_meas = meas
        self._last_estimate = kin.estimate_alpha(
            meas.cable_left_m,
            meas.cable_right_m,
            meas.load_left,
            meas.load_right,
            self.plan.alpha_cmd,
            geometry=self.ctx.geometry,
        )
        self._meas_fresh = True

    def _hold_measured(self) -> None:
        """Take the measured pose as the command, so torque-on does not snap the body."""
        meas = self.robot.read()
        self._accept_read(meas)
        assert self._last_estimate is not None
        beta = kin.absolute_roll(np.asarray(meas.roll_rel_rad))
        self.plan = motion.hold(self.plan, alpha=self._last_estimate.alpha, beta=beta, ctx=self.ctx)

    # ------------------------------------------------------------------ safety

    def _check_deadman(self, now: float) -> None:
        dm = self.config.deadman_s
        if dm <= 0:
            return
        lapsed = self.leases.expire(dm)
        if lapsed is not None:
            msg = f"deadman: no heartbeat from lease holder {lapsed!r} for {dm:g} s"
            if self.motion in ("running", "transitioning"):
                self.plan, what = motion.halt_unattended(self.plan)
                msg += f"; {what}, lease released"
            else:
                msg += "; lease released"
            self.issues.warn("deadman", msg, now=now)
            self._record(CommandRecord(self._next_seq(), "Stop", "deadman", now))
        elif self.leases.holder() is None and self.motion in ("running", "transitioning"):
            # Released while moving: with the deadman on, motion needs a live operator.
            self.plan, what = motion.halt_unattended(self.plan)
            self.issues.warn("deadman", f"the lease was released while moving; {what}", now=now)

    def _fault(self, exc: HardwareError, *, attempted: str) -> None:
        self.issues.fault(hardware_issue(exc, attempted=attempted))
        self.plan = motion.halt(self.plan)

    def _estop(self) -> None:
        self.estop_latched = True
        self.plan = motion.halt(self.plan)
        try:
            self.robot.estop()
            if self._last_cmd is not None:
                self._last_cmd = replace(self._last_cmd, written_t=self.clock())
                self._cmd_pending_write = False
        except HardwareError as exc:
            # Still latched; the failure is shown as a fault next to it.
            self._fault(exc, attempted="e-stop (cable torque off)")

    # ------------------------------------------------------------------ commands

    def _drain(self) -> None:
        while True:
            try:
                item = self.inbox.get_nowait()
            except queue.Empty:
                return
            self._apply(item)

    def _record(self, rec: CommandRecord) -> None:
        self._last_cmd = replace(rec, applied_tick=self.tick_index)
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
            msg = f"{kind} from {item.source} dropped: {exc.message}"
            self.issues.warn("command_dropped", msg, now=now)
            if done is not None:
                done.set_exception(Rejected("conflict", msg))
            if isinstance(cmd, SetGait | PatchGait):
                self._on_gait_dropped(self.plan.target)
            return
        self._record(CommandRecord(item.seq, kind, item.source, item.submitted_t))
        if isinstance(cmd, EStop):
            self._estop()
        elif isinstance(cmd, _MOTION_COMMANDS):
            self.plan = motion.apply(self.plan, cmd, ctx=self.ctx)
        elif isinstance(cmd, Reset):
            self._reply(cmd.done, self._reset)
        elif isinstance(cmd, RebootMotor):
            self._reply(cmd.done, lambda: self._reboot(cmd.motor_id))
        elif isinstance(cmd, Reconnect):
            self._reply(cmd.done, self._reconnect)

    def _reply(self, done: Future[str], fn: Callable[[], str]) -> None:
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

    def _reset(self) -> str:
        self._hold_measured()
        self.robot.enable()
        self.issues.clear_faults()
        self.estop_latched = False
        return self.mode

    def _reboot(self, motor_id: int) -> str:
        self.robot.reboot(motor_id)
        self.issues.warn(
            "reboot", f"motor {motor_id} rebooted; reset to torque it on", motor_id, now=self.clock()
        )
        return self.mode

    def _reconnect(self) -> str:
        self.robot.reconnect()
        self.issues.warn("reconnect", "port reopened; reset to resume", now=self.clock())
        if self.safety == "ok":
            self._hold_measured()
        return self.mode

    # ------------------------------------------------------------------ the snapshot

    def _build_state(self, *, t: float) -> State:
        now = self.clock()
        plan = self.plan
        ids = self.motor_ids
        meas, est = self._last_meas, self._last_estimate
        measured: dict[str, object] = {}
        motors: tuple[MotorState, ...] = ()
        if meas is not None and est is not None:
            measured = dict(
                alpha_meas=tuple(est.alpha.tolist()),
                beta_meas=tuple(kin.absolute_roll(np.asarray(meas.roll_rel_rad)).tolist()),
                cable_left_meas=tuple(float(x) for x in meas.cable_left_m),
                cable_right_meas=tuple(float(x) for x in meas.cable_right_m),
                load_left=tuple(float(x) for x in meas.load_left),
                load_right=tuple(float(x) for x in meas.load_right),
                taut_side=est.taut_side,
                measured_fresh=self._meas_fresh,
                measured_age_s=max(0.0, now - meas.timestamp),
            )
            motors = tuple(
                MotorState(m.motor_id, m.model, m.temperature_c, m.voltage_v, m.error_bits, m.alert)
                for m in meas.motors
            )
        joints = JointsState(
            alpha_cmd=tuple(plan.alpha_cmd.tolist()),
            beta_cmd=tuple(plan.beta_cmd.tolist()),
            cable_left_cmd=tuple(plan.cable_left.tolist()),
            cable_right_cmd=tuple(plan.cable_right.tolist()),
            cable_left_ids=ids.cable_left if ids else (),
            cable_right_ids=ids.cable_right if ids else (),
            roll_ids=ids.roll if ids else (),
            **measured,  # type: ignore[arg-type]
        )
        rate, p50, p99 = self.stats.summary()
        h = self.leases.holder()
        trans = None
        if plan.motion == "transitioning" and plan.transition is not None:
            trans = TransitionState(
                phase=str(plan.transition.phase_at(plan.trans_elapsed)),
                elapsed_s=plan.trans_elapsed,
                duration_s=float(plan.transition.duration),
                target_beta=tuple(plan.trans_beta.tolist()),
                resume=plan.trans_resume,
            )
        shown = motion.effective_shown(plan)
        return State(
            mode=self.mode,
            motion=self.motion,
            safety=self.safety,
            backend=self.backend,
            gait=plan.target,
            gait_effective=shown,
            morphology=MorphologyState(plan.morph_name, tuple(plan.morph_beta.tolist())),
            t=t,
            tick=self.tick_index,
            joints=joints,
            motors=motors,
            loop=LoopState(
                nominal_rate_hz=self.config.rate_hz,
                rate_hz=rate,
                lateness_p50=p50,
                lateness_p99=p99,
                lateness_max=self.stats.lateness_max_s,
                overruns=self.stats.overruns,
            ),
            faults=self.issues.faults,
            warnings=self.issues.warnings(now),
            lease=None if h is None else LeaseState(holder=h[0], heartbeat_age_s=h[1]),
            transition=trans,
            last_command=self._last_cmd,
            envelope=plan.envelope if plan.motion in ("running", "stopping") else 0.0,
            phase_rad=plan.phase,
            roll_angle_rad=plan.roll_angle,
            deadman_s=self.config.deadman_s,
        )
