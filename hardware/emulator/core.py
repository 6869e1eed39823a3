"""The emulated bus: Protocol 2.0 device side on a pty, one daemon thread, wire-paced replies.

:class:`Emulator` holds the motors, the plant and the life cycle (start, stop, pull and replug the
port); the wire pacing and the pty thread are in :mod:`hardware.emulator.pacing`, the instruction
handlers in :mod:`hardware.emulator.instructions`.
"""

from __future__ import annotations

import contextlib
import threading
import time
from collections import deque
from collections.abc import Callable, Iterable, Iterator, Mapping
from dataclasses import dataclass
from typing import Protocol

from hardware.control_table import BAUD_REGISTER_BY_RATE, MotorModel
from hardware.emulator.faults import Faults
from hardware.emulator.instructions import InstructionHandlers
from hardware.emulator.motor import EmulatedMotor
from hardware.emulator.pacing import (
    BITS_PER_BYTE,
    EmulatorStats,
    PacedTransport,
    Reply,
    sleep_until,
    wire_time_s,
)
from hardware.emulator.pty_link import PtyLink
from hardware.os_thread import check_realtime_priority
from hardware.protocol import BROADCAST_ID, CrcFailure, Packet, PacketReader, StatusError

__all__ = [
    "BITS_PER_BYTE", "REALTIME_PRIORITY", "Emulator", "EmulatorStats", "MotorsArg", "Plant", "Received",
    "StepClock", "sleep_until", "wire_time_s",
]


class StepClock:
    """The emulated bus's time in lockstep with a gait loop: it stands still between the loop's ticks and
    moves one period at each (:meth:`advance`), so the servos move exactly as far per tick as on the wall
    clock, however long the machine takes to run the tick. Starts at ``time.monotonic()`` (the emulator's
    wall-clock epoch), so a motor's boot time reads the same either way."""

    def __init__(self) -> None:
        self.epoch = time.monotonic()
        """Where it started, s."""
        self._t = self.epoch
        self._lock = threading.Lock()  # the gait thread advances it while the emulator thread reads it

    def __call__(self) -> float:
        return self._t

    def advance(self, dt: float) -> None:
        """Move time on by ``dt`` s (> 0: the loop's period)."""
        if not dt > 0:  # also refuses nan
            raise ValueError(f"StepClock.advance: dt must be > 0 s, got {dt!r}")
        with self._lock:
            self._t += dt


class Plant(Protocol):
    """Couples motors physically (e.g. two cables across one joint). Called with the state lock held."""

    def update(self, motors: Mapping[int, EmulatedMotor], now: float) -> None:
        """Bring the plant to ``now`` from the motors' positions; set each motor's external_load."""


@dataclass(frozen=True)
class Received:
    """One well-formed instruction as it reached the emulated bus."""

    t: float
    """The emulator's clock (time.monotonic(), or its StepClock in lockstep) when its last byte was
    framed, s."""
    id: int
    """Packet ID (0xFE broadcast)."""
    instruction: int
    """Instruction byte (e.g. 0x83 Sync Write)."""
    address: bytes
    """Its first two parameter bytes: the start address for reads and writes (little endian)."""


MotorsArg = Mapping[int, MotorModel | EmulatedMotor] | Iterable[EmulatedMotor]

REALTIME_PRIORITY = 30
"""SCHED_FIFO priority the paced wire thread asks for: above the gait thread's default 20, since servos
answer on time whatever the host is doing."""


class Emulator(PacedTransport, InstructionHandlers):
    """Dynamixel devices behind a pty, answering dynamixel-sdk exactly as a U2D2 bus would.

    ``motors``: EmulatedMotor objects, or a mapping ID -> MotorModel (or EmulatedMotor). Every
    motor's Baud Rate register is set to ``baud`` at construction. ``pacing`` sends each reply when
    its last byte would have arrived on a real bus at ``baud`` (instruction wire time + Return Delay
    Time + reply wire time); off, replies go out at once. ``plant`` couples the motors.
    ``realtime_priority``: what the paced wire thread asks for (``hardware.os_thread``; 0: time-shared).
    ``clock``: the devices' time (``time.monotonic``), or a :class:`StepClock` for lockstep with a gait loop
    (unpaced only: wire pacing keeps the wall clock's time).
    """

    def __init__(self, motors: MotorsArg, *, baud: int = 1_000_000, pacing: bool = True,
                 plant: Plant | None = None, realtime_priority: int = REALTIME_PRIORITY,
                 clock: Callable[[], float] = time.monotonic) -> None:
        if baud not in BAUD_REGISTER_BY_RATE:
            raise ValueError(f"baud {baud} is not a Dynamixel rate {sorted(BAUD_REGISTER_BY_RATE)}")
        if pacing and clock is not time.monotonic:
            raise ValueError("clock: a paced emulator keeps wire time on time.monotonic; lockstep "
                             "(a StepClock) needs pacing=False")
        self.baud = baud
        self.pacing = pacing
        self.clock = clock
        """The devices' time, s: every packet is handled, and every motor moved, at ``clock()``."""
        self.realtime_priority = check_realtime_priority(realtime_priority)
        """SCHED_FIFO priority asked for the wire thread when paced (0: time-shared)."""
        self.scheduling = "not started"
        """What the wire thread got: ``SCHED_FIFO <priority>`` or ``normal priority (<why>)``."""
        self.plant = plant
        self._motors: list[EmulatedMotor] = []
        if isinstance(motors, Mapping):
            for mid, m in motors.items():
                self._motors.append(m if isinstance(m, EmulatedMotor) else EmulatedMotor(m, mid))
        else:
            self._motors.extend(motors)
        # Guards every motor's state and the plant: the emulator thread and test threads share them.
        self._state_lock = threading.RLock()
        for m in self._motors:
            m.force_item("Baud_Rate", BAUD_REGISTER_BY_RATE[baud])
            m.attach(self.sync)
        self.initial_positions: dict[int, int] = {m.id: round(m.position) for m in self._motors}
        """ID -> Present Position at construction, ticks (for the MILR robot: the calibration zeros)."""
        self.faults = Faults(on_hardware_error=self._raise_hardware_error, on_speed_cap=self._cap_speed)
        self.stats = EmulatorStats()
        self.errors: list[BaseException] = []
        """Exceptions the emulator thread met (each also printed to stderr); empty when healthy."""
        self.received: deque[Received] | None = None
        """The latest well-formed instructions in arrival order, when :meth:`keep_received` turned it on."""
        self._link = PtyLink()
        self._reader = PacketReader(max_length=4096)
        self._thread: threading.Thread | None = None
        self._wake_r = self._wake_w = -1
        self._stopping = threading.Event()
        self._bus_free_at = 0.0
        self._last_rx: float | None = None
        self._started = False

    # --- life cycle ----------------------------------------------------------------------------

    def start(self) -> Emulator:
        """Open the pty and start answering. Returns self (already running: no-op)."""
        if self._thread is not None:
            return self
        if self._started:
            raise RuntimeError("emulator was stopped (or its port pulled: use replug())")
        self._link.open()
        self._start_thread()
        self._started = True
        return self

    def stop(self) -> None:
        """Stop the thread, close the pty, remove the symlink. Safe to call twice."""
        self._stop_thread()
        self._link.close()
        self._link.remove_link()

    def keep_received(self, n: int = 1000) -> deque[Received]:
        """Keep the latest ``n`` instructions received (what reached the wire, in order); returns them."""
        self.received = deque(maxlen=n)
        return self.received

    def pull_port(self) -> None:
        """Unplug: close both ends of the pty. The host's next read or write fails and the device
        path disappears. :meth:`replug` brings a new pty (new path; :attr:`stable_path` follows)."""
        self._stop_thread()
        self._link.close()

    def replug(self) -> str:
        """Plug back in after :meth:`pull_port`: new pty, same motors. Returns the new device path."""
        if self._link.is_open:
            raise RuntimeError("replug() without pull_port()")
        self._link.open()
        self._start_thread()
        return self._link.device_path

    def __enter__(self) -> Emulator:
        return self.start()

    def __exit__(self, *exc: object) -> None:
        self.stop()

    @property
    def device_path(self) -> str:
        """The pty slave path to open with dynamixel_sdk.PortHandler."""
        if not self._started:
            raise RuntimeError("emulator not started: call start() or use it as a context manager")
        return self._link.device_path

    @property
    def stable_path(self) -> str:
        """A symlink to the current pty that survives :meth:`pull_port` / :meth:`replug`."""
        return str(self._link.stable_path)

    @property
    def port_open(self) -> bool:
        return self._link.is_open

    # --- state ---------------------------------------------------------------------------------

    @property
    def motors(self) -> dict[int, EmulatedMotor]:
        """ID -> motor (IDs as the motors hold them now)."""
        return {m.id: m for m in self._motors}

    @property
    def latency_s(self) -> float:
        """Same as ``faults.latency_s``."""
        return self.faults.latency_s

    @latency_s.setter
    def latency_s(self, value: float) -> None:
        self.faults.latency_s = value

    @contextlib.contextmanager
    def sync(self) -> Iterator[None]:
        """Lock the motors and bring them (and the plant) up to now."""
        with self._state_lock:
            self._advance(self.clock())
            yield

    def _advance(self, now: float) -> None:
        for m in self._motors:
            m.advance(now, last_rx=self._last_rx)
        if self.plant is not None:
            self.plant.update(self.motors, now)

    def _raise_hardware_error(self, motor_id: int, bits: int) -> None:
        with self.sync():
            motor = self.motors.get(motor_id)
            if motor is None:
                raise KeyError(f"set_hardware_error: no motor with ID {motor_id} (IDs {sorted(self.motors)})")
            motor.raise_hardware_error(bits)

    def _cap_speed(self, motor_id: int, fraction: float) -> None:
        with self.sync():  # the motor moves at its old speed up to now, capped from now on
            motor = self.motors.get(motor_id)
            if motor is None:
                raise KeyError(f"cap_speed: no motor with ID {motor_id} (IDs {sorted(self.motors)})")
            motor.speed_cap = fraction

    # --- one received packet ------------------------------------------------------------------

    def _handle(self, item: Packet | CrcFailure, now: float) -> list[Reply]:
        with self._state_lock:
            self._advance(now)
            if isinstance(item, CrcFailure):
                self.stats.crc_errors += 1
                if item.id == BROADCAST_ID:
                    return []
                motor = self._listening(item.id)
                if motor is None or not self._may_reply(motor, item.instruction):
                    return []
                return [self._status(motor, StatusError.CRC)]
            if item.is_status:
                return []  # another device's status (or our own echo): not for us
            self.stats.packets += 1
            counts = self.stats.by_instruction
            counts[item.instruction] = counts.get(item.instruction, 0) + 1
            self._last_rx = now
            if self.received is not None:
                self.received.append(Received(now, item.id, item.instruction, item.params[:2]))
            # Every motor is at `now`: goals and torque written here take effect from now on.
            return self._dispatch(item, now)
