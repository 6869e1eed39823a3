"""hypothesis on both ends of the wire: the emulator's packet parser (``hardware.protocol.PacketReader``,
``decode_packet``, the parameter parsers and the emulator's instruction dispatch) and the bus's reply
parser (dynamixel-sdk's status parsing under ``hardware.bus_link`` / ``hardware.bus_sync``).

Random bytes and mutated golden packets (bits flipped, truncated, extended, CRC broken, LEN rewritten,
bytes inserted or deleted, CRC recomputed after the damage so it reaches the handlers) must give a
result, a typed error (``ProtocolError`` on the parsing side, ``HardwareError`` on the bus) or a clean
"need more bytes", never a hang and never an untyped exception.

Hangs are caught without wall-clock assertions: the fake serial port counts reads and its clock only
moves when a read finds nothing (so a deadline always passes, at once), and every call also runs under
a generous SIGALRM guard that only a real hang (an endless loop) can reach.
"""

from __future__ import annotations

import contextlib
import os
import signal
import time
from collections.abc import Callable, Iterator
from typing import Any

import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from hardware.bus import DynamixelBus
from hardware.bus_types import STATE_ADDRESS, STATE_LENGTH
from hardware.control_table import XC330_T288, XL2430_W250
from hardware.emulator import milr_emulator
from hardware.emulator.pacing import Reply
from hardware.errors import HardwareAlertError, HardwareError, MotorTimeoutError
from hardware.port import BlockingPortHandler
from hardware.protocol import (
    BROADCAST_ID,
    CLEAR_MULTI_TURN,
    HEADER,
    CrcFailure,
    Instruction,
    Packet,
    PacketReader,
    ProtocolError,
    bulk_read_params,
    bulk_write_params,
    crc16,
    decode_packet,
    encode_instruction,
    encode_status,
    fast_status_chunks,
    parse_bulk_read_params,
    parse_bulk_write_params,
    parse_fast_status,
    parse_read_params,
    parse_sync_read_params,
    parse_sync_write_params,
    parse_write_params,
    read_params,
    sync_read_params,
    sync_write_params,
    write_params,
)

pytestmark = pytest.mark.integration

HANG_GUARD_S = 10.0
"""A single parse of at most a few kB taking this long can only be an endless loop."""

MAX_READS = 10_000
"""Reads of the fake port in one bus call beyond which the call is taken to be spinning."""

SCALE = int(os.environ.get("MILR_FUZZ_SCALE", "1"))
"""Multiplies every example count (``MILR_FUZZ_SCALE=50`` for a deep run); 1 keeps ``make test`` brief."""

FUZZ = settings(max_examples=300 * SCALE, deadline=None, suppress_health_check=[HealthCheck.too_slow],
                database=None)


class HangError(Exception):
    """A parser looped: the SIGALRM guard fired, or the fake port was read without end."""


@contextlib.contextmanager
def hang_guard(seconds: float = HANG_GUARD_S) -> Iterator[None]:
    """Raise HangError in the (main) thread if the block runs ``seconds``; a guard, not a timing assertion."""

    def fire(_signum: int, _frame: Any) -> None:
        raise HangError(f"still running after {seconds} s")

    previous = signal.signal(signal.SIGALRM, fire)
    signal.setitimer(signal.ITIMER_REAL, seconds)
    try:
        yield
    finally:
        signal.setitimer(signal.ITIMER_REAL, 0)
        signal.signal(signal.SIGALRM, previous)


# --- golden packets and their mutations -------------------------------------------------------------

GOAL_IDS = tuple(range(1, 16))
B = BROADCAST_ID

GOLDEN_INSTRUCTIONS: tuple[bytes, ...] = (
    encode_instruction(1, Instruction.PING),
    encode_instruction(B, Instruction.PING),
    encode_instruction(3, Instruction.READ, read_params(132, 4)),
    encode_instruction(3, Instruction.WRITE, write_params(116, (2048).to_bytes(4, "little"))),
    encode_instruction(3, Instruction.WRITE, write_params(64, b"\x01")),
    encode_instruction(3, Instruction.REG_WRITE, write_params(116, (100).to_bytes(4, "little"))),
    encode_instruction(B, Instruction.ACTION),
    encode_instruction(4, Instruction.REBOOT),
    encode_instruction(4, Instruction.CLEAR, CLEAR_MULTI_TURN),
    encode_instruction(5, Instruction.FACTORY_RESET, b"\x02"),
    encode_instruction(B, Instruction.SYNC_READ, sync_read_params(STATE_ADDRESS, STATE_LENGTH, range(1, 11))),
    encode_instruction(B, Instruction.FAST_SYNC_READ,
                       sync_read_params(STATE_ADDRESS, STATE_LENGTH, range(11, 16))),
    encode_instruction(B, Instruction.SYNC_WRITE, sync_write_params(
        116, 4, {i: (2000 + 7 * i).to_bytes(4, "little") for i in GOAL_IDS})),
    # Goal bytes holding FF FF FD: the SDK sends them unstuffed, the bus's handler stuffed.
    encode_instruction(B, Instruction.SYNC_WRITE,
                       sync_write_params(116, 4, {1: b"\xff\xff\xfd\x00"}), stuffing=False),
    encode_instruction(B, Instruction.SYNC_WRITE, sync_write_params(116, 4, {1: b"\xff\xff\xfd\x00"})),
    encode_instruction(B, Instruction.BULK_READ, bulk_read_params([(1, 132, 4), (11, 126, 10)])),
    encode_instruction(B, Instruction.FAST_BULK_READ, bulk_read_params([(11, 132, 4), (12, 132, 4)])),
    encode_instruction(B, Instruction.BULK_WRITE, bulk_write_params([(1, 116, b"\x00\x08\x00\x00")])),
)
"""What the bus sends the emulator (every instruction it handles), well formed."""


def _recrc(data: bytearray) -> None:
    if len(data) >= 9:
        crc = crc16(bytes(data[:-2]))
        data[-2:] = bytes([crc & 0xFF, crc >> 8])


@st.composite
def mutated(draw: st.DrawFn, golden: tuple[bytes, ...]) -> bytes:
    """A golden packet damaged by one to four mutations (and sometimes given a valid CRC afterwards, so
    the damage reaches the code behind the CRC check)."""
    data = bytearray(draw(st.sampled_from(golden)))
    for _ in range(draw(st.integers(1, 4))):
        kind = draw(st.sampled_from(("flip", "truncate", "extend", "crc", "length", "insert", "delete")))
        if kind == "flip" and data:
            data[draw(st.integers(0, len(data) - 1))] ^= 1 << draw(st.integers(0, 7))
        elif kind == "truncate":
            del data[draw(st.integers(0, len(data))):]
        elif kind == "extend":
            data += draw(st.binary(min_size=1, max_size=64))
        elif kind == "crc" and len(data) >= 2:
            data[-1] ^= draw(st.integers(1, 255))
        elif kind == "length" and len(data) >= 7:
            length = draw(st.one_of(st.integers(0, 16), st.integers(0, 0xFFFF)))
            data[5], data[6] = length & 0xFF, length >> 8
        elif kind == "insert":
            i = draw(st.integers(0, len(data)))
            data[i:i] = draw(st.binary(min_size=1, max_size=8))
        elif kind == "delete" and data:
            i = draw(st.integers(0, len(data) - 1))
            del data[i : i + draw(st.integers(1, 4))]
    if draw(st.booleans()):
        _recrc(data)
    return bytes(data)


def random_or_mutated(golden: tuple[bytes, ...]) -> st.SearchStrategy[bytes]:
    return st.one_of(st.binary(max_size=300), mutated(golden))


@st.composite
def framed(draw: st.DrawFn) -> bytes:
    """A well-framed instruction (valid LEN and CRC) with any ID, instruction and parameters: what a
    confused host could send, straight to the instruction handlers."""
    packet_id = draw(st.one_of(st.sampled_from((1, 3, 11, 15, BROADCAST_ID)), st.integers(0, 0xFC)))
    instruction = draw(st.one_of(st.sampled_from([int(i) for i in Instruction]), st.integers(0, 255)))
    params = draw(st.one_of(st.binary(max_size=40), st.just(read_params(0, 0xFFFF)),
                            st.just(sync_read_params(0, 0xFFFF, range(1, 16)))))
    return encode_instruction(packet_id, instruction, params, stuffing=draw(st.booleans()))


def chunks(data: bytes, cuts: list[int]) -> list[bytes]:
    points = sorted({c % (len(data) + 1) for c in cuts})
    return [data[a:b] for a, b in zip([0, *points], [*points, len(data)], strict=True)]


# --- the emulator's side ----------------------------------------------------------------------------


@FUZZ
@given(data=random_or_mutated(GOLDEN_INSTRUCTIONS))
def test_decode_packet_gives_a_packet_or_a_protocol_error(data: bytes) -> None:
    with hang_guard():
        try:
            packet = decode_packet(data)
        except ProtocolError:
            return
    assert packet.raw == data


@FUZZ
@given(data=st.lists(random_or_mutated(GOLDEN_INSTRUCTIONS), max_size=6).map(b"".join),
       cuts=st.lists(st.integers(0, 2000), max_size=8))
def test_reader_never_raises_and_holds_back_only_a_partial_packet(data: bytes, cuts: list[int]) -> None:
    reader = PacketReader(max_length=4096)
    with hang_guard():
        for piece in chunks(data, cuts):
            for item in reader.feed(piece):
                assert isinstance(item, Packet | CrcFailure)
    # "Need more bytes" is bounded: at most one frame of the largest LEN the reader accepts.
    assert len(reader._buf) <= 7 + 4096


@FUZZ
@given(picks=st.lists(st.sampled_from(GOLDEN_INSTRUCTIONS), min_size=1, max_size=6),
       cuts=st.lists(st.integers(0, 2000), max_size=10))
def test_reader_frames_golden_packets_however_they_are_split(picks: list[bytes], cuts: list[int]) -> None:
    reader = PacketReader(max_length=4096)
    stream = b"".join(picks)
    got: list[Packet | CrcFailure] = []
    with hang_guard():
        for piece in chunks(stream, cuts):
            got += reader.feed(piece)
    assert [item.raw for item in got] == picks
    assert all(isinstance(item, Packet) for item in got)


@FUZZ
@given(garbage=random_or_mutated(GOLDEN_INSTRUCTIONS), golden=st.sampled_from(GOLDEN_INSTRUCTIONS))
def test_reader_recovers_after_garbage(garbage: bytes, golden: bytes) -> None:
    """Whatever came before, a stream of good packets longer than the largest frame is framed again."""
    reader = PacketReader(max_length=4096)
    good = [golden] * (1 + (7 + 4096) // len(golden) + 1)
    with hang_guard():
        reader.feed(garbage)
        got = [reader.feed(p) for p in good]
    assert got[-1] and got[-1][-1].raw == golden


@FUZZ
@given(params=st.binary(max_size=64))
def test_parameter_parsers_give_a_result_or_a_protocol_error(params: bytes) -> None:
    parsers: list[Callable[[bytes], Any]] = [parse_read_params, parse_write_params, parse_sync_read_params,
                                             parse_sync_write_params, parse_bulk_read_params,
                                             parse_bulk_write_params]
    with hang_guard():
        for parse in parsers:
            with contextlib.suppress(ProtocolError):
                parse(params)


@FUZZ
@given(params=st.binary(max_size=80), error=st.one_of(st.none(), st.integers(0, 255)),
       lengths=st.lists(st.integers(0, 12), max_size=6))
def test_fast_status_parser_gives_segments_or_a_protocol_error(params: bytes, error: int | None,
                                                               lengths: list[int]) -> None:
    packet = Packet(BROADCAST_ID, Instruction.STATUS, params, error)
    with hang_guard(), contextlib.suppress(ProtocolError):
        segments = parse_fast_status(packet, lengths)
        assert [len(d) for _, _, d in segments] == [min(n, len(d)) for n, (_, _, d) in zip(lengths, segments,
                                                                                            strict=True)]


@pytest.fixture(scope="module")
def emulator_factory() -> Callable[[], Any]:
    """A fresh, unstarted MILR emulator per example (a fuzzed write may change IDs or the baud rate)."""
    return lambda: milr_emulator(pacing=False, start=False)


@settings(FUZZ, max_examples=200 * SCALE)
@given(stream=st.lists(st.one_of(random_or_mutated(GOLDEN_INSTRUCTIONS), framed()), min_size=1, max_size=8))
def test_emulator_answers_any_bytes_without_an_error(emulator_factory: Callable[[], Any],
                                                     stream: list[bytes]) -> None:
    """Every framed item goes through the emulator's dispatch as on its pty thread, which records any
    exception as an emulator bug: here none may escape. Replies are status packets."""
    emulator = emulator_factory()
    reader = PacketReader(max_length=4096)
    with hang_guard():
        for piece in stream:
            for item in reader.feed(piece):
                replies = emulator._handle(item, time.monotonic())
                for reply in replies:
                    assert isinstance(reply, Reply)
                    joined = b"".join(reply.chunks)
                    if joined[4] == BROADCAST_ID:
                        # A fast read's status: its LEN counts every device asked, so it is short of
                        # its LEN when one stays silent (as on a real bus); check its head only.
                        assert joined[:4] == HEADER and joined[7] == Instruction.STATUS
                    else:
                        assert decode_packet(joined).is_status


# --- the bus's side ---------------------------------------------------------------------------------


class ScriptedPort(BlockingPortHandler):
    """A serial port whose device answers each packet written with the next reply of a script (then
    stays silent). Its clock stands still while bytes are there and jumps past the deadline when a read
    finds none, so timeouts happen at once and deterministically."""

    def __init__(self, replies: list[bytes]) -> None:
        super().__init__("/dev/fuzz-scripted")
        self.replies = list(replies)
        self.now_ms = 0.0
        self.reads = 0
        self.written: list[bytes] = []
        self.is_open = True
        self.baudrate = 1_000_000
        self.tx_time_per_byte = 0.01

    def getCurrentTime(self) -> float:
        return self.now_ms

    def clearPort(self) -> None:
        self._rx.clear()

    def getBytesAvailable(self) -> int:
        return len(self._rx)

    def writePort(self, packet: list[int] | bytes) -> int:
        data = bytes(packet)
        self.written.append(data)
        self._last_tx_len = len(data)
        if self.replies:
            self._rx += self.replies.pop(0)
        return len(data)

    def readPort(self, length: int) -> bytes:
        self.reads += 1
        if self.reads > MAX_READS:
            raise HangError(f"{self.reads} reads of the port in one call")
        if not self._rx:
            self.now_ms = self.packet_start_time + self.packet_timeout + 1.0
            return b""
        out = bytes(self._rx[:length])
        del self._rx[:length]
        return out

    def closePort(self) -> None:
        self.is_open = False


MOTORS = {1: XL2430_W250, 2: XL2430_W250, 11: XC330_T288, 12: XC330_T288}


def scripted_bus(replies: list[bytes], *, fast: bool = True) -> DynamixelBus:
    """The real bus (retries, error-byte checks, group reads) over a ScriptedPort."""
    bus = DynamixelBus(device="/dev/fuzz-scripted", baud=1_000_000, motors=MOTORS, retries=1,
                       fast_sync_read="auto" if fast else "off")
    bus.port = ScriptedPort(replies)
    bus.firmware = {mid: model.firmware_version for mid, model in MOTORS.items()}
    bus._build_groups()
    return bus


def _state_block(mid: int) -> bytes:
    return b"".join(v.to_bytes(n, "little") for v, n in ((mid * 3, 2), (mid * 5, 4), (1000 + mid, 4)))


def _sync(ids: tuple[int, ...], data: Callable[[int], bytes]) -> bytes:
    return b"".join(encode_status(mid, 0, data(mid)) for mid in ids)


def _fast(ids: tuple[int, ...], data: Callable[[int], bytes]) -> bytes:
    return b"".join(fast_status_chunks([(mid, 0, data(mid)) for mid in ids]))


def _torque(mid: int) -> bytes:
    return bytes([mid % 2])


GOLDEN_SCRIPTS: dict[str, tuple[bool, list[bytes]]] = {
    "ping": (True, [encode_status(1, 0, XL2430_W250.number.to_bytes(2, "little") + b"\x2d")]),
    "read_item": (True, [encode_status(1, 0, (123456).to_bytes(4, "little"))]),
    # The alert bit makes the bus read Hardware Error Status (here: overload) before it raises.
    "read_item_alert": (True, [encode_status(1, 0x80, (123456).to_bytes(4, "little")),
                               encode_status(1, 0, b"\x20")]),
    "write_item": (True, [encode_status(1, 0)]),
    "read_state_fast": (True, [_sync((1, 2), _state_block), _fast((11, 12), _state_block)]),
    "read_state_sync": (False, [_sync((1, 2), _state_block), _sync((11, 12), _state_block)]),
    "sync_read_values": (True, [_sync((1, 2), _torque), _fast((11, 12), _torque)]),
}
"""Per bus call: whether its XC330s use Fast Sync Read, and the servos' well-formed replies in order."""

BUS_CALLS: dict[str, Callable[[DynamixelBus], Any]] = {
    "ping": lambda bus: bus.ping(1),
    "read_item": lambda bus: bus.read_item(1, 132, 4),
    "read_item_alert": lambda bus: bus.read_item(1, 132, 4),
    "write_item": lambda bus: bus.write_item(1, 116, 4, 2048),
    "read_state_fast": lambda bus: bus.read_state(),
    "read_state_sync": lambda bus: bus.read_state(),
    "sync_read_values": lambda bus: bus.sync_read_values(64, 1, MOTORS),
}

GOLDEN_REPLIES = tuple(r for _, script in GOLDEN_SCRIPTS.values() for r in script)


def call_bus(name: str, replies: list[bytes]) -> Any:
    """Run one bus call on scripted replies: its result, or the HardwareError it raised."""
    bus = scripted_bus(replies, fast=GOLDEN_SCRIPTS[name][0])
    with hang_guard():
        try:
            return BUS_CALLS[name](bus)
        except HardwareError as exc:
            return exc


def test_golden_replies_are_read_back() -> None:
    """The harness itself: well-formed replies give the values they carry, silence a timeout."""
    def golden(name: str) -> Any:
        return call_bus(name, GOLDEN_SCRIPTS[name][1])

    assert golden("ping") == XL2430_W250.number
    assert golden("read_item") == 123456
    assert isinstance(golden("read_item_alert"), HardwareAlertError)
    assert golden("write_item") is None
    for name in ("read_state_fast", "read_state_sync"):
        assert {mid: s.position for mid, s in golden(name).items()} == {mid: 1000 + mid for mid in MOTORS}
    assert golden("sync_read_values") == {mid: mid % 2 for mid in MOTORS}
    assert isinstance(call_bus("read_item", []), MotorTimeoutError)


@st.composite
def damaged_script(draw: st.DrawFn) -> tuple[str, list[bytes]]:
    """A bus call and its golden replies, each kept, damaged, replaced by random bytes or dropped, and
    sometimes followed by more (the retries and the pings that look for a silent motor read those)."""
    name = draw(st.sampled_from(sorted(GOLDEN_SCRIPTS)))
    replies: list[bytes] = []
    for reply in GOLDEN_SCRIPTS[name][1]:
        how = draw(st.sampled_from(("keep", "mutate", "random", "drop")))
        if how == "keep":
            replies.append(reply)
        elif how == "mutate":
            replies.append(draw(mutated((reply,))))
        elif how == "random":
            replies.append(draw(st.binary(max_size=64)))
    replies += draw(st.lists(random_or_mutated(GOLDEN_REPLIES), max_size=4))
    return name, replies


@settings(FUZZ, max_examples=500 * SCALE)
@given(script=damaged_script())
def test_bus_turns_any_reply_into_a_value_or_a_hardware_error(script: tuple[str, list[bytes]]) -> None:
    name, replies = script
    try:
        call_bus(name, replies)
    except HangError:
        raise
    except Exception as exc:
        raise AssertionError(f"bus call {name} raised an untyped {exc!r} on replies "
                             f"{[r.hex(' ') for r in replies]}") from exc
