"""The bus's maintenance: the slow-rate health reads, the Bus Watchdog (arm, check), reboot and
clear multi-turn.

A fired watchdog (98 reads -1) is the one failure no status packet shows, since the goal Sync Writes
it refuses get no reply: :meth:`BusMaintenance.check_watchdog` turns it into
:class:`~hardware.errors.BusWatchdogError`; :meth:`BusMaintenance.set_watchdog` re-arms it.
"""

from __future__ import annotations

import time

from hardware.bus_sync import BusSync
from hardware.bus_types import BUS_WATCHDOG, HARDWARE_ERROR_STATUS, MotorHealth
from hardware.control_table import watchdog_units
from hardware.errors import BusWatchdogError, MotorTimeoutError


def _no_value(reply: tuple[int, int]) -> tuple[None, int, int]:
    """An SDK ``(result, error)`` pair as the ``(value, result, error)`` that ``_exchange`` takes."""
    return (None, *reply)


class BusMaintenance(BusSync):
    """Health reads, watchdog, reboot and clear multi-turn of a :class:`hardware.bus.DynamixelBus`."""

    # --- maintenance -------------------------------------------------------------------------------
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

    def check_watchdog(self, *, read_now: bool = False) -> None:
        """BusWatchdogError if the health reads found a fired Bus Watchdog (98 = -1) on any motor.

        Only one group's 98 is read per rotation step, so on a hit every motor's 98 is read now and
        the error lists them all. Costs nothing (no transaction) while no watchdog has fired, unless
        ``read_now``: then every motor's 98 is read at once, whatever the rotation has seen.
        """
        if not read_now and not any(h.watchdog == -1 for h in self.health.values()):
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
        self._exchange(motor_id, "reboot", lambda: _no_value(self.ph.reboot(self.port, motor_id)),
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
                       lambda: _no_value(self.ph.clearMultiTurn(self.port, motor_id)), alert_ok=True)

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
