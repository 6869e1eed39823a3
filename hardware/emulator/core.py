"""The emulated bus: Protocol 2.0 device side on a pty, one daemon thread, wire-paced replies."""

from __future__ import annotations

import contextlib
import errno
import os
import select
import sys
import threading
import time
import traceback
from collections.abc import Iterable, Iterator, Mapping
from dataclasses import dataclass, field
from typing import Protocol

from hardware.control_table import BAUD_REGISTER_BY_RATE, MotorModel
from hardware.emulator.faults import Faults
from hardware.emulator.motor import DeviceStatusError, EmulatedMotor
from hardware.emulator.pty_link import PtyLink
from hardware.protocol import (
    ALERT_BIT,
    BROADCAST_ID,
    CLEAR_MULTI_TURN,
    CrcFailure,
    Instruction,
    Packet,
    PacketReader,
    ProtocolError,
    StatusError,
    encode_status,
    fast_status_chunks,
    fast_status_length,
    parse_bulk_read_params,
    parse_bulk_write_params,
    parse_read_params,
    parse_sync_read_params,
    parse_sync_write_params,
    parse_write_params,
)

BITS_PER_BYTE = 10
"""UART frame: start bit, 8 data bits, stop bit."""

_EARLY_S = 20e-6
"""A reply due within this is sent at once rather than slept for (2 bytes at 1 Mbps): the pacing
never spins, and time.sleep's overshoot (~50-100 us) makes replies late more often than early."""

_READ_INSTRUCTIONS = frozenset(
    {Instruction.READ, Instruction.SYNC_READ, Instruction.FAST_SYNC_READ, Instruction.BULK_READ,
     Instruction.FAST_BULK_READ}
)


class Plant(Protocol):
    """Couples motors physically (e.g. two cables across one joint). Called with the state lock held."""

    def update(self, motors: Mapping[int, EmulatedMotor], now: float) -> None:
        """Bring the plant to ``now`` from the motors' positions; set each motor's external_load."""


@dataclass
class EmulatorStats:
    """Counters since start (diagnostics and tests)."""

    packets: int = 0
    """Well-formed instruction packets received."""
    crc_errors: int = 0
    """Framed packets whose CRC did not match."""
    replies: int = 0
    """Status packets (or fast-read packets) sent."""
    bytes_in: int = 0
    bytes_out: int = 0
    silent_refusals: int = 0
    """Sync/Bulk Write entries and broadcast instructions a device refused (range, EEPROM lock, fired
    watchdog): they get no status, so on a real bus the refusal is invisible; here it is counted."""
    bytes_dropped: int = 0
    """Reply bytes lost because the host left the pty's queue full (as on a bus nobody listens to)."""
    by_instruction: dict[int, int] = field(default_factory=dict)
    """Instruction byte -> count."""


@dataclass(frozen=True)
class _Reply:
    motor: EmulatedMotor
    chunks: tuple[bytes, ...]
    """Wire pieces; a fast read's devices each send one piece back to back."""


_WAKE_GAP_S = 1e-3
"""Least time between two pacing wake-ups inside one instruction's replies (see Emulator._send)."""


def wire_time_s(n_bytes: int, baud: int) -> float:
    """Seconds to transmit ``n_bytes`` at ``baud`` (10 bits per byte)."""
    return n_bytes * BITS_PER_BYTE / baud


def sleep_until(deadline: float, *, cancel: threading.Event | None = None) -> bool:
    """Sleep until ``deadline`` (time.monotonic()) without busy-waiting; returns at most 20 us early.
    Long waits end early when ``cancel`` is set; returns False then."""
    while True:
        remaining = deadline - time.monotonic()
        if remaining <= _EARLY_S:
            return True
        if cancel is not None and remaining > 2e-3:
            if cancel.wait(remaining - 1e-3):
                return False
            continue
        time.sleep(remaining)


MotorsArg = Mapping[int, MotorModel | EmulatedMotor] | Iterable[EmulatedMotor]


class Emulator:
    """Dynamixel devices behind a pty, answering dynamixel-sdk exactly as a U2D2 bus would.

    ``motors``: EmulatedMotor objects, or a mapping ID -> MotorModel (or EmulatedMotor). Every
    motor's Baud Rate register is set to ``baud`` at construction. ``pacing`` sends each reply when
    its last byte would have arrived on a real bus at ``baud`` (instruction wire time + Return Delay
    Time + reply wire time); off, replies go out at once. ``plant`` couples the motors.
    """

    def __init__(self, motors: MotorsArg, *, baud: int = 1_000_000, pacing: bool = True,
                 plant: Plant | None = None) -> None:
        if baud not in BAUD_REGISTER_BY_RATE:
            raise ValueError(f"baud {baud} is not a Dynamixel rate {sorted(BAUD_REGISTER_BY_RATE)}")
        self.baud = baud
        self.pacing = pacing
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
        self.faults = Faults(on_hardware_error=self._raise_hardware_error)
        self.stats = EmulatorStats()
        self.errors: list[BaseException] = []
        """Exceptions the emulator thread met (each also printed to stderr); empty when healthy."""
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

    def _start_thread(self) -> None:
        self._wake_r, self._wake_w = os.pipe()
        self._stopping.clear()
        self._reader.clear()
        self._thread = threading.Thread(target=self._run, name="dxl-emulator", daemon=True)
        self._thread.start()

    def _stop_thread(self) -> None:
        thread = self._thread
        if thread is None:
            return
        self._stopping.set()
        with contextlib.suppress(OSError):
            os.write(self._wake_w, b"x")
        thread.join(timeout=5.0)
        if thread.is_alive():
            raise RuntimeError("emulator thread did not stop within 5 s")
        self._thread = None
        for fd in (self._wake_r, self._wake_w):
            with contextlib.suppress(OSError):
                os.close(fd)
        self._wake_r = self._wake_w = -1

    def stop(self) -> None:
        """Stop the thread, close the pty, remove the symlink. Safe to call twice."""
        self._stop_thread()
        self._link.close()
        self._link.remove_link()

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
            self._advance(time.monotonic())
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

    # --- the thread ----------------------------------------------------------------------------

    def _run(self) -> None:
        master = self._link.master_fd
        while not self._stopping.is_set():
            try:
                ready, _, _ = select.select([master, self._wake_r], [], [])
                if self._wake_r in ready:
                    return
                data = os.read(master, 4096)
            except BlockingIOError:
                continue
            except OSError as exc:
                if exc.errno == errno.EIO:
                    # No slave open at all: cannot happen while we hold our own slave fd open.
                    time.sleep(0.01)
                    continue
                self._record_error(exc, "reading the pty")
                return
            if not data:
                continue
            t_in = time.monotonic()
            self.stats.bytes_in += len(data)
            for item in self._reader.feed(data):
                try:
                    replies = self._handle(item, t_in)
                    self._send(item.raw, replies, t_in)
                except Exception as exc:  # an emulator bug: report it, keep serving the bus
                    self._record_error(exc, f"handling packet {item.raw.hex(' ')}")

    def _record_error(self, exc: BaseException, what: str) -> None:
        self.errors.append(exc)
        print(f"emulator error while {what}: {exc!r}", file=sys.stderr)
        traceback.print_exception(exc, file=sys.stderr)

    def _send(self, instruction_raw: bytes, replies: list[_Reply], t_in: float) -> None:
        # Bus time: the instruction occupies the wire first, then each device answers after its
        # Return Delay Time, one after another.
        start = max(t_in, self._bus_free_at)
        t = start + wire_time_s(len(instruction_raw), self.baud)
        if replies:
            t += self.faults.latency_s
        schedule: list[tuple[float, bytes]] = []
        for reply in replies:
            t += reply.motor.return_delay_s
            for chunk in reply.chunks:
                t += wire_time_s(len(chunk), self.baud)
                schedule.append((t, chunk))
        self._bus_free_at = t if self.pacing else time.monotonic()
        if not self.pacing:
            self._write(b"".join(chunk for _, chunk in schedule))
            return
        # Each chunk goes out when its last byte would have arrived, never earlier. To keep wake-ups
        # (and so scheduler and GIL delays) few, a chunk may wait for the next wake-up, at most
        # _WAKE_GAP_S later; the last chunk always goes out at its own time.
        final = t
        n = len(schedule)
        i = 0
        last_wake: float | None = None
        while i < n:
            due = schedule[i][0]
            if last_wake is not None:
                due = max(due, min(last_wake + _WAKE_GAP_S, final))
            if not sleep_until(due, cancel=self._stopping):
                return
            last_wake = time.monotonic()
            j = i + 1
            while j < n and schedule[j][0] <= last_wake + _EARLY_S:
                j += 1
            self._write(b"".join(chunk for _, chunk in schedule[i:j]))
            i = j

    def _write(self, data: bytes) -> None:
        fd = self._link.master_fd
        if fd < 0:
            return
        try:
            n = os.write(fd, data)
        except BlockingIOError:
            n = 0  # the host is not reading and the pty buffer is full: the bytes are lost, as on a bus
        except OSError as exc:
            # The thread stops before the pty closes (pull_port, stop), so this is no unplug: report it.
            self._record_error(exc, "writing to the pty")
            return
        self.stats.bytes_out += n
        self.stats.bytes_dropped += len(data) - n

    # --- instruction dispatch ------------------------------------------------------------------

    def _listening(self, motor_id: int) -> EmulatedMotor | None:
        for m in self._motors:
            if m.id == motor_id:
                if m.listens_at(self.baud) and not self.faults.is_dropped(motor_id):
                    return m
                return None
        return None

    def _all_listening(self) -> list[EmulatedMotor]:
        return sorted(
            (m for m in self._motors if m.listens_at(self.baud) and not self.faults.is_dropped(m.id)),
            key=lambda m: m.id,
        )

    @staticmethod
    def _may_reply(motor: EmulatedMotor, instruction: int) -> bool:
        level = motor.status_return_level
        if instruction == Instruction.PING:
            return True
        if instruction in _READ_INSTRUCTIONS:
            return level >= 1
        return level >= 2

    def _status(self, motor: EmulatedMotor, error: int = 0, params: bytes = b"") -> _Reply:
        err = (error & 0x7F) | (ALERT_BIT if motor.alert else 0)
        packet = encode_status(motor.id, err, params)
        if self.faults.next_reply_corrupt():
            packet = packet[:-1] + bytes([packet[-1] ^ 0xFF])
        self.stats.replies += 1
        return _Reply(motor, (packet,))

    def _handle(self, item: Packet | CrcFailure, now: float) -> list[_Reply]:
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
            # Every motor is at `now`: goals and torque written here take effect from now on.
            return self._dispatch(item, now)

    def _dispatch(self, pkt: Packet, now: float) -> list[_Reply]:
        inst = pkt.instruction
        if inst in _UNICAST_HANDLERS:
            handler = _UNICAST_HANDLERS[inst]
            if pkt.id == BROADCAST_ID:
                if inst == Instruction.PING:
                    return [self._ping_reply(m) for m in self._all_listening()]
                if inst == Instruction.READ:
                    return []
                if inst == Instruction.FACTORY_RESET and pkt.params[:1] == b"\xff":
                    return []  # e-manual: broadcast Reset-All is ignored
                for m in self._all_listening():
                    try:
                        handler(self, m, pkt.params, now)
                    except (DeviceStatusError, ProtocolError):
                        self.stats.silent_refusals += 1  # a broadcast gets no status
                return []
            motor = self._listening(pkt.id)
            if motor is None:
                return []
            # Judged as the packet arrives: a write that changes the level is still answered.
            may_reply = self._may_reply(motor, inst)
            if inst == Instruction.REBOOT:
                # The status goes out before the restart, with the alert bit it had.
                reply = [self._status(motor)] if may_reply else []
                handler(self, motor, pkt.params, now)
                return reply
            try:
                params = handler(self, motor, pkt.params, now)
            except DeviceStatusError as exc:
                return [self._status(motor, exc.error)] if may_reply else []
            except ProtocolError:
                return [self._status(motor, StatusError.DATA_LENGTH)] if may_reply else []
            if inst == Instruction.PING:
                return [self._ping_reply(motor)]
            return [self._status(motor, 0, params or b"")] if may_reply else []
        if inst in _GROUP_HANDLERS:
            if pkt.id != BROADCAST_ID:
                return []  # group instructions are broadcast-only
            try:
                return _GROUP_HANDLERS[inst](self, pkt.params, now)
            except ProtocolError:
                return []
        # Undefined instruction (including Fast Sync Read on a model without it, handled there).
        if pkt.id == BROADCAST_ID:
            return []
        motor = self._listening(pkt.id)
        if motor is None or not self._may_reply(motor, inst):
            return []
        return [self._status(motor, StatusError.INSTRUCTION)]

    def _ping_reply(self, m: EmulatedMotor) -> _Reply:
        model = m.read_bytes(0, 2)
        firmware = m.read_bytes(6, 1)
        return self._status(m, 0, model + firmware)

    # --- unicast-capable instructions (return the status params) ----------------------------

    def _i_ping(self, m: EmulatedMotor, params: bytes, now: float) -> bytes:
        return b""

    def _i_read(self, m: EmulatedMotor, params: bytes, now: float) -> bytes:
        address, length = parse_read_params(params)
        return m.read_bytes(address, length)

    def _i_write(self, m: EmulatedMotor, params: bytes, now: float) -> bytes:
        address, data = parse_write_params(params)
        m.write(address, data)
        return b""

    def _i_reg_write(self, m: EmulatedMotor, params: bytes, now: float) -> bytes:
        address, data = parse_write_params(params)
        m.reg_write(address, data)
        return b""

    def _i_action(self, m: EmulatedMotor, params: bytes, now: float) -> bytes:
        m.action()
        return b""

    def _i_factory_reset(self, m: EmulatedMotor, params: bytes, now: float) -> bytes:
        if len(params) != 1 or params[0] not in (0x01, 0x02, 0xFF):
            raise DeviceStatusError(StatusError.DATA_RANGE, "Factory Reset option must be 0x01, 0x02 or 0xFF")
        m.factory_reset(params[0], now)
        return b""

    def _i_reboot(self, m: EmulatedMotor, params: bytes, now: float) -> bytes:
        m.reboot(now)
        return b""

    def _i_clear(self, m: EmulatedMotor, params: bytes, now: float) -> bytes:
        if bytes(params) != CLEAR_MULTI_TURN:
            raise DeviceStatusError(StatusError.DATA_RANGE, "Clear supports only the multi-turn option")
        m.clear_multi_turn(now)
        return b""

    # --- broadcast group instructions (return the replies) -----------------------------------

    def _g_sync_read(self, params: bytes, now: float) -> list[_Reply]:
        address, length, ids = parse_sync_read_params(params)
        return self._group_read([(i, address, length) for i in ids], Instruction.SYNC_READ)

    def _g_bulk_read(self, params: bytes, now: float) -> list[_Reply]:
        return self._group_read(parse_bulk_read_params(params), Instruction.BULK_READ)

    def _group_read(self, entries: list[tuple[int, int, int]], inst: int) -> list[_Reply]:
        out: list[_Reply] = []
        for dxl_id, address, length in entries:
            m = self._listening(dxl_id)
            if m is None or not self._may_reply(m, inst):
                continue
            try:
                out.append(self._status(m, 0, m.read_bytes(address, length)))
            except DeviceStatusError as exc:
                out.append(self._status(m, exc.error))
        return out

    def _g_fast_sync_read(self, params: bytes, now: float) -> list[_Reply]:
        address, length, ids = parse_sync_read_params(params)
        return self._fast_read([(i, address, length) for i in ids], Instruction.FAST_SYNC_READ)

    def _g_fast_bulk_read(self, params: bytes, now: float) -> list[_Reply]:
        return self._fast_read(parse_bulk_read_params(params), Instruction.FAST_BULK_READ)

    def _fast_read(self, entries: list[tuple[int, int, int]], inst: int) -> list[_Reply]:
        # Each device appends its segment after the previous one; a device that is absent or
        # does not support the instruction (2XL430) stays silent, and the devices after it wait
        # for a segment that never comes. The first device declares LEN for the whole list.
        segments: list[tuple[int, int, bytes]] = []
        first: EmulatedMotor | None = None
        for dxl_id, address, length in entries:
            m = self._listening(dxl_id)
            if m is None or not self._may_reply(m, inst):
                break
            if not m.model.supports_fast_sync_read_at(m.value("Firmware_Version")):
                break
            first = first or m
            try:
                data = m.read_bytes(address, length)
                err = 0
            except DeviceStatusError as exc:
                data, err = bytes(length), int(exc.error)
            segments.append((dxl_id, (err & 0x7F) | (ALERT_BIT if m.alert else 0), data))
        if first is None:
            return []
        declared = fast_status_length(n for _, _, n in entries)
        chunks = fast_status_chunks(segments, declared_length=declared)
        if self.faults.next_reply_corrupt():
            chunks[-1] = chunks[-1][:-1] + bytes([chunks[-1][-1] ^ 0xFF])
        self.stats.replies += 1
        return [_Reply(first, tuple(chunks))]

    def _g_sync_write(self, params: bytes, now: float) -> list[_Reply]:
        address, _length, data_by_id = parse_sync_write_params(params)
        self._group_write((dxl_id, address, data) for dxl_id, data in data_by_id.items())
        return []

    def _g_bulk_write(self, params: bytes, now: float) -> list[_Reply]:
        self._group_write(parse_bulk_write_params(params))
        return []

    def _group_write(self, entries: Iterable[tuple[int, int, bytes]]) -> None:
        for dxl_id, address, data in entries:
            m = self._listening(dxl_id)
            if m is None:
                continue
            try:
                m.write(address, data)
            except DeviceStatusError:
                # The device changes nothing and, a group write having no status, tells no one.
                self.stats.silent_refusals += 1


_UNICAST_HANDLERS = {
    Instruction.PING: Emulator._i_ping,
    Instruction.READ: Emulator._i_read,
    Instruction.WRITE: Emulator._i_write,
    Instruction.REG_WRITE: Emulator._i_reg_write,
    Instruction.ACTION: Emulator._i_action,
    Instruction.FACTORY_RESET: Emulator._i_factory_reset,
    Instruction.REBOOT: Emulator._i_reboot,
    Instruction.CLEAR: Emulator._i_clear,
}

_GROUP_HANDLERS = {
    Instruction.SYNC_READ: Emulator._g_sync_read,
    Instruction.BULK_READ: Emulator._g_bulk_read,
    Instruction.FAST_SYNC_READ: Emulator._g_fast_sync_read,
    Instruction.FAST_BULK_READ: Emulator._g_fast_bulk_read,
    Instruction.SYNC_WRITE: Emulator._g_sync_write,
    Instruction.BULK_WRITE: Emulator._g_bulk_write,
}
