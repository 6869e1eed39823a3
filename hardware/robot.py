"""MilrRobot: the Morphing MILR robot on a Dynamixel bus (real U2D2 or the pty emulator).

Joint space in, joint space out: cable lengths (m) and relative roll angles (rad) go through
:class:`hardware.mapping.MotorMap` to ticks and back. Every read is fresh or raises.
"""

from __future__ import annotations

import time
from collections.abc import Callable

from hardware.bus import DynamixelBus, MotorSample
from hardware.config import RobotConfig
from hardware.control_table import TICKS_PER_REV
from hardware.errors import NotCalibratedError, PortLostError
from hardware.interface import FloatArray, MeasuredState, MotorStatus
from hardware.mapping import MotorMap


def calibrate_command(*, device: str, config_path: str | None, baud: int | None = None) -> str:
    """The command line that calibrates a robot."""
    cmd = f"milr calibrate --device {device}"
    if baud is not None:
        cmd += f" --baud {baud}"
    return cmd + f" --config {config_path or 'robot.toml'}"


def motor_labels(config: RobotConfig) -> dict[int, str]:
    """Motor ID -> what it drives, e.g. ``"joint 2 left cable"``."""
    labels: dict[int, str] = {}
    for j, (left, right, roll) in enumerate(
        zip(config.cable_left_ids, config.cable_right_ids, config.roll_ids, strict=True)
    ):
        labels[left] = f"joint {j} left cable"
        labels[right] = f"joint {j} right cable"
        labels[roll] = f"joint {j} rolling base"
    return labels


def make_bus(config: RobotConfig, *, device: str, baud: int | None = None) -> DynamixelBus:
    """A bus for every motor of the config's ID plan."""
    b = config.bus
    return DynamixelBus(
        device=device,
        baud=baud or b.baud,
        motors={mid: config.model_of(mid) for mid in config.all_ids},
        labels=motor_labels(config),
        margin_s=b.timeout_margin_ms / 1000.0,
        retries=b.retries,
        fast_sync_read=b.fast_sync_read,
        watchdog_ms=b.watchdog_ms,
    )


class MilrRobot:
    """The robot behind :class:`hardware.interface.Robot`, on one Dynamixel bus."""

    def __init__(self, config: RobotConfig, *, device: str, baud: int | None = None) -> None:
        if config.zeros is None:
            path = str(config.source) if config.source else None
            cmd = calibrate_command(device=device, config_path=path)
            raise NotCalibratedError(
                f"robot config {path or '(defaults)'} holds no calibration, so the robot will not move: lay "
                f"it straight with its planes aligned and run `{cmd}`",
                attempted="start the dynamixel backend",
            )
        self.config = config
        self.n_joints = config.n_joints
        self.device = device
        self.bus = make_bus(config, device=device, baud=baud)
        # Raw ticks minus calibrated ticks per motor: whole turns lost across reboots.
        self._turn_shift: dict[int, int] = {}
        self._map = MotorMap(config)
        self._estopped = False
        self._reads = 0
        # Goals were written since the last read(): the host is driving, so a fired watchdog matters.
        self._commanded = False
        self.connected = False
        """True between a successful connect() and close()."""
        self.ignored_commands = 0
        """command() calls made while e-stopped (they move nothing)."""
        self.on_close: list[Callable[[], None]] = []
        """Callables run after the port is closed by close() (e.g. stop an in-process emulator)."""
        self.emulator: object | None = None
        """The in-process emulator behind this robot, if the factory started one (for fault injection)."""
        self.before_read: Callable[[], None] | None = None
        """Run at the start of every read(): lockstep with an emulator advances its clock one gait period
        here (the factory sets it), so the servos move one period per tick whatever the wall clock did."""
        self._between: Callable[[], None] | None = None  # see interrupt_with
        self._status_cache: tuple[DynamixelBus, int, tuple[MotorStatus, ...]] | None = None

    @property
    def estopped(self) -> bool:
        """True from estop() until enable(): commands are ignored (and counted) meanwhile."""
        return self._estopped

    # --- lifecycle ---------------------------------------------------------------------------------
    def connect(self) -> None:
        """Open the bus, check every model, configure, then torque on (cables stay off while e-stopped)."""
        bus = self.bus
        if not bus.is_open:
            bus.open()
        bus.check_models()
        bus.configure()
        bus.read_health()  # raises HardwareAlertError for a motor with a latched error
        ids = self.config.roll_ids if self._estopped else self.config.all_ids
        bus.torque_on(ids)
        bus.set_watchdog()
        self._reads = 0
        self._commanded = False
        self.connected = True

    def close(self) -> bool:
        """Watchdog off, torque off (read back), port closed; safe to call twice. A dead port is just closed.

        Returns True when torque off was confirmed on every motor, False when the port was already gone
        (nothing could be switched off over it, so nothing is claimed). A motor that does not confirm
        torque off raises its typed error, after the port is closed.
        """
        confirmed = False
        try:
            if self.bus.is_open and self.connected:
                self.bus.set_watchdog(0)
                self.bus.torque_off(self.config.all_ids)
                self.bus.check_torque_off(self.config.all_ids)
                confirmed = True
        except PortLostError:
            pass  # the port is gone: nothing left to switch off over it
        finally:
            self.connected = False
            self.bus.close()
            hooks, self.on_close = self.on_close, []
            for hook in hooks:
                hook()
        return confirmed

    def reconnect(self) -> None:
        """Close the port and redo connect()."""
        self.connected = False
        self.bus.close()
        self.connect()

    # --- motion ------------------------------------------------------------------------------------
    def command(self, cable_left_m: FloatArray, cable_right_m: FloatArray, roll_rel_rad: FloatArray) -> None:
        """Goal positions for every motor in one Sync Write. Ignored (counted) while e-stopped."""
        goals = self._map.goal_ticks(cable_left_m, cable_right_m, roll_rel_rad)
        if self._estopped:
            self.ignored_commands += 1
            return
        shift = self._turn_shift
        if shift:
            goals = {mid: t + shift.get(mid, 0) for mid, t in goals.items()}
        self.bus.write_goals(goals)
        self._commanded = True

    def estop(self) -> None:
        """Cable torque off at once: one Sync Write (the worm-geared rolling bases hold by themselves)."""
        self._estopped = True
        self.bus.torque_off(self.config.cable_ids)

    def enable(self) -> None:
        """After an e-stop or fault reset: hold present positions, torque every motor on, re-arm the watchdog.

        A fired Bus Watchdog (98 = -1) refuses goals until 0 is written, and once cleared the motor
        runs to its stale pre-fault goal: so the clear and the hold goal go out back to back.
        """
        bus = self.bus
        present = bus.read_state()
        bus.set_watchdog(0)
        bus.write_goals({mid: s.position for mid, s in present.items()})
        bus.torque_on(self.config.all_ids)
        bus.set_watchdog()
        self._estopped = False

    def reboot(self, motor_id: int) -> None:
        """Reboot one motor (clears its latched hardware error) and keep its calibration.

        The motor comes back with torque off (RAM defaults); :meth:`enable` torques it on again, so
        nothing moves before the operator resets.
        """
        if motor_id not in self.config.all_ids:
            raise ValueError(
                f"motor_id: {motor_id} is not in the robot's ID plan {list(self.config.all_ids)}"
            )
        bus = self.bus
        if not bus.is_open:
            bus.open()
        before = bus.read_named(motor_id, "Present_Position", alert_ok=True)
        bus.reboot(motor_id)
        after = bus.read_named(motor_id, "Present_Position", alert_ok=True)
        # A reboot forgets whole turns in extended position mode: re-anchor to the nearest turn.
        turns = round((before - after) / TICKS_PER_REV)
        if turns:
            self._turn_shift[motor_id] = self._turn_shift.get(motor_id, 0) - turns * TICKS_PER_REV
        # EEPROM (Return Delay Time, Operating Mode) survives a reboot; check it all the same.
        bus.configure_motor(motor_id)

    def check_watchdog(self) -> None:
        """Every motor's Bus Watchdog (98) now, one Sync Read: BusWatchdogError naming those that fired.
        The health rotation reads 98 only every few hundred ms; this is for a fault that cannot wait."""
        self.bus.check_watchdog(read_now=True)

    def interrupt_with(self, hook: Callable[[], None] | None) -> None:
        """Call ``hook`` between the bus transactions of :meth:`read` (between the model groups' reads,
        and before a health read): an e-stop then waits for one transaction, not for a whole read.

        Only :meth:`read`: not inside :meth:`connect`, :meth:`enable` or :meth:`reboot`, whose own reads
        must not be cut in two (an e-stop in the middle of enable() would be undone by its torque on).
        """
        self._between = hook

    # --- sensing -----------------------------------------------------------------------------------
    def read(self) -> MeasuredState:
        """Every motor's state, fresh: a failed read raises a typed error, never returns old values.

        Every ``health_every`` reads one slow-rate health transaction runs; if goals were written
        since the last read and a motor's Bus Watchdog has fired, BusWatchdogError. (A controller in
        fault or e-stop only reads; its reset calls :meth:`enable`, which re-arms the watchdog.)
        """
        if self.before_read is not None:
            self.before_read()
        between = self._between
        samples = self.bus.read_state(between=between)
        # Stamped when the samples arrived, before any health transaction delays the return.
        stamp = time.monotonic()
        self._reads += 1
        driving, self._commanded = self._commanded, False
        every = self.config.bus.health_every
        if every and self._reads % every == 0:
            if between is not None:
                between()
            self.bus.health_step()
            if driving:
                self.bus.check_watchdog()
        shift = self._turn_shift
        positions = {mid: s.position - shift.get(mid, 0) for mid, s in samples.items()}
        left, right, roll = self._map.decode(positions)
        return MeasuredState(
            timestamp=stamp,
            cable_left_m=tuple(left.tolist()),
            cable_right_m=tuple(right.tolist()),
            load_left=self._loads(samples, self.config.cable_left_ids, 0.1),
            load_right=self._loads(samples, self.config.cable_right_ids, 0.1),
            roll_rel_rad=tuple(roll.tolist()),
            roll_current_a=self._loads(samples, self.config.roll_ids, 0.001),
            motors=self.motor_status(),
        )

    def _loads(self, samples: dict[int, MotorSample], ids: tuple[int, ...],
               scale: float) -> tuple[float, ...]:
        # Signed like the ticks: positive = the reel-in (or roll-increasing) direction.
        signs = self.config.signs
        return tuple(samples[i].load * scale * signs[i] for i in ids)

    def motor_status(self) -> tuple[MotorStatus, ...]:
        """Latest slow-rate status of every motor (the same tuple until the bus's status changes)."""
        bus = self.bus
        cached = self._status_cache
        if cached is not None and cached[0] is bus and cached[1] == bus.status_version:
            return cached[2]
        version = bus.status_version
        out = []
        for mid in self.config.all_ids:
            h = bus.health[mid]
            out.append(MotorStatus(
                motor_id=mid, model=bus.motors[mid].name, temperature_c=h.temperature_c,
                voltage_v=h.voltage_v, error_bits=h.error_bits or 0, alert=bus.alerts.get(mid, False),
            ))
        status = tuple(out)
        self._status_cache = (bus, version, status)
        return status

    def present_ticks(self) -> dict[int, int]:
        """Present Position of every motor, ticks (what calibration stores)."""
        return {mid: s.position for mid, s in self.bus.read_state().items()}
