"""DynamixelBus: the robot's servo bus, on dynamixel-sdk, with typed errors and no stale data.

One bus holds motors of several models. Motors are grouped by model: per control cycle there is one
Sync Write of Goal Position (116, 4 bytes, the same address on every model, so one packet for all),
and one read of 126..135 (load or current, velocity, position) per model group: a Sync Read for the
2XL430s, a Fast Sync Read for XC330s whose firmware has it. Every status packet's error byte is
checked (the SDK's GroupSyncRead drops it): an alert bit becomes :class:`HardwareAlertError` with the
decoded Hardware Error Status, any other error a :class:`CommError`. A failed exchange is retried a
bounded number of times, then raised as a typed error naming the motor.

The slow-rate health reads rotate over Hardware Error Status (70), voltage + temperature (144..146)
and Bus Watchdog (98): a fired watchdog (98 reads -1) is the one failure no status packet shows, since
the goal Sync Writes it refuses get no reply. :meth:`DynamixelBus.check_watchdog` turns it into
:class:`BusWatchdogError`; :meth:`DynamixelBus.set_watchdog` re-arms it.

Only the thread that owns the bus may call it (the SDK's port is not thread-safe).
"""

from __future__ import annotations

import time
from collections.abc import Callable, Iterable, Mapping, Sequence
from dataclasses import dataclass, replace
from typing import Literal, TypeVar, get_args

import dynamixel_sdk as sdk
from dynamixel_sdk.robotis_def import (
    BROADCAST_ID,
    COMM_RX_CORRUPT,
    COMM_RX_TIMEOUT,
    COMM_SUCCESS,
    COMM_TX_FAIL,
)

from hardware.control_table import (
    LOAD_OR_CURRENT_ADDRESS,
    MODELS_BY_NUMBER,
    MotorModel,
    OperatingMode,
    describe_hardware_error,
    watchdog_units,
)
from hardware.errors import (
    BusWatchdogError,
    CommError,
    HardwareAlertError,
    HardwareError,
    ModelMismatchError,
    MotorTimeoutError,
    PortLostError,
)
from hardware.port import DEFAULT_MARGIN_S, BlockingPortHandler, StuffingPacketHandler
from hardware.protocol import ALERT_BIT, describe_status_error


def _shared_address(name: str) -> int:
    """Address of a control-table item that every known model has at the same place, so one Sync Write
    or Sync Read reaches a mixed bus. The control tables are the one source of the number."""
    addresses = {m.item(name).address for m in MODELS_BY_NUMBER.values()}
    if len(addresses) != 1:
        raise RuntimeError(f"control table item {name} sits at different addresses {sorted(addresses)}")
    return addresses.pop()


TORQUE_ENABLE = _shared_address("Torque_Enable")
STATUS_RETURN_LEVEL = _shared_address("Status_Return_Level")
HARDWARE_ERROR_STATUS = _shared_address("Hardware_Error_Status")
BUS_WATCHDOG = _shared_address("Bus_Watchdog")
GOAL_POSITION = _shared_address("Goal_Position")
PRESENT_INPUT_VOLTAGE = _shared_address("Present_Input_Voltage")
"""First of the voltage (2 bytes) + temperature (1 byte) health block, 144..146."""

_HEALTH_BLOCKS = ((HARDWARE_ERROR_STATUS, 1), (PRESENT_INPUT_VOLTAGE, 3), (BUS_WATCHDOG, 1))
"""(address, length) of the slow-rate reads :meth:`DynamixelBus.health_step` rotates over."""

STATE_ADDRESS = LOAD_OR_CURRENT_ADDRESS
"""First address of the per-cycle state block: 126 load/current, 128 velocity, 132 position."""
STATE_LENGTH = 10
"""Bytes in the state block 126..135."""

DRAIN_QUIET_MAX_MS = 10.0
"""After a failed exchange, bytes are dropped until the line has been quiet this long (or the margin)."""

_T = TypeVar("_T")
FastSyncRead = Literal["auto", "on", "off"]


@dataclass(frozen=True)
class MotorSample:
    """One motor's state block (126..135) from one read, raw register units."""

    load: int
    """Present Load (0.1 %, 2XL430) or Present Current (1 mA, XC330), signed."""
    velocity: int
    """Present Velocity, 0.229 rev/min units, signed."""
    position: int
    """Present Position, ticks (multi-turn in extended position mode)."""


@dataclass(frozen=True)
class MotorHealth:
    """Slow-rate status of one motor, as last read."""

    error_bits: int | None = None
    """Hardware Error Status (70); None until read."""
    voltage_v: float | None = None
    """Present Input Voltage (144), volts."""
    temperature_c: float | None = None
    """Present Temperature (146), degrees Celsius."""
    watchdog: int | None = None
    """Bus Watchdog (98), signed 20 ms units: 0 off, -1 fired (the motor ignores goals); None until read."""


@dataclass(frozen=True)
class ScanEntry:
    """One motor that answered a broadcast ping."""

    motor_id: int
    model_number: int
    firmware: int

    @property
    def model_name(self) -> str:
        model = MODELS_BY_NUMBER.get(self.model_number)
        return model.name if model else "unknown"


class _CheckedSyncRead(sdk.GroupSyncRead):
    """GroupSyncRead that keeps each servo's error byte and which servo failed.

    The stock ``rxPacket`` and ``fastSyncReadRxPacket`` discard the error byte of every status, so a
    servo's alert bit would never be seen; they also leave earlier servos' data in place when a later
    one fails. Here a failure clears all data, and ``failed_id`` names the servo that did not answer.
    """

    def __init__(self, port: BlockingPortHandler, ph: StuffingPacketHandler, address: int, length: int,
                 ids: Sequence[int]) -> None:
        super().__init__(port, ph, address, length)
        for i in ids:
            self.addParam(i)
        self.ids = tuple(ids)
        self.errors: dict[int, int] = {}
        """Error byte of each servo's status, from the last successful read."""
        self.failed_id: int | None = None
        """The first servo whose status was missing or unusable in the last read."""

    def _reset(self) -> None:
        self.last_result = False
        self.errors = {}
        self.failed_id = None

    def rxPacket(self) -> int:
        self._reset()
        result = COMM_TX_FAIL
        for dxl_id in self.ids:
            data, result, error = self.ph.readRx(self.port, dxl_id, self.data_length)
            if result == COMM_SUCCESS and len(data) != self.data_length:
                result = COMM_RX_CORRUPT
            if result != COMM_SUCCESS:
                self.failed_id = dxl_id
                return result
            self.data_dict[dxl_id] = data
            self.errors[dxl_id] = error
        self.last_result = True
        return result

    def fastSyncReadRxPacket(self) -> int:
        self._reset()
        seg = self.data_length + 4  # error, ID, data, CRC
        raw, result, _ = self.ph.fastSyncReadRx(self.port, BROADCAST_ID, seg * len(self.ids))
        if result != COMM_SUCCESS:
            return result
        if len(raw) != seg * len(self.ids):
            return COMM_RX_CORRUPT
        for k, expected in enumerate(self.ids):
            chunk = raw[k * seg : (k + 1) * seg]
            if chunk[1] != expected:
                # Someone's segment is missing; the bus pings the group to find out who.
                return COMM_RX_CORRUPT
            self.errors[expected] = chunk[0]
            self.data_dict[expected] = chunk[2 : 2 + self.data_length]
        self.last_result = True
        return COMM_SUCCESS

    def block(self, dxl_id: int) -> bytes:
        """The raw bytes last read for one servo."""
        return bytes(self.data_dict[dxl_id])


@dataclass
class _Group:
    """Motors of one model, read together."""

    model: MotorModel
    ids: tuple[int, ...]
    fast: bool
    state: _CheckedSyncRead


class DynamixelBus:
    """A Protocol 2.0 bus of known motors behind one serial port."""

    def __init__(
        self,
        *,
        device: str,
        baud: int,
        motors: Mapping[int, MotorModel] | None = None,
        labels: Mapping[int, str] | None = None,
        margin_s: float = DEFAULT_MARGIN_S,
        retries: int = 1,
        fast_sync_read: FastSyncRead = "auto",
        watchdog_ms: int = 200,
    ) -> None:
        if not 0 <= retries <= 5:
            raise ValueError(f"retries: must be in 0..5, got {retries}")
        watchdog_units(watchdog_ms)
        if fast_sync_read not in get_args(FastSyncRead):
            choices = get_args(FastSyncRead)
            raise ValueError(f"fast_sync_read: must be one of {choices}, got {fast_sync_read!r}")
        self.device = device
        self.baud = baud
        self.motors = dict(motors or {})
        """Motor ID -> expected model (empty for a bus that only scans)."""
        self.labels = dict(labels or {})
        """Motor ID -> what it drives, for error messages (e.g. "joint 2 left cable")."""
        self.retries = retries
        self.fast_sync_read: FastSyncRead = fast_sync_read
        self.watchdog_ms = watchdog_ms
        self._armed_ms = watchdog_ms  # the last non-zero watchdog armed: what a fired one was set to
        self.port = BlockingPortHandler(device, margin_s=margin_s)
        self.ph = StuffingPacketHandler()
        self.firmware: dict[int, int] = {}
        """Firmware Version (6) per motor, read by :meth:`check_models`."""
        self.health: dict[int, MotorHealth] = {i: MotorHealth() for i in self.motors}
        """Latest slow-rate status per motor."""
        self.alerts: dict[int, bool] = dict.fromkeys(self.motors, False)
        """Alert bit of each motor's last status packet."""
        self._groups: list[_Group] = []
        self._goal: sdk.GroupSyncWrite | None = None
        self._health_reads: list[tuple[_Group, _CheckedSyncRead]] = []
        self._health_next = 0
        self._item_reads: dict[tuple[int, int, tuple[int, ...]], _CheckedSyncRead] = {}
        self._failed_timeout_ms = 0.0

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
        self.port.is_using = False

    def _lost(self, exc: PortLostError) -> PortLostError:
        self.close()
        return exc

    def _drain(self) -> None:
        """After a failed exchange, let late replies arrive and drop them, so they cannot pass for fresh."""
        quiet_ms = min(self.port.extra_latency_ms(), DRAIN_QUIET_MAX_MS)
        self.port.setPacketTimeoutMillis(quiet_ms)
        while self.port.readPort(4096):
            self.port.setPacketTimeoutMillis(quiet_ms)
        self.port.clearPort()

    @property
    def last_failed_timeout_ms(self) -> float:
        """The deadline of the last exchange that failed, ms (what a timeout error reports)."""
        return self._failed_timeout_ms

    # --- single-motor exchanges --------------------------------------------------------------------
    def _exchange(self, motor_id: int, what: str, call: Callable[[], tuple[_T, int, int]], *,
                  alert_ok: bool = False) -> _T:
        result = COMM_RX_TIMEOUT
        for _attempt in range(self.retries + 1):
            self._begin()
            try:
                value, result, error = call()
            except PortLostError as exc:
                raise self._lost(exc) from None
            if result == COMM_SUCCESS:
                self._check_error(motor_id, error, what, alert_ok=alert_ok)
                return value
            self._failed_timeout_ms = self.port.last_timeout_ms
            self._drain()
        raise self._failure(motor_id, result, what)

    def _failure(self, motor_id: int, result: int, what: str) -> HardwareError:
        attempts = self.retries + 1
        if result == COMM_RX_TIMEOUT:
            return MotorTimeoutError(
                f"{self.describe(motor_id)} did not answer {what} within {self._failed_timeout_ms:.1f} ms "
                f"({attempts} attempt{'s' if attempts > 1 else ''})",
                motor_id=motor_id, attempted=what,
            )
        reason = self.ph.getTxRxResult(result) or f"result {result}"
        return CommError(f"{self.describe(motor_id)}: {what} failed after {attempts} attempt(s): {reason}",
                         motor_id=motor_id, attempted=what)

    def _check_error(self, motor_id: int, error: int, what: str, *, alert_ok: bool = False,
                     known_bits: int | None = None) -> None:
        self.alerts[motor_id] = bool(error & ALERT_BIT)
        if error & 0x7F:
            raise CommError(f"{self.describe(motor_id)} refused {what}: {describe_status_error(error)}",
                            motor_id=motor_id, attempted=what)
        if error & ALERT_BIT and not alert_ok:
            bits = known_bits
            if bits is None:
                bits = self.read_item(motor_id, HARDWARE_ERROR_STATUS, 1, alert_ok=True)
            self._set_health(motor_id, error_bits=bits)
            raise HardwareAlertError(
                f"{self.describe(motor_id)} reports a hardware error during {what}: "
                f"{describe_hardware_error(bits)} (Hardware Error Status 0x{bits:02X}); reboot the motor",
                motor_id=motor_id, bits=bits, attempted=what,
            )

    def ping(self, motor_id: int, *, alert_ok: bool = True) -> int:
        """Model Number of one motor. MotorTimeoutError if it does not answer."""
        return self._exchange(motor_id, "ping", lambda: self.ph.ping(self.port, motor_id), alert_ok=alert_ok)

    def read_item(self, motor_id: int, address: int, size: int, *, signed: bool = False,
                  alert_ok: bool = False) -> int:
        """Read one register (1, 2 or 4 bytes, little endian)."""
        what = f"read of address {address}"

        def call() -> tuple[bytes, int, int]:
            data, result, error = self.ph.readTxRx(self.port, motor_id, address, size)
            if result == COMM_SUCCESS and len(data) != size:
                result = COMM_RX_CORRUPT
            return bytes(data), result, error

        data = self._exchange(motor_id, what, call, alert_ok=alert_ok)
        return int.from_bytes(data, "little", signed=signed)

    def write_item(self, motor_id: int, address: int, size: int, value: int, *, signed: bool = False,
                   alert_ok: bool = False) -> None:
        """Write one register and check the servo's answer."""
        data = list(int(value).to_bytes(size, "little", signed=signed))
        what = f"write of {value} to address {address}"

        def call() -> tuple[None, int, int]:
            result, error = self.ph.writeTxRx(self.port, motor_id, address, size, data)
            return None, result, error

        self._exchange(motor_id, what, call, alert_ok=alert_ok)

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
        self._send(group, f"sync write of address {address}")

    def _send(self, group: sdk.GroupSyncWrite, what: str) -> None:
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

    # --- setup -------------------------------------------------------------------------------------
    def check_models(self) -> None:
        """Ping every expected ID and compare its Model Number; read its firmware."""
        for mid, model in self.motors.items():
            found = self.ping(mid)
            if found != model.number:
                found_model = MODELS_BY_NUMBER.get(found)
                raise ModelMismatchError(
                    f"motor {mid}{' (' + self.labels[mid] + ')' if mid in self.labels else ''}: expected "
                    f"{model.name} (model {model.number}), found "
                    f"{found_model.name if found_model else 'unknown model'} (model {found})",
                    motor_id=mid, expected=model.number, found=found,
                )
            self.firmware[mid] = self.read_named(mid, "Firmware_Version", alert_ok=True)
        self._build_groups()

    def _build_groups(self) -> None:
        by_model: dict[int, list[int]] = {}
        for mid, model in self.motors.items():
            by_model.setdefault(model.number, []).append(mid)
        self._groups = []
        self._health_reads = []
        for number, ids in by_model.items():
            model = MODELS_BY_NUMBER[number]
            capable = all(model.supports_fast_sync_read_at(self.firmware.get(i, 0)) for i in ids)
            if self.fast_sync_read == "on" and not capable:
                raise CommError(
                    f"bus.fast_sync_read is 'on' but {model.name} motors {ids} have firmware "
                    f"{[self.firmware.get(i) for i in ids]} (Fast Sync Read needs "
                    f"{model.fast_sync_read_min_firmware or 'a model that has it'})",
                    attempted="configure fast sync read",
                )
            fast = capable and self.fast_sync_read != "off"
            ids_t = tuple(sorted(ids))
            state = _CheckedSyncRead(self.port, self.ph, STATE_ADDRESS, STATE_LENGTH, ids_t)
            group = _Group(model, ids_t, fast, state)
            self._groups.append(group)
            for address, length in _HEALTH_BLOCKS:
                reader = _CheckedSyncRead(self.port, self.ph, address, length, ids_t)
                self._health_reads.append((group, reader))
        self._goal = sdk.GroupSyncWrite(self.port, self.ph, GOAL_POSITION, 4)
        for mid in self.motors:
            self._goal.addParam(mid, [0, 0, 0, 0])

    @property
    def groups(self) -> list[tuple[str, tuple[int, ...], bool]]:
        """(model name, IDs, uses Fast Sync Read) per read group."""
        return [(g.model.name, g.ids, g.fast) for g in self._groups]

    def configure(self) -> None:
        """Torque off, watchdog off, replies on, Return Delay Time 0, extended position mode.

        EEPROM items are only written when they differ (EEPROM has limited write cycles).
        """
        ids = list(self.motors)
        self.sync_write(TORQUE_ENABLE, 1, dict.fromkeys(ids, 0))
        self.sync_write(BUS_WATCHDOG, 1, dict.fromkeys(ids, 0))
        self.sync_write(STATUS_RETURN_LEVEL, 1, dict.fromkeys(ids, 2))  # 2: answer every instruction
        for mid in ids:
            self.configure_motor(mid)

    def configure_motor(self, motor_id: int) -> None:
        """Return Delay Time 0 and extended position mode on one motor (torque must be off)."""
        if self.read_named(motor_id, "Return_Delay_Time", alert_ok=True) != 0:
            self.write_named(motor_id, "Return_Delay_Time", 0, alert_ok=True)
        if self.read_named(motor_id, "Operating_Mode", alert_ok=True) != OperatingMode.EXTENDED_POSITION:
            self.write_named(motor_id, "Operating_Mode", OperatingMode.EXTENDED_POSITION, alert_ok=True)

    def torque_on(self, ids: Iterable[int]) -> None:
        """Hold present position, then torque on one by one (a motor in hardware error refuses)."""
        ids = list(ids)
        state = self.read_state()
        self.write_goals({mid: state[mid].position for mid in ids})
        for mid in ids:
            self.write_named(mid, "Torque_Enable", 1)

    def torque_off(self, ids: Iterable[int]) -> None:
        """Torque off at once: one Sync Write, no replies to wait for."""
        self.sync_write(TORQUE_ENABLE, 1, dict.fromkeys(ids, 0))

    def check_torque_off(self, ids: Iterable[int]) -> None:
        """Read Torque Enable back; CommError naming any motor that still holds torque."""
        still = sorted(mid for mid, v in self.sync_read_values(TORQUE_ENABLE, 1, ids).items() if v)
        if still:
            raise CommError(f"{self.describe(still[0])} still has torque on (motors {still})",
                            motor_id=still[0], attempted="torque off")

    def set_watchdog(self, ms: int | None = None) -> None:
        """Bus Watchdog (98) on every motor; 0 turns it off. Writes 0 first: a fired watchdog (-1)
        only clears on 0, and only then accepts goals and a new value (re-arm)."""
        ms = self.watchdog_ms if ms is None else ms
        units = watchdog_units(ms, field="ms")
        self.sync_write(BUS_WATCHDOG, 1, dict.fromkeys(self.motors, 0))
        if units:
            self.sync_write(BUS_WATCHDOG, 1, dict.fromkeys(self.motors, units))
        self._armed_ms = ms or self._armed_ms
        for mid in self.motors:
            self._set_health(mid, watchdog=units)

    def check_watchdog(self) -> None:
        """BusWatchdogError if the health reads found a fired Bus Watchdog (98 = -1) on any motor.

        Only one group's 98 is read per rotation step, so on a hit every motor's 98 is read now and
        the error lists them all. Costs nothing (no transaction) while no watchdog has fired.
        """
        if not any(h.watchdog == -1 for h in self.health.values()):
            return
        for mid, raw in self.sync_read_values(BUS_WATCHDOG, 1, self.motors).items():
            self._set_health(mid, watchdog=raw - 256 if raw >= 128 else raw)
        tripped = tuple(sorted(mid for mid, h in self.health.items() if h.watchdog == -1))
        if not tripped:
            return
        first = tripped[0]
        ms = self._armed_ms
        units = watchdog_units(ms)
        raise BusWatchdogError(
            f"{self.describe(first)}: Bus Watchdog fired: the host sent nothing for longer than the "
            f"watchdog ({units} x 20 ms = {ms} ms), so the motor stopped following goal "
            f"positions (watchdog fired on motors {list(tripped)}); reset to re-arm it",
            motor_id=first, tripped=tripped, watchdog_ms=ms,
            attempted="Bus Watchdog check (98)",
        )

    def reboot(self, motor_id: int, *, wait_s: float = 2.0) -> None:
        """Reboot one motor (clears a latched hardware error) and wait until it answers again."""
        self._exchange(motor_id, "reboot", lambda: (None, *self.ph.reboot(self.port, motor_id)),
                       alert_ok=True)
        deadline = time.monotonic() + wait_s
        while True:
            try:
                self.ping(motor_id)
                return
            except MotorTimeoutError:
                if time.monotonic() > deadline:
                    raise

    def clear_multi_turn(self, motor_id: int) -> None:
        """Reset Present Position to within one turn (the motor must be stopped)."""
        self._exchange(motor_id, "clear multi-turn",
                       lambda: (None, *self.ph.clearMultiTurn(self.port, motor_id)), alert_ok=True)

    # --- the control cycle -------------------------------------------------------------------------
    def write_goals(self, goals: Mapping[int, int]) -> None:
        """Goal Position (ticks) for any of the bus's motors, in one Sync Write."""
        group = self._goal
        if group is None:
            raise PortLostError(f"{self.device}: bus not set up (call check_models first)",
                                attempted="write goals")
        # Checked in full before the group is touched: a bad goal changes nothing.
        params: dict[int, list[int]] = {}
        for mid, ticks in goals.items():
            if mid not in self.motors:
                raise ValueError(f"goal for motor {mid}, which is not on this bus {sorted(self.motors)}")
            try:
                params[mid] = list(self.motors[mid].item("Goal_Position").to_bytes(int(ticks)))
            except ValueError as exc:
                raise ValueError(f"{self.describe(mid)}: {exc}") from None
        # Rebuild the parameter list so only the motors given here are written.
        group.clearParam()
        for mid, data in params.items():
            group.addParam(mid, data)
        group.is_param_changed = True
        self._send(group, "sync write of Goal Position")

    def _read_group(self, group: _Group, reader: _CheckedSyncRead, what: str,
                    known_bits: Callable[[int], int] | None = None, *, alert_ok: bool = False) -> None:
        result = COMM_RX_TIMEOUT
        for _attempt in range(self.retries + 1):
            self._begin()
            try:
                result = reader.fastSyncRead() if group.fast else reader.txRxPacket()
            except PortLostError as exc:
                raise self._lost(exc) from None
            if result == COMM_SUCCESS:
                break
            self._failed_timeout_ms = self.port.last_timeout_ms
            self._drain()
        else:
            failed = reader.failed_id
            if failed is None:
                # A fast status is one packet for the whole group: the silent motor broke it.
                group_timeout = self._failed_timeout_ms
                failed = self._find_silent(group.ids)
                self._failed_timeout_ms = group_timeout
                if failed is not None:
                    result = COMM_RX_TIMEOUT
            if failed is None:
                reason = self.ph.getTxRxResult(result)
                raise CommError(
                    f"{group.model.name} group {list(group.ids)}: {what} failed after {self.retries + 1} "
                    f"attempt(s): {reason}; every motor answers a ping", attempted=what,
                )
            raise self._failure(failed, result, what)
        for mid in group.ids:
            self._check_error(mid, reader.errors[mid], what, alert_ok=alert_ok,
                              known_bits=known_bits(mid) if known_bits else None)

    def _find_silent(self, ids: Iterable[int]) -> int | None:
        for mid in ids:
            try:
                self.ping(mid)
            except MotorTimeoutError:
                return mid
        return None

    def read_state(self) -> dict[int, MotorSample]:
        """Load/current, velocity and position of every motor: one transaction per model group."""
        if not self._groups:
            raise PortLostError(f"{self.device}: bus not set up (call check_models first)", attempted="read")
        out: dict[int, MotorSample] = {}
        for group in self._groups:
            reader = group.state
            self._read_group(group, reader, f"{'fast ' if group.fast else ''}sync read of 126..135")
            for mid in group.ids:
                b = reader.block(mid)
                out[mid] = MotorSample(
                    load=int.from_bytes(b[0:2], "little", signed=True),
                    velocity=int.from_bytes(b[2:6], "little", signed=True),
                    position=int.from_bytes(b[6:10], "little", signed=True),
                )
        return out

    def sync_read_values(self, address: int, size: int, ids: Iterable[int]) -> dict[int, int]:
        """One register of several motors, one Sync Read per model group (unsigned little endian)."""
        wanted = set(ids)
        out: dict[int, int] = {}
        for group in self._groups:
            gids = tuple(i for i in group.ids if i in wanted)
            if not gids:
                continue
            key = (address, size, gids)
            reader = self._item_reads.get(key)
            if reader is None:
                reader = self._item_reads[key] = _CheckedSyncRead(self.port, self.ph, address, size, gids)
            probe = _Group(group.model, gids, group.fast, reader)
            self._read_group(probe, reader, f"sync read of address {address}", alert_ok=True)
            out.update({mid: int.from_bytes(reader.block(mid), "little") for mid in gids})
        return out

    def health_step(self) -> None:
        """One slow-rate transaction, rotating over (group x {error status, voltage+temperature,
        Bus Watchdog})."""
        if not self._health_reads:
            return
        group, reader = self._health_reads[self._health_next % len(self._health_reads)]
        self._health_next += 1
        if reader.start_address == HARDWARE_ERROR_STATUS:
            self._read_group(group, reader, "sync read of Hardware Error Status (70)",
                             known_bits=lambda mid: reader.block(mid)[0])
            for mid in group.ids:
                self._set_health(mid, error_bits=reader.block(mid)[0])
        elif reader.start_address == BUS_WATCHDOG:
            self._read_group(group, reader, "sync read of Bus Watchdog (98)")
            for mid in group.ids:
                self._set_health(mid, watchdog=int.from_bytes(reader.block(mid)[0:1], "little", signed=True))
        else:
            self._read_group(group, reader, "sync read of voltage and temperature (144..146)")
            for mid in group.ids:
                b = reader.block(mid)
                self._set_health(mid, voltage_v=int.from_bytes(b[0:2], "little") / 10.0,
                                 temperature_c=float(b[2]))

    def read_health(self) -> dict[int, MotorHealth]:
        """Every slow-rate item of every motor now (one full rotation)."""
        for _ in range(len(self._health_reads)):
            self.health_step()
        return dict(self.health)

    def _set_health(self, motor_id: int, **changes: float | int | None) -> None:
        self.health[motor_id] = replace(self.health.get(motor_id, MotorHealth()), **changes)
