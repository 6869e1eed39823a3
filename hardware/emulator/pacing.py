"""The emulated bus's wire: the pty reader thread and the wire-paced replies.

Each reply goes out when its last byte would have arrived on a real bus (instruction wire time +
Return Delay Time + reply wire time), without busy-waiting. :class:`PacedTransport` is the part of
:class:`~hardware.emulator.core.Emulator` that reads the pty and writes the replies.
"""

from __future__ import annotations

import contextlib
import errno
import os
import select
import sys
import threading
import time
import traceback
from collections.abc import Callable
from dataclasses import dataclass, field

from hardware.emulator.faults import Faults
from hardware.emulator.motor import EmulatedMotor
from hardware.emulator.pty_link import PtyLink
from hardware.os_thread import name_os_thread, request_realtime
from hardware.protocol import CrcFailure, Packet, PacketReader

BITS_PER_BYTE = 10
"""UART frame: start bit, 8 data bits, stop bit."""

_EARLY_S = 20e-6
"""A reply due within this is sent at once rather than slept for (2 bytes at 1 Mbps): the pacing
never spins, and time.sleep's overshoot (~50-100 us) makes replies late more often than early."""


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
class Reply:
    """One device's answer to an instruction, as the pieces it puts on the wire."""

    motor: EmulatedMotor
    chunks: tuple[bytes, ...]
    """Wire pieces; a fast read's devices each send one piece back to back."""


_WAKE_GAP_S = 1e-3
"""Least time between two pacing wake-ups inside one instruction's replies (see PacedTransport._send)."""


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


class PacedTransport:
    """The pty thread of an :class:`~hardware.emulator.core.Emulator`: reads instructions, hands each
    to ``_handle`` and sends its replies paced as on the wire."""

    baud: int
    pacing: bool
    faults: Faults
    stats: EmulatorStats
    errors: list[BaseException]
    _link: PtyLink
    _reader: PacketReader
    _thread: threading.Thread | None
    _wake_r: int
    _wake_w: int
    _stopping: threading.Event
    _bus_free_at: float
    realtime_priority: int
    scheduling: str
    clock: Callable[[], float]

    def _handle(self, item: Packet | CrcFailure, now: float) -> list[Reply]:
        """The replies to one received packet (the Emulator answers it)."""
        raise NotImplementedError

    def _start_thread(self) -> None:
        self._wake_r, self._wake_w = os.pipe()
        self._stopping.clear()
        self._reader.clear()
        self._thread = threading.Thread(target=self._run, name="dxl-emulator", daemon=True)
        self._thread.start()
        assert self._thread.native_id is not None  # set once start() returns
        # The servos answer on time whatever the host does: the wire thread runs ahead of time-shared
        # threads when the kernel allows it (an unpaced emulator has no timing to keep).
        priority = self.realtime_priority if self.pacing else 0
        self.scheduling = request_realtime(priority, tid=self._thread.native_id)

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

    # --- the thread ----------------------------------------------------------------------------

    def _run(self) -> None:
        name_os_thread("dxl-emulator")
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
            t_in = self.clock()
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

    def _send(self, instruction_raw: bytes, replies: list[Reply], t_in: float) -> None:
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
        self._bus_free_at = t if self.pacing else self.clock()
        if not self.pacing:
            # Unpaced replies go out at once, except for injected latency, which is the point of it.
            latency = self.faults.latency_s if replies else 0.0
            if latency > 0:
                time.sleep(latency)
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
