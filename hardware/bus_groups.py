"""The SDK group classes the bus reads through: a Sync Read that keeps every servo's error byte, and
the per-model read group built on it."""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass

import dynamixel_sdk as sdk
from dynamixel_sdk.robotis_def import BROADCAST_ID, COMM_RX_CORRUPT, COMM_SUCCESS, COMM_TX_FAIL

from hardware.compat_dynamixel import read_length, read_results, set_read_ok
from hardware.control_table import MotorModel
from hardware.port import BlockingPortHandler, StuffingPacketHandler


class CheckedSyncRead(sdk.GroupSyncRead):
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
        set_read_ok(self, False)
        self.errors = {}
        self.failed_id = None

    def rxPacket(self) -> int:
        self._reset()
        result = COMM_TX_FAIL
        length, results = read_length(self), read_results(self)
        for dxl_id in self.ids:
            data, result, error = self.ph.readRx(self.port, dxl_id, length)
            if result == COMM_SUCCESS and len(data) != length:
                result = COMM_RX_CORRUPT
            if result != COMM_SUCCESS:
                self.failed_id = dxl_id
                return result
            results[dxl_id] = data
            self.errors[dxl_id] = error
        set_read_ok(self, True)
        return result

    def fastSyncReadRxPacket(self) -> int:
        self._reset()
        length, results = read_length(self), read_results(self)
        seg = length + 4  # error, ID, data, CRC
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
            results[expected] = chunk[2 : 2 + length]
        set_read_ok(self, True)
        return COMM_SUCCESS

    def block(self, dxl_id: int) -> bytes:
        """The raw bytes last read for one servo."""
        return bytes(read_results(self)[dxl_id])


@dataclass
class ReadGroup:
    """Motors of one model, read together."""

    model: MotorModel
    ids: tuple[int, ...]
    fast: bool
    state: CheckedSyncRead
