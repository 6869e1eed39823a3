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

The bus is a composition of parts, each owning one thing: :class:`~hardware.bus_link.BusLink` (the
port and packet handler, retries, error-byte checks, the motor status the replies report),
:class:`~hardware.bus_sync.SyncGroups` (the per-cycle goal write and state reads per model group, on the
group classes of :mod:`hardware.bus_groups`), :class:`~hardware.bus_health.BusHealth` (the slow-rate
health reads and the Bus Watchdog) and :class:`~hardware.bus_maintenance.BusMaintenance` (model check,
configure, torque, reboot, clear multi-turn). :class:`DynamixelBus` holds them and is all its callers
see. Addresses and records are in :mod:`hardware.bus_types`.
"""

from __future__ import annotations

from collections.abc import Callable, Iterable, Mapping

from hardware.bus_health import BusHealth
from hardware.bus_link import DRAIN_QUIET_MAX_MS, BusLink
from hardware.bus_maintenance import BusMaintenance
from hardware.bus_sync import SyncGroups
from hardware.bus_types import (
    BUS_WATCHDOG,
    GOAL_POSITION,
    HARDWARE_ERROR_STATUS,
    PRESENT_INPUT_VOLTAGE,
    STATE_ADDRESS,
    STATE_LENGTH,
    STATUS_RETURN_LEVEL,
    TORQUE_ENABLE,
    FastSyncRead,
    MotorHealth,
    MotorSample,
    ScanEntry,
)
from hardware.control_table import MotorModel
from hardware.port import DEFAULT_MARGIN_S, BlockingPortHandler, StuffingPacketHandler

__all__ = [
    "BUS_WATCHDOG",
    "DRAIN_QUIET_MAX_MS",
    "GOAL_POSITION",
    "HARDWARE_ERROR_STATUS",
    "PRESENT_INPUT_VOLTAGE",
    "STATE_ADDRESS",
    "STATE_LENGTH",
    "STATUS_RETURN_LEVEL",
    "TORQUE_ENABLE",
    "DynamixelBus",
    "FastSyncRead",
    "MotorHealth",
    "MotorSample",
    "ScanEntry",
]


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
        self.link = BusLink(device=device, baud=baud, motors=motors, labels=labels, margin_s=margin_s,
                            retries=retries)
        self.sync = SyncGroups(self.link, fast_sync_read=fast_sync_read)
        self.monitor = BusHealth(self.link, self.sync, watchdog_ms=watchdog_ms)
        self.maintenance = BusMaintenance(self.link, self.sync)
        self.firmware: dict[int, int] = {}
        """Firmware Version (6) per motor, read by :meth:`check_models`."""

    # --- what the link holds -----------------------------------------------------------------------
    @property
    def device(self) -> str:
        return self.link.device

    @property
    def baud(self) -> int:
        return self.link.baud

    @property
    def port(self) -> BlockingPortHandler:
        """The serial port (replaceable before :meth:`check_models`: the groups are built on it)."""
        return self.link.port

    @port.setter
    def port(self, port: BlockingPortHandler) -> None:
        self.link.port = port

    @property
    def ph(self) -> StuffingPacketHandler:
        return self.link.ph

    @property
    def motors(self) -> dict[int, MotorModel]:
        """Motor ID -> expected model (empty for a bus that only scans)."""
        return self.link.motors

    @motors.setter
    def motors(self, motors: dict[int, MotorModel]) -> None:
        self.link.motors = motors

    @property
    def labels(self) -> dict[int, str]:
        """Motor ID -> what it drives, for error messages."""
        return self.link.labels

    @property
    def retries(self) -> int:
        return self.link.retries

    @retries.setter
    def retries(self, retries: int) -> None:
        self.link.retries = retries

    @property
    def health(self) -> dict[int, MotorHealth]:
        """Latest slow-rate status per motor."""
        return self.link.health

    @property
    def alerts(self) -> dict[int, bool]:
        """Alert bit of each motor's last status packet."""
        return self.link.alerts

    @property
    def status_version(self) -> int:
        """Bumped whenever :attr:`health` or an alert bit changes, so readers can cache what they derive."""
        return self.link.status_version

    @property
    def last_failed_timeout_ms(self) -> float:
        """The deadline of the last exchange that failed, ms (what a timeout error reports)."""
        return self.link.last_failed_timeout_ms

    @property
    def is_open(self) -> bool:
        """True while the serial port is open."""
        return self.link.is_open

    @property
    def fast_sync_read(self) -> FastSyncRead:
        return self.sync.fast_sync_read

    @property
    def groups(self) -> list[tuple[str, tuple[int, ...], bool]]:
        """(model name, IDs, uses Fast Sync Read) per read group."""
        return self.sync.groups

    @property
    def watchdog_ms(self) -> int:
        return self.monitor.watchdog_ms

    def describe(self, motor_id: int) -> str:
        """How errors name a motor: ``motor 5 (2XL430-W250, joint 2 left cable)``."""
        return self.link.describe(motor_id)

    # --- port and single-motor exchanges (the link) ------------------------------------------------
    def open(self) -> None:
        """Open the port at the bus baud rate. Raises PortLostError with a one-line reason."""
        self.link.open()

    def close(self) -> None:
        """Close the port (safe to call twice)."""
        self.link.close()

    def ping(self, motor_id: int, *, alert_ok: bool = True) -> int:
        """Model Number of one motor. MotorTimeoutError if it does not answer."""
        return self.link.ping(motor_id, alert_ok=alert_ok)

    def read_item(self, motor_id: int, address: int, size: int, *, signed: bool = False,
                  alert_ok: bool = False) -> int:
        """Read one register (1, 2 or 4 bytes, little endian)."""
        return self.link.read_item(motor_id, address, size, signed=signed, alert_ok=alert_ok)

    def write_item(self, motor_id: int, address: int, size: int, value: int, *, signed: bool = False,
                   alert_ok: bool = False) -> None:
        """Write one register and check the servo's answer."""
        self.link.write_item(motor_id, address, size, value, signed=signed, alert_ok=alert_ok)

    def item(self, motor_id: int, name: str) -> tuple[int, int, bool]:
        """(address, size, signed) of a named control-table item of a motor's model."""
        return self.link.item(motor_id, name)

    def read_named(self, motor_id: int, name: str, *, alert_ok: bool = False) -> int:
        """Read a control-table item by name, at its model's address, size and sign."""
        return self.link.read_named(motor_id, name, alert_ok=alert_ok)

    def write_named(self, motor_id: int, name: str, value: int, *, alert_ok: bool = False) -> None:
        """Write a control-table item by name, at its model's address, size and sign."""
        self.link.write_named(motor_id, name, value, alert_ok=alert_ok)

    def sync_write(self, address: int, size: int, values: Mapping[int, int], *, signed: bool = False) -> None:
        """One Sync Write of the same register to several motors (no replies)."""
        self.link.sync_write(address, size, values, signed=signed)

    def broadcast_ping(self) -> list[ScanEntry]:
        """Every motor that answers a broadcast ping, by ID."""
        return self.link.broadcast_ping()

    # --- the control cycle (the sync groups) -------------------------------------------------------
    def write_goals(self, goals: Mapping[int, int]) -> None:
        """Goal Position (ticks) for any of the bus's motors, in one Sync Write."""
        self.sync.write_goals(goals)

    def read_state(self, *, between: Callable[[], None] | None = None) -> dict[int, MotorSample]:
        """Load/current, velocity and position of every motor: one transaction per model group
        (``between`` runs between them: see :meth:`hardware.bus_sync.SyncGroups.read_state`)."""
        return self.sync.read_state(between=between)

    def sync_read_values(self, address: int, size: int, ids: Iterable[int]) -> dict[int, int]:
        """One register of several motors, one Sync Read per model group (unsigned little endian)."""
        return self.sync.sync_read_values(address, size, ids)

    # --- health and the watchdog -------------------------------------------------------------------
    def health_step(self) -> None:
        """One slow-rate health transaction (rotating over groups and items)."""
        self.monitor.health_step()

    def read_health(self) -> dict[int, MotorHealth]:
        """Every slow-rate item of every motor now (one full rotation)."""
        return self.monitor.read_health()

    def set_watchdog(self, ms: int | None = None) -> None:
        """Bus Watchdog (98) on every motor (default :attr:`watchdog_ms`); 0 turns it off."""
        self.monitor.set_watchdog(ms)

    def check_watchdog(self, *, read_now: bool = False) -> None:
        """BusWatchdogError if a Bus Watchdog has fired (see :meth:`BusHealth.check_watchdog`)."""
        self.monitor.check_watchdog(read_now=read_now)

    # --- setup and maintenance ---------------------------------------------------------------------
    def check_models(self) -> None:
        """Ping every expected ID and compare its Model Number; read its firmware; build the groups."""
        self.maintenance.check_models(self.firmware)
        self._build_groups()

    def _build_groups(self) -> None:
        """The read groups, goal write and health readers, for :attr:`motors` and :attr:`firmware`."""
        self.sync.build(self.firmware)
        self.monitor.build()

    def configure(self) -> None:
        """Torque off, watchdog off, replies on, Return Delay Time 0, extended position mode.

        EEPROM items are only written when they differ (EEPROM has limited write cycles).
        """
        self.maintenance.configure()

    def configure_motor(self, motor_id: int) -> None:
        """Return Delay Time 0 and extended position mode on one motor (torque must be off)."""
        self.maintenance.configure_motor(motor_id)

    def torque_on(self, ids: Iterable[int]) -> None:
        """Hold present position, then torque on one by one (a motor in hardware error refuses)."""
        self.maintenance.torque_on(ids)

    def torque_off(self, ids: Iterable[int]) -> None:
        """Torque off at once: one Sync Write, no replies to wait for."""
        self.maintenance.torque_off(ids)

    def check_torque_off(self, ids: Iterable[int]) -> None:
        """Read Torque Enable back; CommError naming any motor that still holds torque."""
        self.maintenance.check_torque_off(ids)

    def reboot(self, motor_id: int, *, wait_s: float = 2.0) -> None:
        """Reboot one motor (clears a latched hardware error) and wait until it answers again."""
        self.maintenance.reboot(motor_id, wait_s=wait_s)

    def clear_multi_turn(self, motor_id: int) -> None:
        """Reset Present Position to within one turn (the motor must be stopped)."""
        self.maintenance.clear_multi_turn(motor_id)
