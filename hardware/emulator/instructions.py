"""The emulated devices' Protocol 2.0 instruction handlers: dispatch, unicast and broadcast
instructions, group reads (Sync/Bulk, Fast Sync/Fast Bulk) and group writes, status packets.

:class:`InstructionHandlers` is the part of :class:`~hardware.emulator.core.Emulator` that turns one
instruction packet into the devices' replies; it is called with the state lock held.
"""

from __future__ import annotations

from collections.abc import Callable, Iterable

from hardware.emulator.faults import Faults
from hardware.emulator.motor import DeviceStatusError, EmulatedMotor
from hardware.emulator.pacing import EmulatorStats, Reply
from hardware.protocol import (
    ALERT_BIT,
    BROADCAST_ID,
    CLEAR_MULTI_TURN,
    Instruction,
    Packet,
    ProtocolError,
    StatusError,
    encode_status,
    fast_status_chunks,
    fast_status_length,
    parse_bulk_read_params,
    parse_bulk_write_params,
    parse_read_params,
    parse_sync_read_params,
    parse_sync_write_params,
    parse_write_params,
)

_READ_INSTRUCTIONS = frozenset(
    {Instruction.READ, Instruction.SYNC_READ, Instruction.FAST_SYNC_READ, Instruction.BULK_READ,
     Instruction.FAST_BULK_READ}
)


class InstructionHandlers:
    """How the emulated devices answer each instruction (the motors' side of the protocol)."""

    baud: int
    faults: Faults
    stats: EmulatorStats
    _motors: list[EmulatedMotor]

    # --- instruction dispatch ------------------------------------------------------------------

    def _listening(self, motor_id: int) -> EmulatedMotor | None:
        for m in self._motors:
            if m.id == motor_id:
                if m.listens_at(self.baud) and not self.faults.is_dropped(motor_id):
                    return m
                return None
        return None

    def _all_listening(self) -> list[EmulatedMotor]:
        return sorted(
            (m for m in self._motors if m.listens_at(self.baud) and not self.faults.is_dropped(m.id)),
            key=lambda m: m.id,
        )

    @staticmethod
    def _may_reply(motor: EmulatedMotor, instruction: int) -> bool:
        level = motor.status_return_level
        if instruction == Instruction.PING:
            return True
        if instruction in _READ_INSTRUCTIONS:
            return level >= 1
        return level >= 2

    def _status(self, motor: EmulatedMotor, error: int = 0, params: bytes = b"") -> Reply:
        err = (error & 0x7F) | (ALERT_BIT if motor.alert else 0)
        packet = encode_status(motor.id, err, params)
        if self.faults.next_reply_corrupt():
            packet = packet[:-1] + bytes([packet[-1] ^ 0xFF])
        self.stats.replies += 1
        return Reply(motor, (packet,))

    def _dispatch(self, pkt: Packet, now: float) -> list[Reply]:
        inst = pkt.instruction
        if inst in _UNICAST_HANDLERS:
            handler = _UNICAST_HANDLERS[inst]
            if pkt.id == BROADCAST_ID:
                if inst == Instruction.PING:
                    return [self._ping_reply(m) for m in self._all_listening()]
                if inst == Instruction.READ:
                    return []
                if inst == Instruction.FACTORY_RESET and pkt.params[:1] == b"\xff":
                    return []  # e-manual: broadcast Reset-All is ignored
                for m in self._all_listening():
                    try:
                        handler(self, m, pkt.params, now)
                    except (DeviceStatusError, ProtocolError):
                        self.stats.silent_refusals += 1  # a broadcast gets no status
                return []
            motor = self._listening(pkt.id)
            if motor is None:
                return []
            # Judged as the packet arrives: a write that changes the level is still answered.
            may_reply = self._may_reply(motor, inst)
            if inst == Instruction.REBOOT:
                # The status goes out before the restart, with the alert bit it had.
                reply = [self._status(motor)] if may_reply else []
                handler(self, motor, pkt.params, now)
                return reply
            try:
                params = handler(self, motor, pkt.params, now)
            except DeviceStatusError as exc:
                return [self._status(motor, exc.error)] if may_reply else []
            except ProtocolError:
                return [self._status(motor, StatusError.DATA_LENGTH)] if may_reply else []
            if inst == Instruction.PING:
                return [self._ping_reply(motor)]
            return [self._status(motor, 0, params or b"")] if may_reply else []
        if inst in _GROUP_HANDLERS:
            if pkt.id != BROADCAST_ID:
                return []  # group instructions are broadcast-only
            try:
                return _GROUP_HANDLERS[inst](self, pkt.params, now)
            except ProtocolError:
                return []
        # Undefined instruction (including Fast Sync Read on a model without it, handled there).
        if pkt.id == BROADCAST_ID:
            return []
        motor = self._listening(pkt.id)
        if motor is None or not self._may_reply(motor, inst):
            return []
        return [self._status(motor, StatusError.INSTRUCTION)]

    def _ping_reply(self, m: EmulatedMotor) -> Reply:
        model = m.read_bytes(0, 2)
        firmware = m.read_bytes(6, 1)
        return self._status(m, 0, model + firmware)

    # --- unicast-capable instructions (return the status params) ----------------------------

    def _i_ping(self, m: EmulatedMotor, params: bytes, now: float) -> bytes:
        return b""

    def _i_read(self, m: EmulatedMotor, params: bytes, now: float) -> bytes:
        address, length = parse_read_params(params)
        return m.read_bytes(address, length)

    def _i_write(self, m: EmulatedMotor, params: bytes, now: float) -> bytes:
        address, data = parse_write_params(params)
        m.write(address, data)
        return b""

    def _i_reg_write(self, m: EmulatedMotor, params: bytes, now: float) -> bytes:
        address, data = parse_write_params(params)
        m.reg_write(address, data)
        return b""

    def _i_action(self, m: EmulatedMotor, params: bytes, now: float) -> bytes:
        m.action()
        return b""

    def _i_factory_reset(self, m: EmulatedMotor, params: bytes, now: float) -> bytes:
        if len(params) != 1 or params[0] not in (0x01, 0x02, 0xFF):
            raise DeviceStatusError(StatusError.DATA_RANGE, "Factory Reset option must be 0x01, 0x02 or 0xFF")
        m.factory_reset(params[0], now)
        return b""

    def _i_reboot(self, m: EmulatedMotor, params: bytes, now: float) -> bytes:
        m.reboot(now)
        return b""

    def _i_clear(self, m: EmulatedMotor, params: bytes, now: float) -> bytes:
        if bytes(params) != CLEAR_MULTI_TURN:
            raise DeviceStatusError(StatusError.DATA_RANGE, "Clear supports only the multi-turn option")
        m.clear_multi_turn(now)
        return b""

    # --- broadcast group instructions (return the replies) -----------------------------------

    def _g_sync_read(self, params: bytes, now: float) -> list[Reply]:
        address, length, ids = parse_sync_read_params(params)
        return self._group_read([(i, address, length) for i in ids], Instruction.SYNC_READ)

    def _g_bulk_read(self, params: bytes, now: float) -> list[Reply]:
        return self._group_read(parse_bulk_read_params(params), Instruction.BULK_READ)

    def _group_read(self, entries: list[tuple[int, int, int]], inst: int) -> list[Reply]:
        out: list[Reply] = []
        for dxl_id, address, length in entries:
            m = self._listening(dxl_id)
            if m is None or not self._may_reply(m, inst):
                continue
            try:
                out.append(self._status(m, 0, m.read_bytes(address, length)))
            except DeviceStatusError as exc:
                out.append(self._status(m, exc.error))
        return out

    def _g_fast_sync_read(self, params: bytes, now: float) -> list[Reply]:
        address, length, ids = parse_sync_read_params(params)
        return self._fast_read([(i, address, length) for i in ids], Instruction.FAST_SYNC_READ)

    def _g_fast_bulk_read(self, params: bytes, now: float) -> list[Reply]:
        return self._fast_read(parse_bulk_read_params(params), Instruction.FAST_BULK_READ)

    def _fast_read(self, entries: list[tuple[int, int, int]], inst: int) -> list[Reply]:
        # Each device appends its segment after the previous one; a device that is absent or
        # does not support the instruction (2XL430) stays silent, and the devices after it wait
        # for a segment that never comes. The first device declares LEN for the whole list.
        segments: list[tuple[int, int, bytes]] = []
        first: EmulatedMotor | None = None
        for dxl_id, address, length in entries:
            m = self._listening(dxl_id)
            if m is None or not self._may_reply(m, inst):
                break
            if not m.model.supports_fast_sync_read_at(m.value("Firmware_Version")):
                break
            first = first or m
            try:
                data = m.read_bytes(address, length)
                err = 0
            except DeviceStatusError as exc:
                data, err = bytes(length), int(exc.error)
            segments.append((dxl_id, (err & 0x7F) | (ALERT_BIT if m.alert else 0), data))
        if first is None:
            return []
        declared = fast_status_length(n for _, _, n in entries)
        chunks = fast_status_chunks(segments, declared_length=declared)
        if self.faults.next_reply_corrupt():
            chunks[-1] = chunks[-1][:-1] + bytes([chunks[-1][-1] ^ 0xFF])
        self.stats.replies += 1
        return [Reply(first, tuple(chunks))]

    def _g_sync_write(self, params: bytes, now: float) -> list[Reply]:
        address, _length, data_by_id = parse_sync_write_params(params)
        self._group_write((dxl_id, address, data) for dxl_id, data in data_by_id.items())
        return []

    def _g_bulk_write(self, params: bytes, now: float) -> list[Reply]:
        self._group_write(parse_bulk_write_params(params))
        return []

    def _group_write(self, entries: Iterable[tuple[int, int, bytes]]) -> None:
        for dxl_id, address, data in entries:
            m = self._listening(dxl_id)
            if m is None:
                continue
            try:
                m.write(address, data)
            except DeviceStatusError:
                # The device changes nothing and, a group write having no status, tells no one.
                self.stats.silent_refusals += 1


# Keyed by int: the dispatcher looks up the raw byte off the wire (an IntEnum member hashes as its value).
_UNICAST_HANDLERS: dict[int, Callable[[InstructionHandlers, EmulatedMotor, bytes, float], bytes]] = {
    Instruction.PING: InstructionHandlers._i_ping,
    Instruction.READ: InstructionHandlers._i_read,
    Instruction.WRITE: InstructionHandlers._i_write,
    Instruction.REG_WRITE: InstructionHandlers._i_reg_write,
    Instruction.ACTION: InstructionHandlers._i_action,
    Instruction.FACTORY_RESET: InstructionHandlers._i_factory_reset,
    Instruction.REBOOT: InstructionHandlers._i_reboot,
    Instruction.CLEAR: InstructionHandlers._i_clear,
}

_GROUP_HANDLERS: dict[int, Callable[[InstructionHandlers, bytes, float], list[Reply]]] = {
    Instruction.SYNC_READ: InstructionHandlers._g_sync_read,
    Instruction.BULK_READ: InstructionHandlers._g_bulk_read,
    Instruction.FAST_SYNC_READ: InstructionHandlers._g_fast_sync_read,
    Instruction.FAST_BULK_READ: InstructionHandlers._g_fast_bulk_read,
    Instruction.SYNC_WRITE: InstructionHandlers._g_sync_write,
    Instruction.BULK_WRITE: InstructionHandlers._g_bulk_write,
}
