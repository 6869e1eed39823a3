"""The bus's link: the port and packet handler, timing, bounded retries, every status packet's error
byte checked, and the per-motor status those packets report (alert bits, health).

:class:`BusLink` is the one part of a :class:`hardware.bus.DynamixelBus` that touches the port; the other
parts (:mod:`hardware.bus_sync`, :mod:`hardware.bus_health`, :mod:`hardware.bus_maintenance`) run their
transactions through it. Only the thread that owns the bus may call it (the SDK's port is not
thread-safe).
"""

from __future__ import annotations

import time
from collections.abc import Callable, Mapping
from dataclasses import replace
from typing import TYPE_CHECKING, TypedDict, TypeVar

import dynamixel_sdk as sdk
from dynamixel_sdk.robotis_def import COMM_RX_CORRUPT, COMM_RX_TIMEOUT, COMM_SUCCESS

from hardware.bus_types import HARDWARE_ERROR_STATUS, MotorHealth, ScanEntry
from hardware.compat_dynamixel import release
from hardware.control_table import MotorModel, describe_hardware_error
from hardware.errors import (
    CommError,
    HardwareAlertError,
    HardwareError,
    MotorTimeoutError,
    PortLostError,
)
from hardware.port import DEFAULT_MARGIN_S, BlockingPortHandler, StuffingPacketHandler
from hardware.protocol import ALERT_BIT, describe_status_error

if TYPE_CHECKING:
    from typing_extensions import Unpack  # typing.Unpack is 3.12+

DRAIN_QUIET_MAX_MS = 10.0
"""After a failed exchange, bytes are dropped until the line has been quiet this long (or the margin)."""
DRAIN_MAX_S = 0.2
"""After a failed exchange, late bytes still arriving after this long, s, and more of them than
DRAIN_LATE_BYTES, are a line that will not go quiet (a reply is under a millisecond of wire time)."""
DRAIN_LATE_BYTES = 4096
"""More bytes than any replies a failed exchange can still owe: the robot's largest, a Sync Read of its 15
motors, is under 500 bytes. A line that only owed late replies may trickle them past DRAIN_MAX_S when the
sender is starved of CPU (the emulator on a loaded host); a babbling one sends far more (25 kB in 0.2 s at
1 Mbps)."""
DRAIN_HARD_MAX_S = 1.0
"""The most time spent dropping late bytes, however few, s: then it is a fault whatever the count."""

_T = TypeVar("_T")


class _HealthChanges(TypedDict, total=False):
    """The :class:`MotorHealth` fields one read updates (``set_health``'s keywords)."""

    error_bits: int | None
    voltage_v: float | None
    temperature_c: float | None
    watchdog: int | None


class BusLink:
    """The port, its exchanges with retries, and the motor status their replies report."""

    def __init__(
        self,
        *,
        device: str,
        baud: int,
        motors: Mapping[int, MotorModel] | None = None,
        labels: Mapping[int, str] | None = None,
        margin_s: float = DEFAULT_MARGIN_S,
        retries: int = 1,
    ) -> None:
        if not 0 <= retries <= 5:
            raise ValueError(f"retries: must be in 0..5, got {retries}")
        self.device = device
        self.baud = baud
        self.motors = dict(motors or {})
        """Motor ID -> expected model (empty for a bus that only scans)."""
        self.labels = dict(labels or {})
        """Motor ID -> what it drives, for error messages (e.g. "joint 2 left cable")."""
        self.retries = retries
        self.port = BlockingPortHandler(device, margin_s=margin_s)
        self.ph = StuffingPacketHandler()
        self.health: dict[int, MotorHealth] = {i: MotorHealth() for i in self.motors}
        """Latest slow-rate status per motor."""
        self.alerts: dict[int, bool] = dict.fromkeys(self.motors, False)
        """Alert bit of each motor's last status packet."""
        self.status_version = 0
        """Bumped whenever :attr:`health` or an alert bit changes, so readers can cache what they derive."""
        self.last_failed_timeout_ms = 0.0
        """The deadline of the last exchange that failed, ms (what a timeout error reports)."""

    # --- naming ------------------------------------------------------------------------------------
    def describe(self, motor_id: int) -> str:
        """How errors name a motor: ``motor 5 (2XL430-W250, joint 2 left cable)``."""
        model = self.motors.get(motor_id)
        what = f"motor {motor_id} ({model.name if model else 'not in the plan'}"
        label = self.labels.get(motor_id)
        return what + (f", {label})" if label else ")")

    # --- port --------------------------------------------------------------------------------------
    @property
    def is_open(self) -> bool:
        """True while the serial port is open."""
        return bool(self.port.is_open)

    def open(self) -> None:
        """Open the port at the bus baud rate. Raises PortLostError with a one-line reason."""
        if self.port.getCFlagBaud(self.baud) <= 0:
            raise PortLostError(f"{self.device}: baud rate {self.baud} is not supported",
                                attempted="open port")
        self.port.baudrate = self.baud
        self.port.setupPort(self.baud)

    def close(self) -> None:
        """Close the port (safe to call twice)."""
        if self.port.is_open:
            self.port.closePort()

    def _begin(self) -> None:
        if not self.port.is_open:
            raise PortLostError(f"{self.device} is not open", attempted="bus transaction")
        # A transaction interrupted by an exception leaves the SDK's busy flag set.
        release(self.port)

    def _lost(self, exc: PortLostError) -> PortLostError:
        self.close()
        return exc

    def _drain(self) -> None:
        """After a failed exchange, let late replies arrive and drop them, so they cannot pass for fresh.

        Bounded: a line that never goes quiet (a babbling adapter or a servo stuck sending) is a
        communication fault after DRAIN_MAX_S (after DRAIN_HARD_MAX_S if it sends no more than late replies
        could be), not a gait thread that never comes back."""
        quiet_ms = min(self.port.extra_latency_ms(), DRAIN_QUIET_MAX_MS)
        start = time.monotonic()
        dropped = 0
        self.port.setPacketTimeoutMillis(quiet_ms)
        while chunk := self.port.readPort(4096):
            dropped += len(chunk)
            elapsed = time.monotonic() - start
            if (elapsed > DRAIN_MAX_S and dropped > DRAIN_LATE_BYTES) or elapsed > DRAIN_HARD_MAX_S:
                self.port.clearPort()
                raise CommError(f"the bus never went quiet: {dropped} bytes arrived in {elapsed:.2f} s "
                                "after a failed exchange", attempted="drain the bus")
            self.port.setPacketTimeoutMillis(quiet_ms)
        self.port.clearPort()

    # --- transactions -----------------------------------------------------------------------------
    def attempt(self, call: Callable[[], int], *, between_tries: Callable[[], None] | None = None) -> int:
        """Run one transaction (``call`` returns the SDK's result code) up to ``retries`` + 1 times.

        The port is checked before each try and the line drained after each failed one; returns
        COMM_SUCCESS or the last failure's code (:attr:`last_failed_timeout_ms` holds its deadline).
        A lost port closes the link and raises :class:`PortLostError`. ``between_tries`` runs before
        each retry, on the drained line (an e-stop's torque off then waits for no retry)."""
        result = COMM_RX_TIMEOUT
        for k in range(self.retries + 1):
            if k and between_tries is not None:
                between_tries()
            self._begin()
            try:
                result = call()
            except PortLostError as exc:
                raise self._lost(exc) from None
            if result == COMM_SUCCESS:
                return result
            self.last_failed_timeout_ms = self.port.last_timeout_ms
            self._drain()
        return result

    def exchange(self, motor_id: int, what: str, call: Callable[[], tuple[_T, int, int]], *,
                 alert_ok: bool = False) -> _T:
        """One single-motor exchange with retries: ``call`` returns (value, result, error byte); the
        error byte is checked, a failure raised as a typed error naming the motor."""
        got: list[tuple[_T, int]] = []  # the successful call's (value, error byte)

        def once() -> int:
            value, result, error = call()
            if result == COMM_SUCCESS:
                got.append((value, error))
            return result

        result = self.attempt(once)
        if not got:
            raise self.failure(motor_id, result, what)
        value, error = got[0]
        self.check_error(motor_id, error, what, alert_ok=alert_ok)
        return value

    def failure(self, motor_id: int, result: int, what: str) -> HardwareError:
        """The typed error for ``motor_id`` after ``what`` failed with SDK result ``result``."""
        attempts = self.retries + 1
        if result == COMM_RX_TIMEOUT:
            return MotorTimeoutError(
                f"{self.describe(motor_id)} did not answer {what} within "
                f"{self.last_failed_timeout_ms:.1f} ms "
                f"({attempts} attempt{'s' if attempts > 1 else ''})",
                motor_id=motor_id, attempted=what,
            )
        reason = self.ph.getTxRxResult(result) or f"result {result}"
        return CommError(f"{self.describe(motor_id)}: {what} failed after {attempts} attempt(s): {reason}",
                         motor_id=motor_id, attempted=what)

    def check_error(self, motor_id: int, error: int, what: str, *, alert_ok: bool = False,
                    known_bits: int | None = None) -> None:
        """Record a status packet's alert bit; raise on an instruction error, or on an alert unless
        ``alert_ok`` (reading Hardware Error Status unless ``known_bits`` already holds it)."""
        alert = bool(error & ALERT_BIT)
        if self.alerts.get(motor_id) is not alert:
            self.alerts[motor_id] = alert
            self.status_version += 1
        if error & 0x7F:
            raise CommError(f"{self.describe(motor_id)} refused {what}: {describe_status_error(error)}",
                            motor_id=motor_id, attempted=what)
        if error & ALERT_BIT and not alert_ok:
            bits = known_bits
            if bits is None:
                bits = self.read_item(motor_id, HARDWARE_ERROR_STATUS, 1, alert_ok=True)
            self.set_health(motor_id, error_bits=bits)
            raise HardwareAlertError(
                f"{self.describe(motor_id)} reports a hardware error during {what}: "
                f"{describe_hardware_error(bits)} (Hardware Error Status 0x{bits:02X}); reboot the motor",
                motor_id=motor_id, bits=bits, attempted=what,
            )

    def ping(self, motor_id: int, *, alert_ok: bool = True) -> int:
        """Model Number of one motor. MotorTimeoutError if it does not answer."""
        return self.exchange(motor_id, "ping", lambda: self.ph.ping(self.port, motor_id), alert_ok=alert_ok)

    def read_item(self, motor_id: int, address: int, size: int, *, signed: bool = False,
                  alert_ok: bool = False) -> int:
        """Read one register (1, 2 or 4 bytes, little endian)."""
        what = f"read of address {address}"

        def call() -> tuple[bytes, int, int]:
            data, result, error = self.ph.readTxRx(self.port, motor_id, address, size)
            if result == COMM_SUCCESS and len(data) != size:
                result = COMM_RX_CORRUPT
            return bytes(data), result, error

        data = self.exchange(motor_id, what, call, alert_ok=alert_ok)
        return int.from_bytes(data, "little", signed=signed)

    def write_item(self, motor_id: int, address: int, size: int, value: int, *, signed: bool = False,
                   alert_ok: bool = False) -> None:
        """Write one register and check the servo's answer."""
        data = list(int(value).to_bytes(size, "little", signed=signed))
        what = f"write of {value} to address {address}"

        def call() -> tuple[None, int, int]:
            result, error = self.ph.writeTxRx(self.port, motor_id, address, size, data)
            return None, result, error

        self.exchange(motor_id, what, call, alert_ok=alert_ok)

    def item(self, motor_id: int, name: str) -> tuple[int, int, bool]:
        """(address, size, signed) of a named control-table item of a motor's model."""
        it = self.motors[motor_id].item(name)
        return it.address, it.size, it.signed

    def read_named(self, motor_id: int, name: str, *, alert_ok: bool = False) -> int:
        """Read a control-table item by name, at its model's address, size and sign."""
        address, size, signed = self.item(motor_id, name)
        return self.read_item(motor_id, address, size, signed=signed, alert_ok=alert_ok)

    def write_named(self, motor_id: int, name: str, value: int, *, alert_ok: bool = False) -> None:
        """Write a control-table item by name, at its model's address, size and sign."""
        address, size, signed = self.item(motor_id, name)
        self.write_item(motor_id, address, size, value, signed=signed, alert_ok=alert_ok)

    # --- broadcast ---------------------------------------------------------------------------------
    def sync_write(self, address: int, size: int, values: Mapping[int, int], *, signed: bool = False) -> None:
        """One Sync Write of the same register to several motors (no replies)."""
        group = sdk.GroupSyncWrite(self.port, self.ph, address, size)
        for mid, v in values.items():
            group.addParam(mid, list(int(v).to_bytes(size, "little", signed=signed)))
        self.send(group, f"sync write of address {address}")

    def send(self, group: sdk.GroupSyncWrite, what: str) -> None:
        """Send a prepared Sync Write (no replies); PortLostError if it did not go out."""
        self._begin()
        try:
            result = group.txPacket()
        except PortLostError as exc:
            raise self._lost(exc) from None
        if result != COMM_SUCCESS:
            raise PortLostError(f"{self.device}: {what} was not sent: {self.ph.getTxRxResult(result)}",
                                attempted=what)

    def broadcast_ping(self) -> list[ScanEntry]:
        """Every motor that answers a broadcast ping, by ID."""
        self._begin()
        try:
            found, result = self.ph.broadcastPing(self.port)
        except PortLostError as exc:
            raise self._lost(exc) from None
        if result not in (COMM_SUCCESS, COMM_RX_TIMEOUT):
            raise CommError(f"{self.device}: broadcast ping failed: {self.ph.getTxRxResult(result)}",
                            attempted="broadcast ping")
        return [ScanEntry(mid, model, fw) for mid, (model, fw) in sorted(found.items())]

    # --- status bookkeeping ------------------------------------------------------------------------
    def set_health(self, motor_id: int, **changes: Unpack[_HealthChanges]) -> None:
        """Update one motor's :attr:`health`; bumps :attr:`status_version` only on a change."""
        old = self.health.get(motor_id, MotorHealth())
        new = replace(old, **changes)
        if new != old:
            self.health[motor_id] = new
            self.status_version += 1
