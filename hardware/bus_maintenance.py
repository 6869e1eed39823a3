"""The bus's setup and maintenance: the model check, configuration (EEPROM written only when it
differs), torque on and off, reboot and clear multi-turn. None of it runs in the control cycle."""

from __future__ import annotations

import time
from collections.abc import Iterable

from hardware.bus_link import BusLink
from hardware.bus_sync import SyncGroups
from hardware.bus_types import BUS_WATCHDOG, STATUS_RETURN_LEVEL, TORQUE_ENABLE
from hardware.control_table import MODELS_BY_NUMBER, OperatingMode
from hardware.errors import CommError, ModelMismatchError, MotorTimeoutError


def _no_value(reply: tuple[int, int]) -> tuple[None, int, int]:
    """An SDK ``(result, error)`` pair as the ``(value, result, error)`` that ``BusLink.exchange`` takes."""
    return (None, *reply)


class BusMaintenance:
    """Model check, configure, torque, reboot and clear multi-turn of a :class:`hardware.bus.DynamixelBus`."""

    def __init__(self, link: BusLink, sync: SyncGroups) -> None:
        self._link = link
        self._sync = sync

    # --- setup -------------------------------------------------------------------------------------
    def check_models(self, firmware: dict[int, int]) -> None:
        """Ping every expected ID and compare its Model Number; read its firmware into ``firmware``."""
        link = self._link
        for mid, model in link.motors.items():
            found = link.ping(mid)
            if found != model.number:
                found_model = MODELS_BY_NUMBER.get(found)
                raise ModelMismatchError(
                    f"motor {mid}{' (' + link.labels[mid] + ')' if mid in link.labels else ''}: expected "
                    f"{model.name} (model {model.number}), found "
                    f"{found_model.name if found_model else 'unknown model'} (model {found})",
                    motor_id=mid, expected=model.number, found=found,
                )
            firmware[mid] = link.read_named(mid, "Firmware_Version", alert_ok=True)

    def configure(self) -> None:
        """Torque off, watchdog off, replies on, Return Delay Time 0, extended position mode.

        EEPROM items are only written when they differ (EEPROM has limited write cycles).
        """
        link = self._link
        ids = list(link.motors)
        link.sync_write(TORQUE_ENABLE, 1, dict.fromkeys(ids, 0))
        link.sync_write(BUS_WATCHDOG, 1, dict.fromkeys(ids, 0))
        link.sync_write(STATUS_RETURN_LEVEL, 1, dict.fromkeys(ids, 2))  # 2: answer every instruction
        for mid in ids:
            self.configure_motor(mid)

    def configure_motor(self, motor_id: int) -> None:
        """Return Delay Time 0 and extended position mode on one motor (torque must be off)."""
        link = self._link
        if link.read_named(motor_id, "Return_Delay_Time", alert_ok=True) != 0:
            link.write_named(motor_id, "Return_Delay_Time", 0, alert_ok=True)
        if link.read_named(motor_id, "Operating_Mode", alert_ok=True) != OperatingMode.EXTENDED_POSITION:
            link.write_named(motor_id, "Operating_Mode", OperatingMode.EXTENDED_POSITION, alert_ok=True)

    # --- torque ------------------------------------------------------------------------------------
    def torque_on(self, ids: Iterable[int]) -> None:
        """Hold present position, then torque on one by one (a motor in hardware error refuses)."""
        ids = list(ids)
        state = self._sync.read_state()
        self._sync.write_goals({mid: state[mid].position for mid in ids})
        for mid in ids:
            self._link.write_named(mid, "Torque_Enable", 1)

    def torque_off(self, ids: Iterable[int]) -> None:
        """Torque off at once: one Sync Write, no replies to wait for."""
        self._link.sync_write(TORQUE_ENABLE, 1, dict.fromkeys(ids, 0))

    def check_torque_off(self, ids: Iterable[int]) -> None:
        """Read Torque Enable back; CommError naming any motor that still holds torque."""
        still = sorted(mid for mid, v in self._sync.sync_read_values(TORQUE_ENABLE, 1, ids).items() if v)
        if still:
            raise CommError(f"{self._link.describe(still[0])} still has torque on (motors {still})",
                            motor_id=still[0], attempted="torque off")

    # --- maintenance -------------------------------------------------------------------------------
    def reboot(self, motor_id: int, *, wait_s: float = 2.0) -> None:
        """Reboot one motor (clears a latched hardware error) and wait until it answers again."""
        link = self._link
        link.exchange(motor_id, "reboot", lambda: _no_value(link.ph.reboot(link.port, motor_id)),
                      alert_ok=True)
        deadline = time.monotonic() + wait_s
        while True:
            try:
                link.ping(motor_id)
                return
            except MotorTimeoutError:
                if time.monotonic() > deadline:
                    raise

    def clear_multi_turn(self, motor_id: int) -> None:
        """Reset Present Position to within one turn (the motor must be stopped)."""
        link = self._link
        link.exchange(motor_id, "clear multi-turn",
                      lambda: _no_value(link.ph.clearMultiTurn(link.port, motor_id)), alert_ok=True)
