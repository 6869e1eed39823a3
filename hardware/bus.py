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

The class is built in layers, one module each: :mod:`hardware.bus_link` (port, timing, single-motor
exchanges with retries and error-byte checks), :mod:`hardware.bus_sync` (the per-cycle goal write and
state reads per model group, on the group classes of :mod:`hardware.bus_groups`),
:mod:`hardware.bus_maintenance` (health reads, watchdog, reboot, clear multi-turn), and here the setup
(model check, configure, torque). Addresses and records are in :mod:`hardware.bus_types`.
"""

from __future__ import annotations

from collections.abc import Iterable

from hardware.bus_link import DRAIN_QUIET_MAX_MS
from hardware.bus_maintenance import BusMaintenance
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
from hardware.control_table import MODELS_BY_NUMBER, OperatingMode
from hardware.errors import CommError, ModelMismatchError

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


class DynamixelBus(BusMaintenance):
    """A Protocol 2.0 bus of known motors behind one serial port."""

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
