"""The bus's slow-rate health: the reads that rotate over Hardware Error Status (70), voltage +
temperature (144..146) and Bus Watchdog (98), and the Bus Watchdog itself (arm, check).

A fired watchdog (98 reads -1) is the one failure no status packet shows, since the goal Sync Writes
it refuses get no reply: :meth:`BusHealth.check_watchdog` turns it into
:class:`~hardware.errors.BusWatchdogError`; :meth:`BusHealth.set_watchdog` re-arms it.
"""

from __future__ import annotations

from hardware.bus_groups import CheckedSyncRead, ReadGroup
from hardware.bus_link import BusLink
from hardware.bus_sync import SyncGroups
from hardware.bus_types import BUS_WATCHDOG, HARDWARE_ERROR_STATUS, PRESENT_INPUT_VOLTAGE, MotorHealth
from hardware.control_table import watchdog_units
from hardware.errors import BusWatchdogError

_HEALTH_BLOCKS = ((HARDWARE_ERROR_STATUS, 1), (PRESENT_INPUT_VOLTAGE, 3), (BUS_WATCHDOG, 1))
"""(address, length) of the slow-rate reads :meth:`BusHealth.health_step` rotates over."""


class BusHealth:
    """Health reads and the Bus Watchdog of a :class:`hardware.bus.DynamixelBus` (status kept by the link)."""

    def __init__(self, link: BusLink, sync: SyncGroups, *, watchdog_ms: int = 200) -> None:
        watchdog_units(watchdog_ms)
        self._link = link
        self._sync = sync
        self.watchdog_ms = watchdog_ms
        self._armed_ms = watchdog_ms  # the last non-zero watchdog armed: what a fired one was set to
        self._reads: list[tuple[ReadGroup, CheckedSyncRead]] = []
        self._next = 0

    def build(self) -> None:
        """One reader per (read group x health block), after the sync groups are built."""
        link = self._link
        self._reads = [
            (group, CheckedSyncRead(link.port, link.ph, address, length, group.ids))
            for group in self._sync.read_groups
            for address, length in _HEALTH_BLOCKS
        ]

    # --- the watchdog ------------------------------------------------------------------------------
    def set_watchdog(self, ms: int | None = None) -> None:
        """Bus Watchdog (98) on every motor; 0 turns it off. Writes 0 first: a fired watchdog (-1)
        only clears on 0, and only then accepts goals and a new value (re-arm)."""
        link = self._link
        ms = self.watchdog_ms if ms is None else ms
        units = watchdog_units(ms, field="ms")
        link.sync_write(BUS_WATCHDOG, 1, dict.fromkeys(link.motors, 0))
        if units:
            link.sync_write(BUS_WATCHDOG, 1, dict.fromkeys(link.motors, units))
        self._armed_ms = ms or self._armed_ms
        for mid in link.motors:
            link.set_health(mid, watchdog=units)

    def check_watchdog(self, *, read_now: bool = False) -> None:
        """BusWatchdogError if the health reads found a fired Bus Watchdog (98 = -1) on any motor.

        Only one group's 98 is read per rotation step, so on a hit every motor's 98 is read now and
        the error lists them all. Costs nothing (no transaction) while no watchdog has fired, unless
        ``read_now``: then every motor's 98 is read at once, whatever the rotation has seen.
        """
        link = self._link
        if not read_now and not any(h.watchdog == -1 for h in link.health.values()):
            return
        for mid, raw in self._sync.sync_read_values(BUS_WATCHDOG, 1, link.motors).items():
            link.set_health(mid, watchdog=raw - 256 if raw >= 128 else raw)
        tripped = tuple(sorted(mid for mid, h in link.health.items() if h.watchdog == -1))
        if not tripped:
            return
        first = tripped[0]
        ms = self._armed_ms
        units = watchdog_units(ms)
        raise BusWatchdogError(
            f"{link.describe(first)}: Bus Watchdog fired: the host sent nothing for longer than the "
            f"watchdog ({units} x 20 ms = {ms} ms), so the motor stopped following goal "
            f"positions (watchdog fired on motors {list(tripped)}); reset to re-arm it",
            motor_id=first, tripped=tripped, watchdog_ms=ms,
            attempted="Bus Watchdog check (98)",
        )

    # --- the slow-rate reads -----------------------------------------------------------------------
    def health_step(self) -> None:
        """One slow-rate transaction, rotating over (group x {error status, voltage+temperature,
        Bus Watchdog})."""
        if not self._reads:
            return
        link, sync = self._link, self._sync
        group, reader = self._reads[self._next % len(self._reads)]
        self._next += 1
        if reader.start_address == HARDWARE_ERROR_STATUS:
            sync.read_group(group, reader, "sync read of Hardware Error Status (70)",
                            known_bits=lambda mid: reader.block(mid)[0])
            for mid in group.ids:
                link.set_health(mid, error_bits=reader.block(mid)[0])
        elif reader.start_address == BUS_WATCHDOG:
            sync.read_group(group, reader, "sync read of Bus Watchdog (98)")
            for mid in group.ids:
                link.set_health(mid, watchdog=int.from_bytes(reader.block(mid)[0:1], "little", signed=True))
        else:
            sync.read_group(group, reader, "sync read of voltage and temperature (144..146)")
            for mid in group.ids:
                b = reader.block(mid)
                link.set_health(mid, voltage_v=int.from_bytes(b[0:2], "little") / 10.0,
                                temperature_c=float(b[2]))

    def read_health(self) -> dict[int, MotorHealth]:
        """Every slow-rate item of every motor now (one full rotation)."""
        for _ in range(len(self._reads)):
            self.health_step()
        return dict(self._link.health)
