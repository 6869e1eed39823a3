"""dynamixel-sdk's port and packet handler, with its defects designed out.

``BlockingPortHandler`` is a :class:`dynamixel_sdk.PortHandler` subclass, so the SDK's
``PacketHandler`` and group classes run on it unchanged. It differs from the stock one in three ways:

- Reads block in the kernel (``poll()`` on the serial fd) until bytes arrive or the packet deadline
  passes. The stock ``readPort`` reads a non-blocking port in a busy loop, which keeps one core at
  100 % under the GIL for as long as the servos take to answer.
- The packet deadline follows the baud rate and the bytes of the exchange: the instruction packet
  just written plus the status bytes expected, at 10 bits per byte, plus a small fixed margin (and
  twice the FTDI latency timer when the port is a USB serial adapter that exposes it). The stock
  ``setPacketTimeout`` adds ``2 * LATENCY_TIMER + 2 = 34`` ms to every exchange.
- Deadlines use ``time.monotonic()``, not wall-clock ``time.time()``.

``StuffingPacketHandler`` is the SDK's Protocol 2.0 handler with transmit byte stuffing that works:
the stock ``txPacket`` calls ``addStuffing`` and drops its result whenever stuffing grew the
packet, so an instruction whose payload holds ``FF FF FD`` goes out unstuffed.

Both rely on SDK internals (the packet deadline's attributes, which methods the SDK calls): those live
in :mod:`hardware.compat_dynamixel`.
"""

from __future__ import annotations

import contextlib
import errno
import os
import select
import termios
import time
from collections.abc import Callable
from pathlib import Path

import dynamixel_sdk as sdk
import serial

from hardware.compat_dynamixel import (
    PKT_LENGTH_H,
    PKT_LENGTH_L,
    SDK_LATENCY_TIMER_MS,
    deadline_ms,
    start_deadline,
)
from hardware.control_table import BAUD_RATES
from hardware.errors import PortLostError
from hardware.protocol import stuff

BITS_PER_BYTE = 10
"""Start bit + 8 data bits + stop bit, the Dynamixel UART framing."""

DEFAULT_MARGIN_S = 0.004
"""Fixed slack added to every packet deadline, seconds.

It covers the servo's own turnaround (Return Delay Time is set to 0), USB and kernel scheduling.
4 ms leaves room for a loaded 2-core machine while staying an order of magnitude under the stock
34 ms floor. With an FTDI adapter, set its latency timer to 1 ms
(``echo 1 > /sys/bus/usb-serial/devices/ttyUSB0/latency_timer``); the port reads it and adds twice
its value."""

WRITE_TIMEOUT_S = 0.5
"""How long a packet may wait for room in the adapter's output queue beyond its wire time, s: a packet
is at most a few hundred bytes (a fraction of a millisecond at 1 Mbps), so half a second of a queue that
never drains is a dead adapter, reported as a lost port."""

SUPPORTED_BAUD_RATES = tuple(BAUD_RATES.values())
"""Rates a Protocol 2.0 X-series servo can be set to (Baud Rate register values 0..7)."""


def sdk_packet_timeout_ms(*, baud: int, packet_length: int) -> float:
    """The timeout the stock ``PortHandler.setPacketTimeout`` computes, milliseconds."""
    return (1000.0 / baud) * BITS_PER_BYTE * packet_length + SDK_LATENCY_TIMER_MS * 2.0 + 2.0


def ftdi_latency_timer_ms(device: str) -> float | None:
    """The USB latency timer of an FTDI-style adapter (``/sys/bus/usb-serial``), or None if there is none."""
    name = Path(os.path.realpath(device)).name
    path = Path("/sys/bus/usb-serial/devices") / name / "latency_timer"
    try:
        return float(path.read_text().strip())
    except (OSError, ValueError):
        return None


class BlockingPortHandler(sdk.PortHandler):
    """A PortHandler whose reads sleep in ``poll()`` and whose deadlines follow the wire time."""

    is_open: bool  # the (untyped) SDK's __init__ sets it; declared so mypy knows its type

    def __init__(self, port_name: str, *, margin_s: float = DEFAULT_MARGIN_S) -> None:
        super().__init__(port_name)
        self.margin_ms = margin_s * 1000.0
        """Fixed slack in each deadline, ms (plus twice the USB latency timer, if any)."""
        self.usb_latency_ms: float | None = None
        """The adapter's latency timer, read at open; None on a pty or a non-FTDI port."""
        self.on_write: Callable[[bytes], None] | None = None
        """Called with every packet just written (a tap for tests and tracing)."""
        self._rx = bytearray()
        self._fd = -1
        self._poll: select.poll | None = None
        self._last_tx_len = 0
        self.last_timeout_ms = 0.0
        """The deadline set for the latest exchange, ms after it started."""

    # --- opening -------------------------------------------------------------------------------
    def setupPort(self, cflag_baud: int) -> bool:
        if self.is_open:
            self.closePort()
        try:
            self.ser = serial.Serial(
                port=self.port_name, baudrate=self.baudrate, bytesize=serial.EIGHTBITS, timeout=0,
                exclusive=True,
            )
        except (serial.SerialException, OSError) as exc:
            raise PortLostError(f"cannot open {self.port_name}: {exc}", attempted="open port") from exc
        self._fd = self.ser.fileno()
        self._poll = select.poll()
        self._poll.register(self._fd, select.POLLIN | select.POLLERR | select.POLLHUP)
        self.is_open = True
        self._rx.clear()
        self.ser.reset_input_buffer()
        self.tx_time_per_byte = (1000.0 / self.baudrate) * BITS_PER_BYTE
        self.usb_latency_ms = ftdi_latency_timer_ms(self.port_name)
        return True

    def closePort(self) -> None:
        if self.ser is not None:
            # Closing a vanished device: nothing left to release.
            with contextlib.suppress(serial.SerialException, OSError):
                self.ser.close()
        self._poll = None
        self._fd = -1
        self.is_open = False

    def clearPort(self) -> None:
        self._rx.clear()
        try:
            termios.tcflush(self._fd, termios.TCIFLUSH)
        except (termios.error, OSError) as exc:
            raise PortLostError(f"{self.port_name} is gone: {exc}", attempted="flush input") from exc

    def getCFlagBaud(self, baudrate: int) -> int:
        return baudrate if baudrate in SUPPORTED_BAUD_RATES else -1

    # --- timing --------------------------------------------------------------------------------
    def getCurrentTime(self) -> float:
        return time.monotonic() * 1000.0

    def extra_latency_ms(self) -> float:
        """Margin plus the adapter's round-trip latency, ms."""
        return self.margin_ms + 2.0 * (self.usb_latency_ms or 0.0)

    def timeout_ms_for(self, *, tx_bytes: int, rx_bytes: int) -> float:
        """Deadline of an exchange of ``tx_bytes`` out and ``rx_bytes`` back at this port's baud, ms."""
        return self.tx_time_per_byte * (tx_bytes + rx_bytes) + self.extra_latency_ms()

    def setPacketTimeout(self, packet_length: int) -> None:
        # The SDK passes the status bytes it expects; the instruction just written is still on its
        # way to the servo (write() returns once the bytes are queued), so count it too.
        self.setPacketTimeoutMillis(self.timeout_ms_for(tx_bytes=self._last_tx_len, rx_bytes=packet_length))

    def setPacketTimeoutMillis(self, msec: float) -> None:
        start_deadline(self, msec)
        # The SDK zeroes packet_timeout once it fires; keep the value for error messages and tests.
        self.last_timeout_ms = msec

    # --- I/O -----------------------------------------------------------------------------------
    def getBytesAvailable(self) -> int:
        return len(self._rx) + self.ser.in_waiting

    def writePort(self, packet: list[int] | bytes) -> int:
        data = bytes(packet)
        view = memoryview(data)
        # A full output queue (only far above any real packet size) is waited for, but not for ever: an
        # adapter that takes no data is a lost port, and the gait thread must come back to cut torque.
        deadline = time.monotonic() + WRITE_TIMEOUT_S + len(data) * BITS_PER_BYTE / self.baudrate
        while view:
            try:
                n = os.write(self._fd, view)
            except BlockingIOError:
                left = deadline - time.monotonic()
                if left <= 0:
                    raise PortLostError(
                        f"{self.port_name} takes no data: {len(view)} of {len(data)} bytes not written "
                        f"within {WRITE_TIMEOUT_S:g} s", attempted="write packet") from None
                select.select([], [self._fd], [], min(0.1, left))
                continue
            except OSError as exc:
                raise PortLostError(f"{self.port_name} is gone: {exc}", attempted="write packet") from exc
            view = view[n:]
        self._last_tx_len = len(data)
        if self.on_write is not None:
            self.on_write(data)
        return len(data)

    def readPort(self, length: int) -> bytes:
        """Up to ``length`` bytes: all of them, or what arrived before the packet deadline."""
        rx = self._rx
        if len(rx) < length:
            self._fill(length)
        n = min(length, len(rx))
        out = bytes(rx[:n])
        del rx[:n]
        return out

    def _fill(self, length: int) -> None:
        rx = self._rx
        poller = self._poll
        if poller is None:
            raise PortLostError(f"{self.port_name} is not open", attempted="read")
        deadline = deadline_ms(self)
        while len(rx) < length:
            remaining = deadline - self.getCurrentTime()
            if remaining <= 0.0:
                return
            events = poller.poll(remaining)
            if not events:
                return
            try:
                chunk = os.read(self._fd, 4096)
            except BlockingIOError:
                continue
            except OSError as exc:
                if exc.errno == errno.EINTR:
                    continue
                raise PortLostError(f"{self.port_name} is gone: {exc}", attempted="read") from exc
            if not chunk:
                # Readable but empty: the device was unplugged (or the pty's other end closed).
                raise PortLostError(f"{self.port_name} is gone (read returned nothing)", attempted="read")
            rx.extend(chunk)


class StuffingPacketHandler(sdk.Protocol2PacketHandler):
    """Protocol 2.0 handler whose transmit byte stuffing reaches the wire."""

    def addStuffing(self, packet: list[int]) -> list[int]:
        # The stock txPacket ignores the return value, so stuff in place: the caller's list grows,
        # the LENGTH field is updated, and the CRC the SDK then appends covers the stuffed bytes.
        length = packet[PKT_LENGTH_L] | (packet[PKT_LENGTH_H] << 8)
        body = bytes(packet[7 : 7 + length - 2])  # instruction + parameters, CRC excluded
        stuffed = stuff(body)
        if len(stuffed) != len(body):
            new_length = len(stuffed) + 2
            packet[7:] = [*stuffed, 0, 0]
            packet[5] = new_length & 0xFF
            packet[6] = (new_length >> 8) & 0xFF
        return packet
