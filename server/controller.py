"""The real-time gait controller: one thread owns the robot, runs the state machine, publishes State.

Threads: ``submit`` and the lease API run on any thread (HTTP workers, viser callbacks) and only
validate and enqueue. The gait thread drains the queue at each tick boundary, computes the
command (kinematics), writes it, reads the robot, builds one immutable :class:`State` and hands
it to the subscribers, which must not block (the WebSocket hub only schedules onto its loop).
"""

from __future__ import annotations

import itertools
import logging
import math
import queue
import sys
import threading
import time
from collections.abc import Callable
from concurrent.futures import Future
from dataclasses import dataclass, replace
from typing import Any

import numpy as np

import kinematics as kin
from hardware.errors import HardwareAlertError, HardwareError
from hardware.interface import MeasuredState, Robot
from server.commands import (
    API_TO_SI,
    MOTION_COMMANDS,
    Command,
    EStop,
    GaitSetting,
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
    default_gait,
)
from server.config import ServerConfig
from server.errors import CommandRejected
from server.feasibility import check_feasible
from server.lease import LeaseBook, LeaseGrant
from server.state import (
    CommandRecord,
    GaitState,
    Issue,
    JointsState,
    LeaseState,
    LoopState,
    MorphologyState,
    MotorState,
    State,
    TransitionState,
)
from server.timing import LoopStats, next_tick, sleep_until

log = logging.getLogger(__name__)

_DEG = math.pi / 180.0
_MOVING = ("running", "transitioning", "stopping")
_MAX_WARNINGS = 32  # distinct warnings kept in the snapshot (each lives warning_ttl_s)

# Which modes accept which command (anything else is a 409 naming the mode).
_ALLOWED: dict[type, tuple[str, ...]] = {
    SetGait: ("idle", "running", "transitioning", "stopping"),
    PatchGait: ("idle", "running", "transitioning", "stopping"),
    SetMorphology: ("idle", "running", "transitioning"),
    Run: ("idle", "running", "transitioning", "stopping"),
    Home: ("idle", "running", "stopping", "transitioning"),
    Reset: ("estop", "fault"),
    RebootMotor: ("idle", "estop", "fault"),
    Reconnect: ("idle", "estop", "fault"),
    Stop: ("idle", "running", "transitioning", "stopping", "estop", "fault"),
    EStop: ("idle", "running", "transitioning", "stopping", "estop", "fault"),
}
_WHY: dict[str, str] = {
    "estop": "the e-stop is latched; POST /api/reset first",
    "fault": "the controller is in fault; fix it (reboot/reconnect) and POST /api/reset",
    "stopping": "a controlled stop is in progress",
    "transitioning": "a morphology transition is in progress",
    "running": "the gait is running; stop first",
    "idle": "the robot is idle",
}


def _gait_state(g: GaitSetting) -> GaitState:
    return GaitState(**g.to_api())


def _slew(cur: float, target: float, max_step: float) -> float:
    """Move ``cur`` towards ``target`` by at most ``max_step``."""
    d = target - cur
    if abs(d) <= max_step:
        return target
    return cur + math.copysign(max_step, d)


def slew_gait(cur: GaitSetting, target: GaitSetting, *, dt: float, config: ServerConfig,
              G_target: float | None = None) -> GaitSetting:
    """One tick of the slew limiter: A, A_H, A_V, xi, G and the roll speed ramp; the name follows
    at once, and omega too (the phase accumulator keeps an omega change continuous) except that a
    faster omega waits until the ramps are done.

    Why the wait: the feasibility check passed the old and the new parameter sets, and spool speed
    grows with both |omega| and the amplitudes. Raising omega at once while a large amplitude is
    still ramping down would pass through (new omega, old amplitude), which may be infeasible;
    keeping the old omega until then, or lowering omega at once, never exceeds either checked set.
    """
    amp = config.amplitude_slew_deg_s * _DEG * dt
    nxt = replace(
        target,
        A=_slew(cur.A, target.A, amp),
        A_h=_slew(cur.A_h, target.A_h, amp),
        A_v=_slew(cur.A_v, target.A_v, amp),
        xi=_slew(cur.xi, target.xi, config.xi_slew_per_s * dt),
        G=_slew(cur.G, target.G if G_target is None else G_target, config.G_slew_per_s * dt),
        roll_speed=_slew(cur.roll_speed, target.roll_speed, config.roll_speed_slew_deg_s2 * _DEG * dt),
    )
    ramping = (nxt.A, nxt.A_h, nxt.A_v, nxt.xi, nxt.G) != (target.A, target.A_h, target.A_v, target.xi,
                                                          target.G if G_target is None else G_target)
    if ramping and abs(target.omega) > abs(cur.omega):
        nxt = replace(nxt, omega=cur.omega)
    return nxt


def to_params(g: GaitSetting) -> kin.GaitParams:
    """Our SI gait value as ``kinematics.GaitParams``."""
    return kin.GaitParams(A=g.A, xi=g.xi, omega=g.omega, G=g.G, A_h=g.A_h, A_v=g.A_v, roll_speed=g.roll_speed)


def measured_alpha(
    left_m: np.ndarray, right_m: np.ndarray, load_left: np.ndarray, load_right: np.ndarray,
    alpha_cmd: np.ndarray, *, geometry: kin.RobotGeometry, tol_rad: float = 0.5 * _DEG,
    load_margin: float = 2.0,
) -> tuple[np.ndarray, tuple[str, ...]]:
    """Bend angle from the taut cable (``alpha_from_cable``), and which cable it came from.

    A slack cable is longer than paper Eq. 1 wants, so the left cable's reading over-estimates
    alpha and the right one's under-estimates it: the true angle lies in [alpha_r, alpha_l].
    If both readings agree (both cables taut) their mean is used ("both"). Otherwise the cable
    pulling harder (reel-in Present Load larger by ``load_margin`` percent) is the taut one. With no
    load difference (both slack inside the compliant band, or a backend without load) the
    joint is free between the two readings: the command clipped into [alpha_r, alpha_l] is
    reported ("band").
    """
    a_l = kin.alpha_from_cable(left_m, "left", geometry)
    a_r = kin.alpha_from_cable(right_m, "right", geometry)
    lo, hi = np.minimum(a_l, a_r), np.maximum(a_l, a_r)
    # Loads are signed with positive = reel-in torque, i.e. tension on that cable.
    dl = np.maximum(load_left, 0.0) - np.maximum(load_right, 0.0)
    out = np.empty_like(a_l)
    sides: list[str] = []
    for i in range(len(a_l)):
        if hi[i] - lo[i] <= tol_rad:
            out[i], side = 0.5 * (a_l[i] + a_r[i]), "both"
        elif dl[i] > load_margin:
            out[i], side = a_l[i], "left"
        elif dl[i] < -load_margin:
            out[i], side = a_r[i], "right"
        else:
            out[i], side = min(max(alpha_cmd[i], lo[i]), hi[i]), "band"
        sides.append(side)
    return out, tuple(sides)


def _name_os_thread(name: str) -> None:
    """Name the OS thread (Linux prctl PR_SET_NAME) so top/psutil/the benchmark can tell it apart."""
    if not sys.platform.startswith("linux"):
        return
    try:
        import ctypes

        ctypes.CDLL(None, use_errno=True).prctl(15, name.encode()[:15], 0, 0, 0)
    except (OSError, AttributeError) as exc:  # cosmetic only; say so and carry on
        log.debug("could not name the gait thread: %r", exc)


@dataclass(frozen=True)
class _Queued:
    """A command accepted by ``submit``, waiting for the next tick."""

    seq: int
    """Sequence number returned to the caller."""
    command: Command
    """The validated command (SI units)."""
    source: str
    """Who sent it (``api:host:port``, ``viser:<client>``, ``deadman``, ``shutdown``)."""
    submitted_t: float
    """``time.monotonic()`` when it was accepted."""


class Controller:
    """The gait loop and its state machine. See the module docstring for the threading rules."""

    def __init__(
        self,
        robot: Robot,
        *,
        geometry: kin.RobotGeometry,
        config: ServerConfig | None = None,
        backend: str = "emulator",
    ) -> None:
        self.robot = robot
        self.geometry = geometry
        """``kinematics.RobotGeometry`` of the robot driven (read-only)."""
        self.config = config or ServerConfig()
        self.backend = backend
        self.n_joints: int = int(geometry.n_joints)
        self._period = 1.0 / self.config.rate_hz
        self._queue: queue.SimpleQueue[_Queued] = queue.SimpleQueue()
        self._leases = LeaseBook()
        # Serialises submit's validation: a PATCH is checked against the target left by the
        # previous accepted command, so two concurrent PATCHes cannot both pass on stale data.
        self._submit_lock = threading.Lock()
        # Sequence numbers come from submit (any thread), the deadman and shutdown: next() on an
        # itertools.count is atomic under the GIL, so no two commands share an id.
        self._seq = itertools.count(1)
        # Guards the subscriber list (subscribe/unsubscribe from any thread; the gait thread copies it).
        self._subs_lock = threading.Lock()
        self._subscribers: list[Callable[[State], None]] = []
        self._thread: threading.Thread | None = None
        self._stop_event = threading.Event()
        self._started = threading.Event()

        # --- state owned by the gait thread (read by others only through the published State) ---
        n = self.n_joints
        self._mode = "idle"
        self._target = default_gait()
        self._accepted_target = self._target  # submit-side view, guarded by _submit_lock
        self._eff = replace(self._target, A=0.0, A_h=0.0, A_v=0.0, roll_speed=0.0)
        self._morph_name = "planar"
        self._morph_beta = np.zeros(n)
        self._phase = 0.0
        self._roll_angle = 0.0
        self._envelope = 0.0
        self._alpha_rest = np.zeros(n)
        self._alpha_cmd = np.zeros(n)
        self._beta_cmd = np.zeros(n)
        self._cable_cmd = (np.zeros(n), np.zeros(n))
        self._transition: Any = None
        self._trans_elapsed = 0.0
        self._trans_target_name = "planar"
        self._trans_target = np.zeros(n)
        self._trans_resume = False
        self._faults: tuple[Issue, ...] = ()
        self._warnings: list[tuple[Issue, float]] = []
        self._last_meas: MeasuredState | None = None
        self._last_meas_alpha: tuple[np.ndarray, tuple[str, ...]] | None = None
        self._meas_fresh = False
        self._next_fault_read = 0.0
        self._last_cmd: CommandRecord | None = None
        self._cmd_pending_write = False
        self._tick = 0
        self._stats = LoopStats(nominal_rate_hz=self.config.rate_hz)
        self._state = self._build_state(t=0.0)

    # ------------------------------------------------------------------ public API (any thread)

    def start(self, *, timeout_s: float = 10.0) -> None:
        """Start the gait thread (it connects the robot first) and wait for its first tick."""
        if self._thread is not None:
            raise RuntimeError("controller already started")
        # The gait thread (and an in-process emulator) must get the GIL back promptly after a
        # sleep or a serial wait; the default 5 ms switch interval lets a busy HTTP or viser
        # thread delay a tick, or a servo reply past its timeout, by that much.
        sys.setswitchinterval(min(sys.getswitchinterval(), 0.0005))
        self._thread = threading.Thread(target=self._thread_main, name="gait", daemon=True)
        self._thread.start()
        if not self._started.wait(timeout_s):
            raise RuntimeError(f"gait thread did not tick within {timeout_s} s")

    def stop(self, *, timeout_s: float | None = None) -> None:
        """Shut down: controlled stop, then cable torque off and port closed (``robot.close``)."""
        if self._thread is None:
            return
        if self._thread.is_alive() and self._mode in _MOVING:
            self._queue.put(_Queued(self._next_seq(), Stop(), "shutdown", time.monotonic()))
            deadline = time.monotonic() + (timeout_s or self.config.ramp_s + 2.0)
            while self._mode in _MOVING and time.monotonic() < deadline and self._thread.is_alive():
                time.sleep(0.01)
        self._stop_event.set()
        self._thread.join(timeout=10.0)
        self._thread = None

    def submit(self, command: Command, *, source: str, lease_id: str | None = None) -> int:
        """Validate ``command`` against the current mode, the lease and the limits, then queue it.

        Raises :class:`CommandRejected` (409 conflict, 422 infeasible) and changes nothing then.
        Never blocks on the gait thread. Returns the command's sequence number (see
        ``State.last_command``). Motion commands need ``lease_id`` of the current holder.
        """
        kind = command_kind(command)
        if isinstance(command, EStop | Stop):
            # Accepted in every mode with nothing to validate: never wait for the submit lock,
            # which a concurrent gait request holds through its feasibility check.
            seq = self._next_seq()
            self._queue.put(_Queued(seq, command, source, time.monotonic()))
            return seq
        if isinstance(command, MOTION_COMMANDS):
            self._leases.check(lease_id, action=kind)
        with self._submit_lock:
            mode = self._mode
            if mode not in _ALLOWED[type(command)]:
                raise CommandRejected(409, f"{kind} is not possible in mode {mode}: {_WHY[mode]}")
            new_target = self._validate(command)
            seq = self._next_seq()
            if new_target is not None:
                self._accepted_target = new_target
            self._queue.put(_Queued(seq, command, source, time.monotonic()))
        return seq

    def snapshot(self) -> State:
        """The latest published State (immutable)."""
        return self._state

    def subscribe(self, callback: Callable[[State], None]) -> Callable[[], None]:
        """Call ``callback(state)`` on the gait thread after every tick; returns the unsubscribe.

        The callback must not block (schedule work elsewhere); an exception in it is logged and
        shown as a warning, and the loop carries on.
        """
        with self._subs_lock:
            self._subscribers.append(callback)

        def unsubscribe() -> None:
            with self._subs_lock:
                if callback in self._subscribers:
                    self._subscribers.remove(callback)

        return unsubscribe

    def acquire_lease(self, name: str) -> LeaseGrant:
        """Take the control lease; 409 (CommandRejected) naming the holder when it is taken."""
        return self._leases.acquire(name)

    def heartbeat(self, lease_id: str | None) -> None:
        """Keep the lease (and the deadman) alive."""
        self._leases.heartbeat(lease_id)

    def release_lease(self, lease_id: str | None) -> str:
        """Give the lease back; returns the former holder's name."""
        return self._leases.release(lease_id)

    def lease_holder(self) -> str | None:
        h = self._leases.holder()
        return None if h is None else h[0]

    def wait_done(self, future: Future[str], *, timeout_s: float | None = None) -> str:
        """Block (off the event loop!) until a reset/reboot/reconnect ran on the gait thread.

        Raises CommandRejected(504) and withdraws the command if the thread has not started it
        within ``timeout_s`` (default ``command_timeout_s``), as the API does.
        """
        t = timeout_s or self.config.command_timeout_s
        try:
            return future.result(timeout=t)
        except TimeoutError:
            if future.cancel():
                raise CommandRejected(
                    504, f"the gait thread did not start the command within {t:g} s; withdrawn"
                ) from None
            return future.result()  # already running: its answer is moments away

    # ------------------------------------------------------------------ validation (submit side)

    def _next_seq(self) -> int:
        return next(self._seq)

    def _validate(self, command: Command) -> GaitSetting | None:
        """State-dependent checks (422); returns the new gait target for gait commands."""
        if isinstance(command, SetGait | PatchGait):
            if isinstance(command, SetGait):
                target = command.gait
            else:
                target = replace(self._accepted_target, **dict(command.changes))
            limit = float(self.geometry.bend_limit_rad)
            for attr, api in (("A", "A_deg"), ("A_h", "A_h_deg"), ("A_v", "A_v_deg")):
                v = getattr(target, attr)
                if v > limit + 1e-9:
                    raise CommandRejected(
                        422, f"{api} must be <= {math.degrees(limit):g} (bend limit of this robot), "
                        f"got {math.degrees(v):g}"
                    )
            problem = check_feasible(target, geometry=self.geometry, margin=self.config.speed_margin)
            if problem is not None:
                raise CommandRejected(422, problem)
            return target
        if isinstance(command, SetMorphology) and len(command.beta) != self.n_joints:
            raise CommandRejected(
                422, f"beta_deg must have exactly {self.n_joints} entries (one per joint), "
                f"got {len(command.beta)}"
            )
        if isinstance(command, RebootMotor):
            known = {m.motor_id for m in self._state.motors}
            if known and command.motor_id not in known:
                raise CommandRejected(
                    404, f"motor_id must be one of {sorted(known)}, got {command.motor_id}"
                )
        return None

    # ------------------------------------------------------------------ the gait thread

    def _thread_main(self) -> None:
        _name_os_thread("milr-gait")
        try:
            self.robot.connect()
            meas = self.robot.read()
            self._accept_read(meas)
            alpha = self._last_meas_alpha[0] if self._last_meas_alpha else np.zeros(self.n_joints)
            limit = float(self.geometry.bend_limit_rad)
            self._alpha_cmd = np.clip(alpha, -limit, limit)
            self._beta_cmd = np.asarray(kin.absolute_roll(np.asarray(meas.roll_rel_rad)), dtype=float)
            self._morph_beta = self._beta_cmd.copy()
            self._morph_name = self._name_of(self._morph_beta)
        except HardwareError as exc:
            self._enter_fault(exc, attempted="connect")
        try:
            self._loop()
        finally:
            try:
                self.robot.close()
            except HardwareError:
                log.exception("robot.close() failed during shutdown")

    def _loop(self) -> None:
        period = self._period
        t0 = time.monotonic()
        k = 0
        prev_k = 0
        while not self._stop_event.is_set():
            deadline = t0 + k * period
            sleep_until(deadline)
            start = time.monotonic()
            dt = (k - prev_k) * period
            prev_k = k
            self._tick = k
            try:
                self._step(t=k * period, dt=dt, now=start)
            except Exception as exc:
                # A bug must not leave the robot driven by a dead loop: log it, hold, show it.
                log.exception("gait tick %d failed", k)
                self._internal_fault(exc)
                self._state = self._build_state(t=k * period)
            self._started.set()
            end = time.monotonic()
            nxt, skipped = next_tick(k, t0=t0, period=period, now=end)
            self._stats.record(start=start, lateness=start - deadline, skipped=skipped)
            k = nxt

    def _step(self, *, t: float, dt: float, now: float) -> None:
        self._check_deadman()
        self._drain()
        if self._mode not in ("estop", "fault"):
            self._advance(dt)
            try:
                left, right = self._cable_cmd
                roll_rel = kin.relative_roll(self._beta_cmd)
                self.robot.command(left, right, roll_rel)
                if self._cmd_pending_write and self._last_cmd is not None:
                    self._last_cmd = replace(self._last_cmd, written_t=time.monotonic())
                    self._cmd_pending_write = False
            except HardwareError as exc:
                self._enter_fault(exc, attempted="write goal positions")
        self._read(now)
        state = self._build_state(t=t)
        self._state = state
        self._publish(state)

    def _read(self, now: float) -> None:
        self._meas_fresh = False
        if self._mode == "fault" and now < self._next_fault_read:
            return
        try:
            meas = self.robot.read()
        except HardwareError as exc:
            self._enter_fault(exc, attempted="read present state")
            self._next_fault_read = now + self.config.fault_retry_s
            return
        self._accept_read(meas)

    def _accept_read(self, meas: MeasuredState) -> None:
        self._last_meas = meas
        self._last_meas_alpha = measured_alpha(
            np.asarray(meas.cable_left_m), np.asarray(meas.cable_right_m),
            np.asarray(meas.load_left), np.asarray(meas.load_right), self._alpha_cmd,
            geometry=self.geometry,
        )
        self._meas_fresh = True

    def _publish(self, state: State) -> None:
        with self._subs_lock:
            subs = list(self._subscribers)
        for cb in subs:
            try:
                cb(state)
            except Exception as exc:  # a broken watcher must not stop the robot's loop
                msg = f"state subscriber {cb!r} raised {exc!r}"
                if self._warn("subscriber_error", msg, quiet=True):
                    log.exception("%s", msg)  # the traceback once, not on every tick

    # --- safety

    def _check_deadman(self) -> None:
        dm = self.config.deadman_s
        if dm <= 0:
            return
        lapsed = self._leases.expire(dm)
        if lapsed is not None:
            msg = f"deadman: no heartbeat from lease holder {lapsed!r} for {dm:g} s"
            if self._mode in ("running", "transitioning"):
                msg += f"; {self._deadman_stop()}, lease released"
            else:
                msg += "; lease released"
            self._warn("deadman", msg)
            self._record(CommandRecord(self._next_seq(), "Stop", "deadman", time.monotonic()))
        elif self._leases.holder() is None and self._mode in ("running", "transitioning"):
            # Released while moving: with the deadman on, motion needs a live operator.
            self._warn("deadman", f"the lease was released while moving; {self._deadman_stop()}")

    def _deadman_stop(self) -> str:
        """Stop for want of an operator; returns what was done, for the warning.

        A running gait ramps down (``_begin_stop``). A transition is not finished, as an operator's
        Stop would let it: that can take seconds of rolling with nobody watching. It halts at the
        pose it reached, and the planes there become the morphology.
        """
        if self._mode == "transitioning":
            self._transition = None
            self._morph_beta = self._beta_cmd.copy()
            self._morph_name = self._name_of(self._morph_beta)
            self._roll_angle = 0.0
            self._alpha_rest = self._alpha_cmd.copy()
            self._envelope = 0.0
            self._mode = "idle"
            return "transition halted where it was"
        self._begin_stop()
        return "controlled stop"

    def _enter_fault(self, exc: HardwareError, *, attempted: str) -> None:
        what = getattr(exc, "attempted", None) or attempted
        mid = getattr(exc, "motor_id", None)
        msg = str(exc)
        if mid is not None and f"{mid}" not in msg:
            msg = f"motor {mid}: {msg}"
        if isinstance(exc, HardwareAlertError):
            msg += f" (hardware error bits 0x{exc.bits:02x})"
        issue = Issue(code=exc.code, message=f"{msg} [while: {what}]", motor_id=mid)
        if issue not in self._faults:
            log.error("fault: %s", issue.message)
            self._faults = (*self._faults, issue)[-8:]
        if self._mode != "estop":
            self._mode = "fault"
        self._transition = None
        self._envelope = 0.0

    def _internal_fault(self, exc: Exception) -> None:
        issue = Issue(code="internal_error", message=f"gait tick raised {type(exc).__name__}: {exc}")
        if issue not in self._faults:
            self._faults = (*self._faults, issue)[-8:]
        if self._mode != "estop":
            self._mode = "fault"
        self._transition = None
        self._envelope = 0.0

    def _warn(self, code: str, message: str, motor_id: int | None = None, *, quiet: bool = False) -> bool:
        """Show a warning for ``warning_ttl_s`` (and log it, unless ``quiet``); True if it is new."""
        issue = Issue(code, message, motor_id)
        expiry = time.monotonic() + self.config.warning_ttl_s
        # A lasting condition (clipping, a broken subscriber) warns every tick: keep one entry and
        # refresh it, or the snapshot and the log would grow by the loop rate for warning_ttl_s.
        for k, (w, _) in enumerate(self._warnings):
            if w == issue:
                self._warnings[k] = (w, expiry)
                return False
        if not quiet:
            log.warning("%s", message)
        self._warnings = [*self._warnings, (issue, expiry)][-_MAX_WARNINGS:]
        return True

    # --- command application (gait thread)

    def _drain(self) -> None:
        while True:
            try:
                item = self._queue.get_nowait()
            except queue.Empty:
                return
            self._apply(item)

    def _record(self, rec: CommandRecord) -> None:
        self._last_cmd = replace(rec, applied_tick=self._tick)
        self._cmd_pending_write = True

    def _apply(self, item: _Queued) -> None:
        cmd = item.command
        kind = command_kind(cmd)
        done: Future[str] | None = getattr(cmd, "done", None)
        if done is not None and not done.set_running_or_notify_cancel():
            # The caller gave up waiting (a 504 said it did not run) and withdrew it: running it now
            # would contradict that answer, and resolving a cancelled future raises.
            msg = f"{kind} from {item.source} withdrawn: its caller stopped waiting (the API answered 504)"
            self._warn("command_withdrawn", msg)
            return
        if self._mode not in _ALLOWED[type(cmd)]:
            # The mode changed between submit and this tick (e.g. an e-stop landed first).
            msg = f"{kind} from {item.source} dropped: not possible in mode {self._mode}"
            self._warn("command_dropped", msg)
            if done is not None:
                done.set_exception(CommandRejected(409, msg))
            if isinstance(cmd, SetGait | PatchGait):
                with self._submit_lock:
                    self._accepted_target = self._target
            return
        self._record(CommandRecord(item.seq, kind, item.source, item.submitted_t))
        if isinstance(cmd, EStop):
            self._do_estop()
        elif isinstance(cmd, Stop):
            if self._mode in ("running", "transitioning"):
                self._begin_stop()
        elif isinstance(cmd, SetGait):
            self._set_gait(cmd.gait)
        elif isinstance(cmd, PatchGait):
            self._target = replace(self._target, **dict(cmd.changes))
        elif isinstance(cmd, SetMorphology):
            beta = np.asarray(cmd.beta, dtype=float)
            if self._mode == "running" or (self._mode == "transitioning" and self._trans_resume):
                self._begin_transition(cmd.name, beta, resume=True)
            else:
                self._begin_transition(cmd.name, beta, resume=False)
        elif isinstance(cmd, Run):
            self._do_run()
        elif isinstance(cmd, Home):
            self._begin_transition("planar", np.zeros(self.n_joints), resume=False)
        elif isinstance(cmd, Reset):
            self._run_done(cmd.done, self._do_reset)
        elif isinstance(cmd, RebootMotor):
            self._run_done(cmd.done, lambda: self._do_reboot(cmd.motor_id))
        elif isinstance(cmd, Reconnect):
            self._run_done(cmd.done, self._do_reconnect)

    def _run_done(self, done: Future[str], fn: Callable[[], str]) -> None:
        try:
            done.set_result(fn())
        except HardwareError as exc:
            done.set_exception(CommandRejected(409, f"failed: {exc}"))
        except CommandRejected as exc:
            done.set_exception(exc)
        except ValueError as exc:  # e.g. a motor ID outside the plan
            done.set_exception(CommandRejected(422, str(exc)))
        except Exception as exc:
            # A bug: answer the waiting request now (not after its timeout), then let the loop's
            # handler log it and fault the controller.
            done.set_exception(exc)
            raise

    def _set_gait(self, gait: GaitSetting) -> None:
        old_name = self._target.name
        self._target = gait
        if gait.name == old_name:
            return
        want = self._gait_morphology(gait.name)
        if self._mode in ("running", "transitioning") and want is not None:
            name, beta = want
            if not np.allclose(beta, self._current_plane_target(), atol=1e-6):
                self._begin_transition(name, beta, resume=True)
                return
        if self._mode == "running":
            # Same planes, new wave: restart the envelope so the new shape fades in from rest.
            self._alpha_rest = self._alpha_cmd.copy()
            self._envelope = 0.0

    def _current_plane_target(self) -> np.ndarray:
        # Where the planes are, or are going: twisting moves them away from the morphology.
        return self._trans_target if self._mode == "transitioning" else self._beta_cmd

    def _do_run(self) -> None:
        if self._mode == "running":
            return
        if self._mode == "transitioning":
            self._trans_resume = True
            return
        want = self._gait_morphology(self._target.name)
        if want is not None and not np.allclose(want[1], self._morph_beta, atol=1e-6):
            self._begin_transition(want[0], want[1], resume=True)
            return
        if self._mode == "idle":
            self._alpha_rest = self._alpha_cmd.copy()
            self._envelope = 0.0
        self._mode = "running"

    def _begin_stop(self) -> None:
        if self._mode == "transitioning":
            self._trans_resume = False  # finish moving the planes, then hold
            return
        if self._mode == "running":
            self._alpha_rest = np.zeros(self.n_joints)
            self._mode = "stopping"

    def _begin_transition(self, name: str, beta_target: np.ndarray, *, resume: bool) -> None:
        limits = kin.TransitionLimits.from_motors(self.geometry, margin=self.config.speed_margin)
        self._transition = kin.plan_transition(self._alpha_cmd, self._beta_cmd, beta_target, limits)
        self._trans_elapsed = 0.0
        self._trans_target = beta_target.copy()
        self._trans_target_name = name
        self._trans_resume = resume
        self._mode = "transitioning"

    def _do_estop(self) -> None:
        self._mode = "estop"
        self._transition = None
        self._envelope = 0.0
        try:
            self.robot.estop()
            if self._last_cmd is not None:
                self._last_cmd = replace(self._last_cmd, written_t=time.monotonic())
                self._cmd_pending_write = False
        except HardwareError as exc:
            # Still latched in estop; the failure is shown as a fault next to it.
            self._enter_fault(exc, attempted="e-stop (cable torque off)")

    def _hold_measured(self) -> None:
        """Take the measured pose as the new command so torque-on does not snap the body."""
        meas = self.robot.read()
        self._accept_read(meas)
        assert self._last_meas_alpha is not None
        limit = float(self.geometry.bend_limit_rad)
        self._alpha_cmd = np.clip(self._last_meas_alpha[0], -limit, limit)
        self._beta_cmd = np.asarray(kin.absolute_roll(np.asarray(meas.roll_rel_rad)), dtype=float)
        if not np.allclose(self._beta_cmd, self._morph_beta, atol=2 * _DEG):
            self._morph_beta = self._beta_cmd.copy()
            self._morph_name = self._name_of(self._morph_beta)
        self._envelope = 0.0
        self._eff = replace(self._target, A=0.0, A_h=0.0, A_v=0.0, roll_speed=0.0)
        self._cable_cmd = self._cables(self._alpha_cmd)

    def _do_reset(self) -> str:
        self._hold_measured()
        self.robot.enable()
        self._faults = ()
        self._mode = "idle"
        return self._mode

    def _do_reboot(self, motor_id: int) -> str:
        self.robot.reboot(motor_id)
        self._warn("reboot", f"motor {motor_id} rebooted; POST /api/reset to torque on", motor_id)
        return self._mode

    def _do_reconnect(self) -> str:
        self.robot.reconnect()
        self._warn("reconnect", "port reopened; POST /api/reset to resume")
        if self._mode == "idle":
            self._hold_measured()
        return self._mode

    # --- motion (gait thread)

    def _gait_morphology(self, gait: str) -> tuple[str, np.ndarray] | None:
        """The morphology a gait needs, or None when it runs in any (twisting)."""
        want = kin.gait_morphology(gait)
        if want is None:
            return None
        if isinstance(want, str):
            return want, np.asarray(kin.morphology_beta(want, self.n_joints), dtype=float)
        return "custom", np.asarray(want, dtype=float)

    def _name_of(self, beta: np.ndarray) -> str:
        for name in kin.MORPHOLOGIES:
            ref = np.asarray(kin.morphology_beta(name, self.n_joints))
            if np.allclose(np.angle(np.exp(1j * (beta - ref))), 0.0, atol=1 * _DEG):
                return name
        return "custom"

    def _cables(self, alpha: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        amp = kin.gait_amplitudes(self._eff.name, to_params(self._eff), n_joints=self.n_joints)
        left, right = kin.compliant_cable_lengths(alpha, amp, self._eff.G, self.geometry)
        return np.asarray(left, dtype=float), np.asarray(right, dtype=float)

    def _advance(self, dt: float) -> None:
        cfg = self.config
        mode = self._mode
        limit = float(self.geometry.bend_limit_rad)
        G_override = cfg.transition_G if mode == "transitioning" else None
        target = self._target
        if mode == "stopping":
            # A new gait chosen during a stop takes effect at the next run: switching the wave's
            # shape mid-stop would jump the body.
            target = replace(target, name=self._eff.name)
        self._eff = slew_gait(self._eff, target, dt=dt, config=cfg, G_target=G_override)
        if mode == "transitioning":
            self._trans_elapsed += dt
            tr = self._transition
            alpha, beta = tr.sample(min(self._trans_elapsed, tr.duration))
            self._alpha_cmd = np.clip(np.asarray(alpha, dtype=float), -limit, limit)
            self._beta_cmd = np.asarray(beta, dtype=float)
            if self._trans_elapsed >= tr.duration:
                self._morph_beta = self._trans_target.copy()
                self._morph_name = self._trans_target_name
                self._beta_cmd = self._morph_beta.copy()
                self._transition = None
                self._roll_angle = 0.0
                self._alpha_rest = self._alpha_cmd.copy()
                self._envelope = 0.0
                self._mode = "running" if self._trans_resume else "idle"
        elif mode in ("running", "stopping"):
            step = dt / cfg.ramp_s
            if mode == "running":
                self._envelope = min(1.0, self._envelope + step)
            else:
                self._envelope = max(0.0, self._envelope - step)
            e = self._envelope
            self._phase = (self._phase + 2.0 * math.pi * self._eff.omega * dt) % (2.0 * math.pi)
            if self._eff.name == "twisting":
                self._roll_angle += e * self._eff.roll_speed * dt
            alpha_w, beta = kin.gait_angles(
                self._eff.name, self._phase, to_params(self._eff), n_joints=self.n_joints,
                beta0=self._morph_beta, roll_angle=self._roll_angle,
            )
            alpha = e * np.asarray(alpha_w, dtype=float) + (1.0 - e) * self._alpha_rest
            if np.any(np.abs(alpha) > limit + 1e-9):
                self._warn("bend_limit", f"commanded alpha clipped to ±{math.degrees(limit):g} deg")
            self._alpha_cmd = np.clip(alpha, -limit, limit)
            self._beta_cmd = np.asarray(beta, dtype=float)
            if mode == "stopping" and e <= 0.0:
                self._mode = "idle"
                if self._roll_angle != 0.0:
                    # Twisting leaves the planes where they stopped: that is the new morphology.
                    self._morph_beta = self._beta_cmd.copy()
                    self._morph_name = self._name_of(self._morph_beta)
                    self._roll_angle = 0.0
        # idle holds the last command
        self._cable_cmd = self._cables(self._alpha_cmd)

    # --- the snapshot

    def _build_state(self, *, t: float) -> State:
        now = time.monotonic()
        self._warnings = [(w, exp) for w, exp in self._warnings if exp > now]
        meas = self._last_meas
        if meas is not None and self._last_meas_alpha is not None:
            alpha_m, sides = self._last_meas_alpha
            joints_meas: dict[str, Any] = dict(
                alpha_meas_deg=tuple(np.degrees(alpha_m).tolist()),
                beta_meas_deg=tuple(np.degrees(kin.absolute_roll(np.asarray(meas.roll_rel_rad))).tolist()),
                cable_left_meas_mm=tuple((np.asarray(meas.cable_left_m) * 1e3).tolist()),
                cable_right_meas_mm=tuple((np.asarray(meas.cable_right_m) * 1e3).tolist()),
                load_left=tuple(float(x) for x in meas.load_left),
                load_right=tuple(float(x) for x in meas.load_right),
                taut_side=sides,
                measured_fresh=self._meas_fresh,
                measured_age_s=max(0.0, now - meas.timestamp),
            )
            motors = tuple(
                MotorState(m.motor_id, m.model, m.temperature_c, m.voltage_v, m.error_bits)
                for m in meas.motors
            )
        else:
            joints_meas = dict(alpha_meas_deg=None, beta_meas_deg=None, cable_left_meas_mm=None,
                               cable_right_meas_mm=None, load_left=None, load_right=None)
            motors = ()
        left, right = self._cable_cmd
        joints = JointsState(
            alpha_cmd_deg=tuple(np.degrees(self._alpha_cmd).tolist()),
            beta_cmd_deg=tuple(np.degrees(self._beta_cmd).tolist()),
            cable_left_cmd_mm=tuple((left * 1e3).tolist()),
            cable_right_cmd_mm=tuple((right * 1e3).tolist()),
            **joints_meas,
        )
        rate, p50, p99 = self._stats.summary()
        loop = LoopState(
            nominal_rate_hz=self.config.rate_hz, rate_hz=rate, lateness_p50_ms=p50 * 1e3,
            lateness_p99_ms=p99 * 1e3, lateness_max_ms=self._stats.lateness_max_s * 1e3,
            overruns=self._stats.overruns,
        )
        h = self._leases.holder()
        lease = None if h is None else LeaseState(holder=h[0], heartbeat_age_s=h[1])
        trans = None
        if self._mode == "transitioning" and self._transition is not None:
            trans = TransitionState(
                phase=self._transition_phase(), elapsed_s=self._trans_elapsed,
                duration_s=float(self._transition.duration),
                target_beta_deg=tuple(np.degrees(self._trans_target).tolist()), resume=self._trans_resume,
            )
        eff = self._eff
        e = self._envelope if self._mode in ("running", "stopping") else 0.0
        eff_shown = replace(eff, A=eff.A * e, A_h=eff.A_h * e, A_v=eff.A_v * e, roll_speed=eff.roll_speed * e)
        return State(
            mode=self._mode,
            backend=self.backend,
            gait=_gait_state(self._target),
            gait_effective=_gait_state(eff_shown),
            morphology=MorphologyState(self._morph_name, tuple(np.degrees(self._morph_beta).tolist())),
            t=t,
            tick=self._tick,
            joints=joints,
            motors=motors,
            loop=loop,
            faults=self._faults,
            warnings=tuple(w for w, _ in self._warnings),
            lease=lease,
            transition=trans,
            last_command=self._last_cmd,
            envelope=e,
            phase_rad=self._phase,
            roll_angle_rad=self._roll_angle,
            deadman_s=self.config.deadman_s,
        )

    def _transition_phase(self) -> str:
        return str(self._transition.phase_at(self._trans_elapsed))


__all__ = ["API_TO_SI", "CommandRejected", "Controller"]
