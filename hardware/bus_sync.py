"""The bus's control-cycle groups: one Sync Write of Goal Position for every motor, one (Fast) Sync
Read of the state block per model group, and Sync Reads of one register across groups."""

from __future__ import annotations

from collections.abc import Callable, Iterable, Mapping

import dynamixel_sdk as sdk
from dynamixel_sdk.robotis_def import COMM_RX_TIMEOUT, COMM_SUCCESS

from hardware.bus_groups import CheckedSyncRead, ReadGroup
from hardware.bus_link import BusLink
from hardware.bus_types import (
    BUS_WATCHDOG,
    GOAL_POSITION,
    HARDWARE_ERROR_STATUS,
    PRESENT_INPUT_VOLTAGE,
    STATE_ADDRESS,
    STATE_LENGTH,
    MotorSample,
)
from hardware.compat_dynamixel import mark_params_changed
from hardware.control_table import MODELS_BY_NUMBER
from hardware.errors import CommError, MotorTimeoutError, PortLostError

_HEALTH_BLOCKS = ((HARDWARE_ERROR_STATUS, 1), (PRESENT_INPUT_VOLTAGE, 3), (BUS_WATCHDOG, 1))
"""(address, length) of the slow-rate reads :meth:`DynamixelBus.health_step` rotates over."""


class BusSync(BusLink):
    """Read groups per model, goal writes and state reads of a :class:`hardware.bus.DynamixelBus`."""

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
            state = CheckedSyncRead(self.port, self.ph, STATE_ADDRESS, STATE_LENGTH, ids_t)
            group = ReadGroup(model, ids_t, fast, state)
            self._groups.append(group)
            for address, length in _HEALTH_BLOCKS:
                reader = CheckedSyncRead(self.port, self.ph, address, length, ids_t)
                self._health_reads.append((group, reader))
        self._goal = sdk.GroupSyncWrite(self.port, self.ph, GOAL_POSITION, 4)
        for mid in self.motors:
            self._goal.addParam(mid, [0, 0, 0, 0])

    @property
    def groups(self) -> list[tuple[str, tuple[int, ...], bool]]:
        """(model name, IDs, uses Fast Sync Read) per read group."""
        return [(g.model.name, g.ids, g.fast) for g in self._groups]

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
        mark_params_changed(group)
        self._send(group, "sync write of Goal Position")

    def _read_group(self, group: ReadGroup, reader: CheckedSyncRead, what: str,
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

    def read_state(self, *, between: Callable[[], None] | None = None) -> dict[int, MotorSample]:
        """Load/current, velocity and position of every motor: one transaction per model group.

        ``between`` is called between those transactions, on the bus's own thread: a caller's chance to
        put an urgent write (an e-stop's torque off) on the wire without waiting for the other groups'
        reads. It may use the bus; it must not read state.
        """
        if not self._groups:
            raise PortLostError(f"{self.device}: bus not set up (call check_models first)", attempted="read")
        out: dict[int, MotorSample] = {}
        for k, group in enumerate(self._groups):
            if k and between is not None:
                between()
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
                reader = self._item_reads[key] = CheckedSyncRead(self.port, self.ph, address, size, gids)
            probe = ReadGroup(group.model, gids, group.fast, reader)
            self._read_group(probe, reader, f"sync read of address {address}", alert_ok=True)
            out.update({mid: int.from_bytes(reader.block(mid), "little") for mid in gids})
        return out
