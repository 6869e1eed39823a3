"""The bus's control-cycle groups: one Sync Write of Goal Position for every motor, one (Fast) Sync
Read of the state block per model group, and Sync Reads of one register across groups.

:class:`SyncGroups` owns the SDK group objects (built once the models and firmware are known) and runs
every transaction through its :class:`~hardware.bus_link.BusLink`.
"""

from __future__ import annotations

from collections.abc import Callable, Iterable, Mapping
from typing import get_args

import dynamixel_sdk as sdk
from dynamixel_sdk.robotis_def import COMM_RX_TIMEOUT, COMM_SUCCESS

from hardware.bus_groups import CheckedSyncRead, ReadGroup
from hardware.bus_link import BusLink
from hardware.bus_types import GOAL_POSITION, STATE_ADDRESS, STATE_LENGTH, FastSyncRead, MotorSample
from hardware.compat_dynamixel import mark_params_changed
from hardware.control_table import MODELS_BY_NUMBER
from hardware.errors import CommError, MotorTimeoutError, PortLostError


class SyncGroups:
    """Read groups per model, the goal write and the state reads of a :class:`hardware.bus.DynamixelBus`."""

    def __init__(self, link: BusLink, *, fast_sync_read: FastSyncRead = "auto") -> None:
        if fast_sync_read not in get_args(FastSyncRead):
            choices = get_args(FastSyncRead)
            raise ValueError(f"fast_sync_read: must be one of {choices}, got {fast_sync_read!r}")
        self._link = link
        self.fast_sync_read: FastSyncRead = fast_sync_read
        self.read_groups: list[ReadGroup] = []
        """One per model on the bus, in the order they are read (empty until :meth:`build`)."""
        self._goal: sdk.GroupSyncWrite | None = None
        self._item_reads: dict[tuple[int, int, tuple[int, ...]], CheckedSyncRead] = {}

    def build(self, firmware: Mapping[int, int]) -> None:
        """Group the link's motors by model, each group Fast Sync Read if its firmware has it (and the
        option allows); the goal Sync Write covers every motor."""
        link = self._link
        by_model: dict[int, list[int]] = {}
        for mid, model in link.motors.items():
            by_model.setdefault(model.number, []).append(mid)
        self.read_groups = []
        for number, ids in by_model.items():
            model = MODELS_BY_NUMBER[number]
            capable = all(model.supports_fast_sync_read_at(firmware.get(i, 0)) for i in ids)
            if self.fast_sync_read == "on" and not capable:
                raise CommError(
                    f"bus.fast_sync_read is 'on' but {model.name} motors {ids} have firmware "
                    f"{[firmware.get(i) for i in ids]} (Fast Sync Read needs "
                    f"{model.fast_sync_read_min_firmware or 'a model that has it'})",
                    attempted="configure fast sync read",
                )
            fast = capable and self.fast_sync_read != "off"
            ids_t = tuple(sorted(ids))
            state = CheckedSyncRead(link.port, link.ph, STATE_ADDRESS, STATE_LENGTH, ids_t)
            self.read_groups.append(ReadGroup(model, ids_t, fast, state))
        self._goal = sdk.GroupSyncWrite(link.port, link.ph, GOAL_POSITION, 4)
        for mid in link.motors:
            self._goal.addParam(mid, [0, 0, 0, 0])

    @property
    def groups(self) -> list[tuple[str, tuple[int, ...], bool]]:
        """(model name, IDs, uses Fast Sync Read) per read group."""
        return [(g.model.name, g.ids, g.fast) for g in self.read_groups]

    # --- the control cycle -------------------------------------------------------------------------
    def write_goals(self, goals: Mapping[int, int]) -> None:
        """Goal Position (ticks) for any of the bus's motors, in one Sync Write."""
        link, group = self._link, self._goal
        if group is None:
            raise PortLostError(f"{link.device}: bus not set up (call check_models first)",
                                attempted="write goals")
        motors = link.motors
        # Checked in full before the group is touched: a bad goal changes nothing.
        params: dict[int, list[int]] = {}
        for mid, ticks in goals.items():
            if mid not in motors:
                raise ValueError(f"goal for motor {mid}, which is not on this bus {sorted(motors)}")
            try:
                params[mid] = list(motors[mid].item("Goal_Position").to_bytes(int(ticks)))
            except ValueError as exc:
                raise ValueError(f"{link.describe(mid)}: {exc}") from None
        # Rebuild the parameter list so only the motors given here are written.
        group.clearParam()
        for mid, data in params.items():
            group.addParam(mid, data)
        mark_params_changed(group)
        link.send(group, "sync write of Goal Position")

    def read_group(self, group: ReadGroup, reader: CheckedSyncRead, what: str,
                   known_bits: Callable[[int], int] | None = None, *, alert_ok: bool = False,
                   between: Callable[[], None] | None = None) -> None:
        """One (Fast) Sync Read of ``group`` by ``reader``, retried; every servo's error byte checked.

        A failure names the motor that did not answer (pinging the group when one fast status packet
        hides who). ``between`` runs before a retry (see :meth:`read_state`)."""
        link = self._link
        call = reader.fastSyncRead if group.fast else reader.txRxPacket
        result = link.attempt(call, between_tries=between)
        if result != COMM_SUCCESS:
            failed = reader.failed_id
            if failed is None:
                # A fast status is one packet for the whole group: the silent motor broke it.
                group_timeout = link.last_failed_timeout_ms
                failed = self._find_silent(group.ids)
                link.last_failed_timeout_ms = group_timeout
                if failed is not None:
                    result = COMM_RX_TIMEOUT
            if failed is None:
                reason = link.ph.getTxRxResult(result)
                raise CommError(
                    f"{group.model.name} group {list(group.ids)}: {what} failed after {link.retries + 1} "
                    f"attempt(s): {reason}; every motor answers a ping", attempted=what,
                )
            raise link.failure(failed, result, what)
        errors = reader.errors
        for mid in group.ids:
            link.check_error(mid, errors[mid], what, alert_ok=alert_ok,
                             known_bits=known_bits(mid) if known_bits else None)

    def _find_silent(self, ids: Iterable[int]) -> int | None:
        for mid in ids:
            try:
                self._link.ping(mid)
            except MotorTimeoutError:
                return mid
        return None

    def read_state(self, *, between: Callable[[], None] | None = None) -> dict[int, MotorSample]:
        """Load/current, velocity and position of every motor: one transaction per model group.

        ``between`` is called between those transactions, and before a failed read's retry, on the bus's
        own thread: a caller's chance to put an urgent write (an e-stop's torque off) on the wire without
        waiting for the other groups' reads or a retry. It may use the bus; it must not read state.
        """
        if not self.read_groups:
            raise PortLostError(f"{self._link.device}: bus not set up (call check_models first)",
                                attempted="read")
        out: dict[int, MotorSample] = {}
        for k, group in enumerate(self.read_groups):
            if k and between is not None:
                between()
            reader = group.state
            self.read_group(group, reader, f"{'fast ' if group.fast else ''}sync read of 126..135",
                            between=between)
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
        link = self._link
        wanted = set(ids)
        out: dict[int, int] = {}
        for group in self.read_groups:
            gids = tuple(i for i in group.ids if i in wanted)
            if not gids:
                continue
            key = (address, size, gids)
            reader = self._item_reads.get(key)
            if reader is None:
                reader = self._item_reads[key] = CheckedSyncRead(link.port, link.ph, address, size, gids)
            probe = ReadGroup(group.model, gids, group.fast, reader)
            self.read_group(probe, reader, f"sync read of address {address}", alert_ok=True)
            out.update({mid: int.from_bytes(reader.block(mid), "little") for mid in gids})
        return out
