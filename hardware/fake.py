"""FakeRobot: an in-memory :class:`hardware.interface.Robot` for tests whose subject is the core or the API.

No wire, no thread, no pty: every motor is a few numbers. It keeps MilrRobot's semantics where the core
can see them, and says plainly where it is simpler. Tests that exist to prove the wire (the bus, the
SDK, packet timing, the Bus Watchdog) use the real dynamixel-sdk on the emulator instead.

The model, per motor (in ticks, through the same :class:`~hardware.mapping.MotorMap` as MilrRobot, so a
goal out of range or of the wrong shape is refused the same way):

- A torqued motor moves toward its goal at no more than its datasheet no-load speed
  (``MotorModel.max_speed_ticks_per_s``, times an injected speed cap), exactly as the emulator's unloaded
  servo does; it never overshoots. A motor with torque off stays where it is (nothing drags it).
- Present Position is the position rounded to whole ticks (the encoder).
- Each joint rests where the emulator's passive plant settles: the angle nearest straight that both
  cables allow (the left cable allows angles up to Eq. 1^-1 of its length, the right from its own). A
  cable on that edge reads :data:`TAUT_LOAD_PCT` of load, a slack or limp one 0, so the core's taut-cable
  estimate sees what it would see on the emulator at rest.
- Temperature and voltage are constant; the Hardware Error Status is what a test injected.

Time: with ``lockstep_s`` the robot's time stands still between reads and moves exactly that much at each
(as the emulator on a StepClock), so a loop at ``time_scale`` math.inf runs as fast as the CPU allows.
Otherwise it follows ``clock`` (time.monotonic), brought up to date at every read and command.

Faults are injected through :attr:`FakeRobot.faults` (:class:`FakeFaults`): a silent motor, a hardware
error bit, a capped speed, a pulled port. There is no Bus Watchdog (the robot is not
:class:`~hardware.interface.WatchdogChecked`): a host that stops writing is the wire's subject.
"""

from __future__ import annotations

import math
import threading
import time
from collections.abc import Callable

import numpy as np

from hardware.config import RobotConfig
from hardware.control_table import describe_hardware_error
from hardware.errors import HardwareAlertError, MotorTimeoutError, PortLostError
from hardware.interface import FloatArray, MeasuredState, MotorStatus
from hardware.mapping import MotorMap
from hardware.robot import motor_labels
from kinematics import alpha_from_cable

TAUT_LOAD_PCT = 1.0
"""Present Load a taut cable reads, percent of stall torque: a pretension's worth, above the core's
taut threshold (``MeasurementThresholds.taut_load_pct``, 0.2 %)."""
TAUT_TOL_RAD = 1e-6
"""A cable whose bound is within this of the joint's rest angle is on its edge: float round-off of the
Eq. 1 round trip, far below one tick of cable (about 1e-4 rad of bend)."""
MOTOR_TEMPERATURE_C = 32.0
"""Present Temperature every fake motor reports, degrees C."""
SUPPLY_VOLTAGE_V = 12.0
"""Present Input Voltage every fake motor reports, V (paper Table I: 12 V)."""
ROLL_HOLD_A = 0.015
"""Present Current of a torqued rolling base at rest, A (the emulator plant's idle current)."""
ROLL_MOVING_A = 0.12
"""... and of one that moved during the last step, A."""
MAX_LOCKSTEP_S = 1.0
"""Longest time one lockstep read may advance, s: the loop's period at its lowest rate (1 Hz)."""


class FakeFaults:
    """Fault injection hooks of a :class:`FakeRobot`, safe to call from any thread while it runs.

    Each takes effect at the robot's next call and lasts until undone (or, for a hardware error, until
    the motor is rebooted), as the emulator's :class:`~hardware.emulator.faults.Faults` do.
    """

    def __init__(self, robot: FakeRobot) -> None:
        self._robot = robot

    def drop(self, motor_id: int) -> None:
        """Silence motor ``motor_id``: every call that needs its reply raises MotorTimeoutError naming it,
        and it no longer hears goals or torque changes."""
        with self._robot._lock:
            self._robot._check_id(motor_id, "drop")
            self._robot._dropped.add(motor_id)

    def restore(self, motor_id: int) -> None:
        """Undo :meth:`drop`."""
        with self._robot._lock:
            self._robot._dropped.discard(motor_id)

    @property
    def dropped(self) -> frozenset[int]:
        """The silenced motors."""
        with self._robot._lock:
            return frozenset(self._robot._dropped)

    def set_hardware_error(self, motor_id: int, bits: int = 0x20) -> None:
        """Latch Hardware Error Status ``bits`` (default 0x20, overload) on a motor: its status packets
        carry the alert bit, so reads raise HardwareAlertError, and a bit in the model's default Shutdown
        mask turns its torque off, as on a real servo. A reboot clears it."""
        if isinstance(bits, bool) or not isinstance(bits, int) or not 0 < bits <= 0xFF:
            raise ValueError(f"bits must be a Hardware Error Status in [1, 255], got {bits!r}")
        r = self._robot
        with r._lock:
            r._check_id(motor_id, "set_hardware_error")
            r._error_bits[motor_id] |= bits
            if r._error_bits[motor_id] & r._shutdown[motor_id]:
                r._torque[motor_id] = False
            r._status = None

    def cap_speed(self, motor_id: int, fraction: float) -> None:
        """Let motor ``motor_id`` turn at most ``fraction`` (in [0, 1]; 0 jams it, 1 removes the cap) of
        its no-load speed."""
        if isinstance(fraction, bool) or not isinstance(fraction, int | float) or not 0 <= fraction <= 1:
            raise ValueError(f"fraction must be in [0, 1], got {fraction!r}")
        r = self._robot
        with r._lock:
            r._check_id(motor_id, "cap_speed")
            r._advance_clock()  # the motor moves at its old speed up to now, capped from now on
            r._speed_cap[motor_id] = float(fraction)

    def pull_port(self) -> None:
        """Unplug: every call raises PortLostError until :meth:`replug` (then ``reconnect()`` recovers)."""
        with self._robot._lock:
            self._robot._port_present = False
            self._robot._open = False

    def replug(self) -> None:
        """Plug back in after :meth:`pull_port`: the same motors, where they were."""
        with self._robot._lock:
            self._robot._port_present = True


class FakeRobot:
    """The in-memory robot behind :class:`hardware.interface.Robot` (see the module docstring)."""

    def __init__(self, config: RobotConfig, *, lockstep_s: float | None = None,
                 clock: Callable[[], float] = time.monotonic) -> None:
        if lockstep_s is not None and (isinstance(lockstep_s, bool) or not isinstance(lockstep_s, int | float)
                                       or not 0 < lockstep_s <= MAX_LOCKSTEP_S):
            raise ValueError(f"lockstep_s must be the gait period in (0, {MAX_LOCKSTEP_S:g}] s or None, "
                             f"got {lockstep_s!r}")
        ids = config.all_ids
        if config.zeros is None:
            # Calibrated where it starts, as the emulator is: straight, planes aligned, at zero ticks.
            config = config.with_zeros(dict.fromkeys(ids, 0))
        self.config = config
        self.n_joints = config.n_joints
        self.lockstep_s = None if lockstep_s is None else float(lockstep_s)
        self.clock = clock
        self.connected = False
        """True between a successful connect() and close()."""
        self.ignored_commands = 0
        """command() calls made while e-stopped (they move nothing)."""
        self.on_close: list[Callable[[], None]] = []
        """Callables run by close() (as on MilrRobot)."""
        self.emulator: object | None = None
        """Always None: there is no bus emulator behind the fake (its faults are :attr:`faults`)."""
        self.faults = FakeFaults(self)
        """Fault injection hooks."""
        self.time_s = 0.0
        """The robot's own time since it was made, s: lockstep periods, or clock time."""
        self._lock = threading.Lock()  # the gait thread drives it while a test injects faults
        self._map = MotorMap(config)
        self._labels = motor_labels(config)
        zeros = config.zeros or {}
        self._pos = {mid: float(zeros[mid]) for mid in ids}
        self._goal = {mid: float(zeros[mid]) for mid in ids}
        self._torque = dict.fromkeys(ids, False)
        self._speed = {mid: config.model_of(mid).max_speed_ticks_per_s for mid in ids}
        self._speed_cap = dict.fromkeys(ids, 1.0)
        self._shutdown = {mid: config.model_of(mid).item("Shutdown").default for mid in ids}
        self._error_bits = dict.fromkeys(ids, 0)
        self._dropped: set[int] = set()
        self._moved = dict.fromkeys(ids, False)
        self._port_present = True
        self._open = False
        self._estopped = False
        self._last_clock: float | None = None
        self._between: Callable[[], None] | None = None  # see interrupt_with
        self._status: tuple[MotorStatus, ...] | None = None
        self._straight_m = self._map.straight_m

    @property
    def estopped(self) -> bool:
        """True from estop() until enable(): commands are ignored (and counted) meanwhile."""
        return self._estopped

    # --- lifecycle ---------------------------------------------------------------------------------
    def connect(self) -> None:
        """Open the "port", check every motor answers without a latched error, then torque on (cables stay
        off while e-stopped). Raises MotorTimeoutError, HardwareAlertError or PortLostError as the bus
        would."""
        with self._lock:
            self._require_port("open the port")
            self._open = True
            ids = self.config.all_ids
            self._require_answers(ids, "ping")
            self._require_no_alert(ids, "read Hardware Error Status (70)")
            self._advance_clock()
            on = self.config.roll_ids if self._estopped else ids
            for mid in on:
                self._torque[mid] = True
            self.connected = True

    def close(self) -> bool:
        """Torque off, port closed; safe to call twice. True when torque off was confirmed on every motor,
        False when the port was already gone; a silent motor raises MotorTimeoutError after the port is
        closed (as MilrRobot's read back of Torque Enable would)."""
        try:
            with self._lock:
                if not (self._open and self.connected and self._port_present):
                    return False
                for mid in self.config.all_ids:
                    if mid not in self._dropped:
                        self._torque[mid] = False
                self._require_answers(self.config.all_ids, "read back Torque Enable (64)")
                return True
        finally:
            with self._lock:
                self.connected = False
                self._open = False
            hooks, self.on_close = self.on_close, []
            for hook in hooks:
                hook()

    def reconnect(self) -> None:
        """Close the port and redo connect() (PortLostError while the port is pulled)."""
        with self._lock:
            self.connected = False
            self._open = False
        self.connect()

    # --- motion ------------------------------------------------------------------------------------
    def command(self, cable_left_m: FloatArray, cable_right_m: FloatArray, roll_rel_rad: FloatArray) -> None:
        """Goal positions of every motor (one sync write: no reply, so a silent motor just misses it).
        Ignored (counted) while e-stopped; ValueError names a bad input, as on MilrRobot."""
        goals = self._map.goal_ticks(cable_left_m, cable_right_m, roll_rel_rad)
        with self._lock:
            if self._estopped:
                self.ignored_commands += 1
                return
            self._require_port("sync write Goal Position (116)")
            self._advance_clock()
            for mid, tick in goals.items():
                if mid not in self._dropped:
                    self._goal[mid] = float(tick)

    def estop(self) -> None:
        """Cable torque off at once (one sync write; the worm-geared rolling bases hold by themselves)."""
        with self._lock:
            self._estopped = True
            self._require_port("sync write Torque Enable (64)")
            self._advance_clock()
            for mid in self.config.cable_ids:
                if mid not in self._dropped:
                    self._torque[mid] = False

    def enable(self) -> None:
        """After an e-stop or fault reset: hold present positions and torque every motor on."""
        with self._lock:
            self._require_port("sync read present state")
            ids = self.config.all_ids
            self._require_answers(ids, "sync read present state")
            self._require_no_alert(ids, "sync read present state")
            self._advance_clock()
            for mid in ids:
                self._goal[mid] = float(round(self._pos[mid]))
                self._torque[mid] = True
            self._estopped = False

    def reboot(self, motor_id: int) -> None:
        """Reboot one motor: its latched hardware error is cleared and it comes back with torque off,
        where it was (the fake loses no whole turns); :meth:`enable` torques it on again."""
        if motor_id not in self.config.all_ids:
            plan = list(self.config.all_ids)
            raise ValueError(f"motor_id: {motor_id} is not in the robot's ID plan {plan}")
        with self._lock:
            self._require_port("reboot")
            self._require_answers((motor_id,), "reboot")
            self._advance_clock()
            self._error_bits[motor_id] = 0
            self._torque[motor_id] = False
            self._goal[motor_id] = float(round(self._pos[motor_id]))
            self._status = None

    def interrupt_with(self, hook: Callable[[], None] | None) -> None:
        """Call ``hook`` once in :meth:`read`, after the motors moved and before the state is put together
        (where MilrRobot calls it between transactions)."""
        self._between = hook

    # --- sensing -----------------------------------------------------------------------------------
    def read(self) -> MeasuredState:
        """Advance the motors (one lockstep period, or up to the clock), then every motor's state. Raises
        PortLostError, MotorTimeoutError (a silent motor) or HardwareAlertError (a latched error bit),
        never returns stale values."""
        with self._lock:
            self._require_port("sync read present state")
            ids = self.config.all_ids
            self._require_answers(ids, "sync read present state")
            if self.lockstep_s is not None:
                self._step(self.lockstep_s)
            else:
                self._advance_clock()
            self._require_no_alert(ids, "sync read present state")
            positions = {mid: round(p) for mid, p in self._pos.items()}
        between = self._between
        if between is not None:
            between()
        stamp = time.monotonic()
        left, right, roll = self._map.decode(positions)
        load_left, load_right = self._cable_loads(left, right)
        with self._lock:
            current = tuple((ROLL_MOVING_A if self._moved[mid] else ROLL_HOLD_A) if self._torque[mid] else 0.0
                            for mid in self.config.roll_ids)
            motors = self.motor_status()
        return MeasuredState(
            timestamp=stamp,
            cable_left_m=tuple(left.tolist()),
            cable_right_m=tuple(right.tolist()),
            load_left=load_left,
            load_right=load_right,
            roll_rel_rad=tuple(roll.tolist()),
            roll_current_a=current,
            motors=motors,
        )

    def motor_status(self) -> tuple[MotorStatus, ...]:
        """Slow-rate status of every motor (the same tuple until an error bit changes)."""
        if self._status is None:
            self._status = tuple(
                MotorStatus(motor_id=mid, model=self.config.model_of(mid).name,
                            temperature_c=MOTOR_TEMPERATURE_C, voltage_v=SUPPLY_VOLTAGE_V,
                            error_bits=self._error_bits[mid], alert=bool(self._error_bits[mid]))
                for mid in self.config.all_ids)
        return self._status

    # --- what a test may look at -------------------------------------------------------------------
    def torque_on(self, motor_id: int) -> bool:
        """Whether motor ``motor_id``'s torque is on now."""
        with self._lock:
            return self._torque[motor_id]

    def goal_ticks(self) -> dict[int, int]:
        """Goal Position of every motor, ticks."""
        with self._lock:
            return {mid: round(g) for mid, g in self._goal.items()}

    def present_ticks(self) -> dict[int, int]:
        """Present Position of every motor, ticks (not advancing the time)."""
        with self._lock:
            return {mid: round(p) for mid, p in self._pos.items()}

    # --- internals (called with the lock held) -----------------------------------------------------
    def _check_id(self, motor_id: int, what: str) -> None:
        if motor_id not in self._pos:
            raise KeyError(f"{what}: no motor with ID {motor_id} (IDs {sorted(self._pos)})")

    def _describe(self, motor_id: int) -> str:
        model = self.config.model_of(motor_id).name
        return f"motor {motor_id} ({model}, {self._labels[motor_id]})"

    def _require_port(self, what: str) -> None:
        if not self._port_present:
            raise PortLostError("the fake robot's port was pulled (faults.pull_port); replug and reconnect",
                                attempted=what)

    def _require_answers(self, ids: tuple[int, ...], what: str) -> None:
        silent = [mid for mid in ids if mid in self._dropped]
        if silent:
            mid = silent[0]
            raise MotorTimeoutError(f"{self._describe(mid)} did not answer {what} (a dropped fake motor)",
                                    motor_id=mid, attempted=what)

    def _require_no_alert(self, ids: tuple[int, ...], what: str) -> None:
        for mid in ids:
            bits = self._error_bits[mid]
            if bits:
                raise HardwareAlertError(
                    f"{self._describe(mid)} reports a hardware error during {what}: "
                    f"{describe_hardware_error(bits)} (Hardware Error Status 0x{bits:02X}); reboot the motor",
                    motor_id=mid, bits=bits, attempted=what)

    def _advance_clock(self) -> None:
        """Real time: move the motors up to the clock's now. Lockstep: nothing (only reads move time)."""
        if self.lockstep_s is not None:
            return
        now = self.clock()
        last, self._last_clock = self._last_clock, now
        if last is not None and now > last:
            self._step(now - last)

    def _step(self, dt: float) -> None:
        """Every torqued motor ``dt`` s closer to its goal at its (capped) no-load speed."""
        self.time_s += dt
        for mid, pos in self._pos.items():
            err = self._goal[mid] - pos
            if not self._torque[mid] or err == 0.0:
                self._moved[mid] = False
                continue
            reach = self._speed[mid] * self._speed_cap[mid] * dt
            self._pos[mid] = self._goal[mid] if abs(err) <= reach else pos + math.copysign(reach, err)
            self._moved[mid] = reach > 0

    def _cable_loads(self, left: FloatArray,
                     right: FloatArray) -> tuple[tuple[float, ...], tuple[float, ...]]:
        """Per joint, the load on each cable where the joint rests: the allowed angle nearest straight. A
        limp cable (torque off) bounds nothing and reads no load."""
        g = self.config.geometry
        with self._lock:
            on_left = np.array([self._torque[mid] for mid in self.config.cable_left_ids])
            on_right = np.array([self._torque[mid] for mid in self.config.cable_right_ids])
        # The left cable allows alpha <= a_left, the right alpha >= a_right (hardware/emulator/plant.py).
        a_left = np.where(on_left, np.atleast_1d(alpha_from_cable(left, "left", g)), np.inf)
        a_right = np.where(on_right, np.atleast_1d(alpha_from_cable(right, "right", g)), -np.inf)
        rest = np.clip(0.0, a_right, np.maximum(a_left, a_right))
        # A cable is on its edge when the rest angle is its bound (both, when the bounds cross).
        load_left = np.where(on_left & (rest >= a_left - TAUT_TOL_RAD), TAUT_LOAD_PCT, 0.0)
        load_right = np.where(on_right & (rest <= a_right + TAUT_TOL_RAD), TAUT_LOAD_PCT, 0.0)
        return tuple(load_left.tolist()), tuple(load_right.tolist())
