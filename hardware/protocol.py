"""Dynamixel Protocol 2.0 packets: CRC-16, byte stuffing, instruction and status encode/decode.

Wire format (e-manual, "Protocol 2.0")::

    FF FF FD 00 | ID | LEN_L LEN_H | INST | [ERR] | PARAM... | CRC_L CRC_H

LEN counts INST, ERR (status only), the (stuffed) parameters and the two CRC bytes. The CRC is
CRC-16 with polynomial 0x8005 (no reflection, initial value 0) over every byte from the first
header byte to the last parameter, as sent (i.e. after stuffing). Stuffing inserts an extra 0xFD
after any 0xFF 0xFF 0xFD that appears in the INST..PARAM region so that the header pattern never
occurs inside a packet.

Used by the emulator (device side) and available to the bus (host side). No I/O here.
"""

from __future__ import annotations

from collections.abc import Iterable, Mapping, Sequence
from dataclasses import dataclass
from enum import IntEnum

HEADER = b"\xff\xff\xfd\x00"
"""Header (3 bytes) plus the reserved byte."""

BROADCAST_ID = 0xFE
"""Packet ID that addresses every device."""

MAX_ID = 0xFC
"""Highest unicast ID (252)."""

ALERT_BIT = 0x80
"""Status error byte bit 7: the device has a Hardware Error Status set."""

MAX_PACKET_LENGTH = 0xFFFF
"""Largest value of the LEN field."""

FAST_SEGMENT_OVERHEAD = 4
"""Per-device bytes besides the data in a Fast Sync/Bulk Read status: ERR, ID, CRC_L, CRC_H."""


class Instruction(IntEnum):
    """Instruction byte values."""

    PING = 0x01
    READ = 0x02
    WRITE = 0x03
    REG_WRITE = 0x04
    ACTION = 0x05
    FACTORY_RESET = 0x06
    REBOOT = 0x08
    CLEAR = 0x10
    STATUS = 0x55
    SYNC_READ = 0x82
    SYNC_WRITE = 0x83
    FAST_SYNC_READ = 0x8A
    BULK_READ = 0x92
    BULK_WRITE = 0x93
    FAST_BULK_READ = 0x9A


class StatusError(IntEnum):
    """Error number in bits 0..6 of the status error byte."""

    NONE = 0x00
    RESULT_FAIL = 0x01
    INSTRUCTION = 0x02
    CRC = 0x03
    DATA_RANGE = 0x04
    DATA_LENGTH = 0x05
    DATA_LIMIT = 0x06
    ACCESS = 0x07


STATUS_ERROR_TEXT: Mapping[int, str] = {
    StatusError.NONE: "no error",
    StatusError.RESULT_FAIL: "result fail",
    StatusError.INSTRUCTION: "instruction error",
    StatusError.CRC: "CRC error",
    StatusError.DATA_RANGE: "data range error",
    StatusError.DATA_LENGTH: "data length error",
    StatusError.DATA_LIMIT: "data limit error",
    StatusError.ACCESS: "access error",
}

CLEAR_MULTI_TURN = bytes([0x01, 0x44, 0x58, 0x4C, 0x22])
"""Clear (0x10) parameters that reset Present Position to within one turn."""


def describe_status_error(error: int) -> str:
    """E.g. ``"access error"`` or ``"no error, alert"``."""
    text = STATUS_ERROR_TEXT.get(error & 0x7F, f"unknown error 0x{error & 0x7F:02X}")
    return text + (", alert" if error & ALERT_BIT else "")


class ProtocolError(ValueError):
    """A byte sequence is not a well-formed Protocol 2.0 packet."""


class CrcMismatchError(ProtocolError):
    """A packet's CRC does not match its bytes."""

    def __init__(self, message: str, *, packet_id: int, expected: int, found: int) -> None:
        super().__init__(message)
        self.packet_id = packet_id
        self.expected = expected
        self.found = found


def _make_crc_table(poly: int = 0x8005) -> tuple[int, ...]:
    table = []
    for byte in range(256):
        crc = byte << 8
        for _ in range(8):
            crc = ((crc << 1) ^ poly) if crc & 0x8000 else (crc << 1)
        table.append(crc & 0xFFFF)
    return tuple(table)


CRC_TABLE = _make_crc_table()
"""CRC-16 (polynomial 0x8005, MSB first) lookup table; CRC_TABLE[1] == 0x8005."""


def crc16(data: bytes | bytearray | memoryview, crc: int = 0) -> int:
    """ROBOTIS CRC-16 of ``data``, continuing from ``crc`` (0 for a fresh packet)."""
    table = CRC_TABLE
    for b in bytes(data):
        crc = ((crc << 8) ^ table[((crc >> 8) ^ b) & 0xFF]) & 0xFFFF
    return crc


def stuff(region: bytes | bytearray) -> bytes:
    """Insert 0xFD after each 0xFF 0xFF 0xFD in the INST..PARAM region."""
    src = bytes(region)
    if b"\xff\xff\xfd" not in src:
        return src
    out = bytearray()
    for i, b in enumerate(src):
        out.append(b)
        if b == 0xFD and i >= 2 and src[i - 1] == 0xFF and src[i - 2] == 0xFF:
            out.append(0xFD)
    return bytes(out)


def unstuff(region: bytes | bytearray) -> bytes:
    """Remove the 0xFD that stuffing added after each 0xFF 0xFF 0xFD (inverse of :func:`stuff`)."""
    src = bytes(region)
    if b"\xff\xff\xfd\xfd" not in src:
        return src
    out = bytearray()
    for i, b in enumerate(src):
        # Drop the second FD of FF FF FD FD, judged on the *received* bytes so that
        # FF FF FD FD FD (stuffed FF FF FD FD) keeps its last FD.
        if b == 0xFD and i >= 3 and src[i - 1] == 0xFD and src[i - 2] == 0xFF and src[i - 3] == 0xFF:
            continue
        out.append(b)
    return bytes(out)


def _frame(packet_id: int, region: bytes) -> bytes:
    length = len(region) + 2
    if length > MAX_PACKET_LENGTH:
        raise ProtocolError(f"packet too long: LEN {length} > {MAX_PACKET_LENGTH}")
    body = HEADER + bytes([packet_id & 0xFF, length & 0xFF, length >> 8]) + region
    crc = crc16(body)
    return body + bytes([crc & 0xFF, crc >> 8])


def _check_id(packet_id: int) -> None:
    if not (0 <= packet_id <= MAX_ID or packet_id == BROADCAST_ID):
        raise ProtocolError(
            f"packet ID {packet_id} is outside 0..{MAX_ID} and not broadcast ({BROADCAST_ID})"
        )


def encode_instruction(packet_id: int, instruction: int, params: bytes | bytearray = b"", *,
                       stuffing: bool = True) -> bytes:
    """A complete instruction packet. ``stuffing=False`` reproduces what dynamixel-sdk 4.1 sends."""
    _check_id(packet_id)
    region = bytes([instruction]) + bytes(params)
    return _frame(packet_id, stuff(region) if stuffing else region)


def encode_status(packet_id: int, error: int = 0, params: bytes | bytearray = b"", *,
                  stuffing: bool = True) -> bytes:
    """A complete status packet (instruction 0x55)."""
    _check_id(packet_id)
    region = bytes([Instruction.STATUS, error & 0xFF]) + bytes(params)
    return _frame(packet_id, stuff(region) if stuffing else region)


@dataclass(frozen=True)
class Packet:
    """A decoded packet, parameters unstuffed."""

    id: int
    """Packet ID (0xFE broadcast)."""
    instruction: int
    """Instruction byte; 0x55 for a status packet."""
    params: bytes
    """Parameters after unstuffing (for a status packet: after the error byte)."""
    error: int | None = None
    """Status error byte (status packets only)."""
    raw: bytes = b""
    """The packet bytes as received."""

    @property
    def is_status(self) -> bool:
        return self.instruction == Instruction.STATUS


def decode_packet(data: bytes | bytearray) -> Packet:
    """Decode exactly one complete packet (stuffed or not) and check its CRC."""
    data = bytes(data)
    if len(data) < 10 or data[:4] != HEADER:
        raise ProtocolError(f"not a Protocol 2.0 packet: {data[:12].hex(' ')}")
    length = data[5] | (data[6] << 8)
    if len(data) != 7 + length:
        raise ProtocolError(f"LEN {length} does not match {len(data) - 7} bytes after the length field")
    found = data[-2] | (data[-1] << 8)
    expected = crc16(data[:-2])
    if found != expected:
        raise CrcMismatchError(
            f"CRC mismatch on packet ID {data[4]}: computed 0x{expected:04X}, packet has 0x{found:04X}",
            packet_id=data[4], expected=expected, found=found,
        )
    region = unstuff(data[7:-2])
    instruction = region[0]
    if instruction == Instruction.STATUS:
        if len(region) < 2:
            raise ProtocolError("status packet without error byte")
        return Packet(data[4], instruction, region[2:], region[1], data)
    return Packet(data[4], instruction, region[1:], None, data)


@dataclass(frozen=True)
class CrcFailure:
    """A framed packet whose CRC did not match (yielded by :class:`PacketReader`)."""

    id: int
    """The (possibly damaged) packet ID byte."""
    instruction: int
    """The (possibly damaged) instruction byte."""
    raw: bytes
    """The bytes as received."""


class PacketReader:
    """Incremental packet framer for a byte stream.

    Finds the header, waits for LEN bytes, checks the CRC, resyncs one byte past a false header
    on garbage. Accepts stuffed and unstuffed senders alike: the frame is taken by LEN over the
    raw bytes (which is what both kinds of sender count and checksum), then unstuffed.
    """

    def __init__(self, *, max_length: int = 1024) -> None:
        self._buf = bytearray()
        self._max_length = max_length
        self.discarded = 0
        """Bytes thrown away while hunting for a header (diagnostics)."""

    def feed(self, data: bytes | bytearray) -> list[Packet | CrcFailure]:
        """Add bytes; return every complete packet (or CRC failure) now available, in order."""
        self._buf += data
        out: list[Packet | CrcFailure] = []
        buf = self._buf
        while True:
            start = buf.find(HEADER[:3])
            if start < 0:
                # Keep a possible partial header at the tail.
                keep = 2 if buf.endswith(b"\xff\xff") else 1 if buf.endswith(b"\xff") else 0
                self.discarded += len(buf) - keep
                del buf[: len(buf) - keep]
                break
            if start:
                self.discarded += start
                del buf[:start]
            if len(buf) < 7:
                break
            length = buf[5] | (buf[6] << 8)
            if buf[3] != 0x00 or buf[4] == 0xFD or buf[4] == 0xFF or length < 3 or length > self._max_length:
                # False header (e.g. FF FF FD FD stuffing, or noise): skip one byte and hunt again.
                self.discarded += 1
                del buf[:1]
                continue
            total = 7 + length
            if len(buf) < total:
                break
            frame = bytes(buf[:total])
            del buf[:total]
            try:
                out.append(decode_packet(frame))
            except CrcMismatchError:
                out.append(CrcFailure(frame[4], frame[7], frame))
            except ProtocolError:
                self.discarded += total
        return out

    def clear(self) -> None:
        self._buf.clear()


# ---------------------------------------------------------------------------------------------
# Parameter layouts (unstuffed), e-manual "Instruction Details".


def _u16(v: int) -> bytes:
    return bytes([v & 0xFF, (v >> 8) & 0xFF])


def _get_u16(b: bytes, i: int) -> int:
    return b[i] | (b[i + 1] << 8)


def read_params(address: int, length: int) -> bytes:
    """Parameters of a Read: address and length, little endian."""
    return _u16(address) + _u16(length)


def parse_read_params(params: bytes) -> tuple[int, int]:
    """(address, length) of a Read; ProtocolError if the parameters are not 4 bytes."""
    if len(params) != 4:
        raise ProtocolError(f"Read needs 4 parameter bytes, got {len(params)}")
    return _get_u16(params, 0), _get_u16(params, 2)


def write_params(address: int, data: bytes | bytearray) -> bytes:
    """Parameters of a Write or Reg Write: address, then the data."""
    return _u16(address) + bytes(data)


def parse_write_params(params: bytes) -> tuple[int, bytes]:
    """(address, data) of a Write or Reg Write."""
    if len(params) < 3:
        raise ProtocolError(f"Write needs at least 3 parameter bytes, got {len(params)}")
    return _get_u16(params, 0), params[2:]


def sync_read_params(address: int, length: int, ids: Iterable[int]) -> bytes:
    """Parameters of a Sync Read or Fast Sync Read: address, length, then the IDs."""
    return _u16(address) + _u16(length) + bytes(ids)


def parse_sync_read_params(params: bytes) -> tuple[int, int, list[int]]:
    """(address, length, ids) of a Sync Read or Fast Sync Read."""
    if len(params) < 5:
        raise ProtocolError(f"Sync Read needs at least 5 parameter bytes, got {len(params)}")
    return _get_u16(params, 0), _get_u16(params, 2), list(params[4:])


def sync_write_params(address: int, length: int, data_by_id: Mapping[int, bytes]) -> bytes:
    """Parameters of a Sync Write; ProtocolError if any motor's data is not ``length`` bytes."""
    out = bytearray(_u16(address) + _u16(length))
    for dxl_id, data in data_by_id.items():
        if len(data) != length:
            raise ProtocolError(f"Sync Write data for ID {dxl_id} is {len(data)} bytes, expected {length}")
        out.append(dxl_id)
        out += data
    return bytes(out)


def parse_sync_write_params(params: bytes) -> tuple[int, int, dict[int, bytes]]:
    """(address, length, {id: data}) of a Sync Write."""
    if len(params) < 4:
        raise ProtocolError(f"Sync Write needs at least 4 parameter bytes, got {len(params)}")
    address, length = _get_u16(params, 0), _get_u16(params, 2)
    body = params[4:]
    if length == 0 or len(body) % (length + 1):
        raise ProtocolError(f"Sync Write body of {len(body)} bytes is not a multiple of 1 + {length}")
    step = length + 1
    return address, length, {body[i]: body[i + 1 : i + step] for i in range(0, len(body), step)}


def bulk_read_params(entries: Sequence[tuple[int, int, int]]) -> bytes:
    """Parameters for (id, address, length) entries."""
    return b"".join(bytes([i]) + _u16(a) + _u16(n) for i, a, n in entries)


def parse_bulk_read_params(params: bytes) -> list[tuple[int, int, int]]:
    """[(id, address, length)] of a Bulk Read or Fast Bulk Read."""
    if not params or len(params) % 5:
        raise ProtocolError(f"Bulk Read parameters must be 5 bytes per device, got {len(params)}")
    return [(params[i], _get_u16(params, i + 1), _get_u16(params, i + 3)) for i in range(0, len(params), 5)]


def bulk_write_params(entries: Sequence[tuple[int, int, bytes]]) -> bytes:
    """Parameters for (id, address, data) entries."""
    return b"".join(bytes([i]) + _u16(a) + _u16(len(d)) + bytes(d) for i, a, d in entries)


def parse_bulk_write_params(params: bytes) -> list[tuple[int, int, bytes]]:
    """[(id, address, data)] of a Bulk Write."""
    out: list[tuple[int, int, bytes]] = []
    i = 0
    while i < len(params):
        if i + 5 > len(params):
            raise ProtocolError("Bulk Write entry header truncated")
        dxl_id, address, length = params[i], _get_u16(params, i + 1), _get_u16(params, i + 3)
        end = i + 5 + length
        if end > len(params):
            raise ProtocolError(f"Bulk Write data for ID {dxl_id} truncated")
        out.append((dxl_id, address, params[i + 5 : end]))
        i = end
    if not out:
        raise ProtocolError("Bulk Write without entries")
    return out


# ---------------------------------------------------------------------------------------------
# Fast Sync Read / Fast Bulk Read status: one packet built by all devices in turn.


def fast_status_length(data_lengths: Iterable[int]) -> int:
    """LEN field of a fast status packet carrying these per-device data lengths."""
    return 1 + sum(n + FAST_SEGMENT_OVERHEAD for n in data_lengths)


def fast_status_chunks(segments: Sequence[tuple[int, int, bytes]], *, declared_length: int | None = None
                       ) -> list[bytes]:
    """Wire chunks of a Fast Sync/Bulk Read status, one per device, for (id, error, data) segments.

    The first chunk carries the header (ID 0xFE, LEN for every device, instruction 0x55). Each
    device's CRC is the running CRC of the packet up to and including its data, so the last one
    is the packet CRC. There is no byte stuffing (e-manual). ``declared_length`` overrides LEN,
    e.g. to the value for the full ID list when some devices stay silent.
    """
    length = declared_length
    if length is None:
        length = fast_status_length(len(d) for _, _, d in segments)
    head = HEADER + bytes([BROADCAST_ID, length & 0xFF, length >> 8, Instruction.STATUS])
    crc = crc16(head)
    chunks: list[bytes] = []
    for n, (dxl_id, error, data) in enumerate(segments):
        body = bytes([error & 0xFF, dxl_id]) + bytes(data)
        crc = crc16(body, crc)
        seg = body + bytes([crc & 0xFF, crc >> 8])
        # The running CRC continues over the CRC bytes just emitted.
        crc = crc16(seg[-2:], crc)
        chunks.append((head if n == 0 else b"") + seg)
    return chunks


def parse_fast_status(packet: Packet, data_lengths: Sequence[int]) -> list[tuple[int, int, bytes]]:
    """Split a decoded fast status packet into (id, error, data) per device, in order."""
    blob = bytes([packet.error or 0]) + packet.params if packet.error is not None else packet.params
    out: list[tuple[int, int, bytes]] = []
    i = 0
    for n in data_lengths:
        if i + n + FAST_SEGMENT_OVERHEAD > len(blob) + 2:
            raise ProtocolError("fast status packet shorter than its segments")
        out.append((blob[i + 1], blob[i], blob[i + 2 : i + 2 + n]))
        i += n + FAST_SEGMENT_OVERHEAD
    return out
