"""Protocol 2.0 packets against the ROBOTIS e-manual's golden vectors and dynamixel-sdk's own code."""

from __future__ import annotations

import random

import pytest
from dynamixel_sdk.protocol2_packet_handler import Protocol2PacketHandler
from hypothesis import given, settings
from hypothesis import strategies as st

from hardware import protocol as p
from hardware.protocol import Instruction

pytestmark = pytest.mark.unit


def h(text: str) -> bytes:
    return bytes.fromhex(text)


# (description, packet bytes) copied from the e-manual Protocol 2.0 page's examples.
INSTRUCTION_VECTORS = [
    ("ping id1", 1, Instruction.PING, b"", "FF FF FD 00 01 03 00 01 19 4E"),
    ("broadcast ping", 0xFE, Instruction.PING, b"", "FF FF FD 00 FE 03 00 01 31 42"),
    ("read present position", 1, Instruction.READ, h("84 00 04 00"),
     "FF FF FD 00 01 07 00 02 84 00 04 00 1D 15"),
    ("write goal position 512", 1, Instruction.WRITE, h("74 00 00 02 00 00"),
     "FF FF FD 00 01 09 00 03 74 00 00 02 00 00 CA 89"),
    ("reg write goal velocity 200", 1, Instruction.REG_WRITE, h("68 00 C8 00 00 00"),
     "FF FF FD 00 01 09 00 04 68 00 C8 00 00 00 AE 8E"),
    ("action", 1, Instruction.ACTION, b"", "FF FF FD 00 01 03 00 05 02 CE"),
    ("factory reset except id", 1, Instruction.FACTORY_RESET, h("01"), "FF FF FD 00 01 04 00 06 01 A1 E6"),
    ("reboot", 1, Instruction.REBOOT, b"", "FF FF FD 00 01 03 00 08 2F 4E"),
    ("clear multi-turn", 1, Instruction.CLEAR, p.CLEAR_MULTI_TURN,
     "FF FF FD 00 01 08 00 10 01 44 58 4C 22 B1 DC"),
    ("sync read ids 1,2", 0xFE, Instruction.SYNC_READ, h("84 00 04 00 01 02"),
     "FF FF FD 00 FE 09 00 82 84 00 04 00 01 02 CE FA"),
    ("sync write goal 150/170", 0xFE, Instruction.SYNC_WRITE, h("74 00 04 00 01 96 00 00 00 02 AA 00 00 00"),
     "FF FF FD 00 FE 11 00 83 74 00 04 00 01 96 00 00 00 02 AA 00 00 00 82 87"),
    ("bulk read", 0xFE, Instruction.BULK_READ, h("01 90 00 02 00 02 92 00 01 00"),
     "FF FF FD 00 FE 0D 00 92 01 90 00 02 00 02 92 00 01 00 1A 05"),
    ("bulk write", 0xFE, Instruction.BULK_WRITE, h("01 20 00 02 00 A0 00 02 1F 00 01 00 50"),
     "FF FF FD 00 FE 10 00 93 01 20 00 02 00 A0 00 02 1F 00 01 00 50 B7 68"),
    ("fast sync read ids 3,7,4", 0xFE, Instruction.FAST_SYNC_READ, h("84 00 04 00 03 07 04"),
     "FF FF FD 00 FE 0A 00 8A 84 00 04 00 03 07 04 20 F2"),
]

STATUS_VECTORS = [
    ("ping reply id1", 1, 0, h("06 04 26"), "FF FF FD 00 01 07 00 55 00 06 04 26 65 5D"),
    ("ping reply id2", 2, 0, h("06 04 26"), "FF FF FD 00 02 07 00 55 00 06 04 26 6F 6D"),
    ("read reply 166", 1, 0, h("A6 00 00 00"), "FF FF FD 00 01 08 00 55 00 A6 00 00 00 8C C0"),
    ("sync read reply 2079", 2, 0, h("1F 08 00 00"), "FF FF FD 00 02 08 00 55 00 1F 08 00 00 BA BE"),
    ("write ack", 1, 0, b"", "FF FF FD 00 01 04 00 55 00 A1 0C"),
    ("bulk read voltage 119", 1, 0, h("77 00"), "FF FF FD 00 01 06 00 55 00 77 00 C3 69"),
    ("bulk read temperature 36", 2, 0, h("24"), "FF FF FD 00 02 05 00 55 00 24 8B A9"),
]


@pytest.mark.parametrize(("name", "pid", "inst", "params", "wire"), INSTRUCTION_VECTORS,
                         ids=[v[0] for v in INSTRUCTION_VECTORS])
def test_instruction_packets_match_emanual(name: str, pid: int, inst: int, params: bytes, wire: str) -> None:
    assert p.encode_instruction(pid, inst, params) == h(wire)
    decoded = p.decode_packet(h(wire))
    assert (decoded.id, decoded.instruction, decoded.params, decoded.error) == (pid, inst, params, None)


@pytest.mark.parametrize(("name", "pid", "err", "params", "wire"), STATUS_VECTORS,
                         ids=[v[0] for v in STATUS_VECTORS])
def test_status_packets_match_emanual(name: str, pid: int, err: int, params: bytes, wire: str) -> None:
    assert p.encode_status(pid, err, params) == h(wire)
    decoded = p.decode_packet(h(wire))
    assert decoded.is_status and (decoded.id, decoded.error, decoded.params) == (pid, err, params)


def test_fast_sync_read_status_matches_emanual() -> None:
    # e-manual Fast Sync Read example: XC330-T288 IDs 3, 7, 4 report 166, 2079, 1023.
    wire = h(
        "FF FF FD 00 FE 19 00 55 00 03 A6 00 00 00 84 08 00 07 1F 08 00 00 16 CA 00 04 FF 03 00 00 D1 9E"
    )
    segments = [(3, 0, h("A6 00 00 00")), (7, 0, h("1F 08 00 00")), (4, 0, h("FF 03 00 00"))]
    chunks = p.fast_status_chunks(segments)
    assert b"".join(chunks) == wire
    assert len(chunks) == 3 and chunks[0][:4] == p.HEADER and not chunks[1].startswith(p.HEADER)
    assert p.parse_fast_status(p.decode_packet(wire), [4, 4, 4]) == segments


def test_fast_bulk_read_header_and_first_segment_match_emanual() -> None:
    # e-manual Fast Bulk Read example: ID3 4 bytes, ID7 2 bytes, ID4 1 byte -> LEN 0x14.
    first = p.fast_status_chunks([(3, 0, h("A6 00 00 00")), (7, 0, h("A5 01")), (4, 0, h("1F"))])[0]
    assert first == h("FF FF FD 00 FE 14 00 55 00 03 A6 00 00 00 67 A4")


def test_crc_table_is_the_0x8005_table_of_the_sdk() -> None:
    assert p.CRC_TABLE[1] == 0x8005
    sdk = Protocol2PacketHandler()
    rng = random.Random(7)
    for _ in range(200):
        data = bytes(rng.randrange(256) for _ in range(rng.randrange(1, 40)))
        assert p.crc16(data) == sdk.updateCRC(0, list(data), len(data))


def test_crc_continues_across_chunks() -> None:
    data = h("FF FF FD 00 01 07 00 02 84 00 04 00")
    assert p.crc16(data[5:], p.crc16(data[:5])) == p.crc16(data) == 0x151D


@pytest.mark.parametrize(
    ("raw", "stuffed"),
    [
        ("FF FF FD", "FF FF FD FD"),
        ("01 FF FF FD 02", "01 FF FF FD FD 02"),
        ("FF FF FD FD", "FF FF FD FD FD"),
        ("FF FF FF FD", "FF FF FF FD FD"),
        ("FF FF FD FF FF FD", "FF FF FD FD FF FF FD FD"),
        ("FF FD FF FD", "FF FD FF FD"),
        ("FD FD FD", "FD FD FD"),
    ],
)
def test_stuffing_round_trips(raw: str, stuffed: str) -> None:
    assert p.stuff(h(raw)) == h(stuffed)
    assert p.unstuff(h(stuffed)) == h(raw)


def test_stuffed_write_matches_sdk_add_stuffing() -> None:
    # Goal Position 0x00FDFFFF puts FF FF FD into the parameters: LEN grows by one, CRC covers the FD.
    params = p.write_params(116, (0x00FDFFFF).to_bytes(4, "little"))
    wire = p.encode_instruction(1, Instruction.WRITE, params)
    assert wire[7:-2] == h("03 74 00 FF FF FD FD 00")
    assert wire[5] == 0x0A
    sdk = Protocol2PacketHandler()
    pkt = [0xFF, 0xFF, 0xFD, 0x00, 1, 9, 0, Instruction.WRITE, *params, 0, 0]
    stuffed = sdk.addStuffing(pkt)
    crc = sdk.updateCRC(0, stuffed, len(stuffed) - 2)
    stuffed[-2:] = [crc & 0xFF, crc >> 8]
    assert bytes(stuffed) == wire
    assert p.decode_packet(wire).params == params


def test_unstuffed_sender_is_accepted() -> None:
    # dynamixel-sdk 4.1 discards its stuffing: LEN and CRC then cover the raw bytes.
    params = p.write_params(116, (0x00FDFFFF).to_bytes(4, "little"))
    wire = p.encode_instruction(1, Instruction.WRITE, params, stuffing=False)
    assert wire[5] == 0x09
    reader = p.PacketReader()
    (pkt,) = reader.feed(wire)
    assert isinstance(pkt, p.Packet) and pkt.params == params


def test_reader_resyncs_on_garbage_and_split_input() -> None:
    a = p.encode_instruction(1, Instruction.PING)
    b = p.encode_instruction(2, Instruction.READ, p.read_params(132, 4))
    stream = h("00 FF 13 FF FF FD 05") + a + h("FF FF") + b
    reader = p.PacketReader()
    got: list[p.Packet | p.CrcFailure] = []
    for i in range(0, len(stream), 3):
        got += reader.feed(stream[i : i + 3])
    assert [(g.id, g.instruction) for g in got] == [(1, Instruction.PING), (2, Instruction.READ)]
    assert reader.discarded > 0


def test_reader_reports_crc_failure_with_id() -> None:
    bad = bytearray(p.encode_instruction(5, Instruction.PING))
    bad[-1] ^= 0x55
    (fail,) = p.PacketReader().feed(bytes(bad))
    assert isinstance(fail, p.CrcFailure) and fail.id == 5
    with pytest.raises(p.CrcMismatchError) as info:
        p.decode_packet(bytes(bad))
    assert info.value.packet_id == 5


def test_param_layouts_round_trip() -> None:
    assert p.parse_read_params(p.read_params(132, 4)) == (132, 4)
    assert p.parse_sync_read_params(p.sync_read_params(132, 4, [1, 2, 11])) == (132, 4, [1, 2, 11])
    sw = {1: b"\x01\x02\x03\x04", 12: b"\xff\xff\xfd\x00"}
    assert p.parse_sync_write_params(p.sync_write_params(116, 4, sw)) == (116, 4, sw)
    br = [(1, 132, 4), (11, 126, 2)]
    assert p.parse_bulk_read_params(p.bulk_read_params(br)) == br
    bw = [(1, 116, b"\x00\x01\x00\x00"), (11, 64, b"\x01")]
    assert p.parse_bulk_write_params(p.bulk_write_params(bw)) == bw
    with pytest.raises(p.ProtocolError, match="Read needs 4"):
        p.parse_read_params(b"\x00\x01\x02")


def test_error_text_names_the_error_and_alert() -> None:
    assert p.describe_status_error(0x87) == "access error, alert"
    assert p.describe_status_error(0x03) == "CRC error"


# --- properties -------------------------------------------------------------------------------

# Byte strings rich in FF and FD, where stuffing bites.
_dense = st.lists(st.sampled_from([0xFF, 0xFD, 0x00, 0x55]), max_size=40).map(bytes)
_bytes = st.one_of(_dense, st.binary(max_size=40))


@given(_bytes)
def test_unstuff_inverts_stuff_and_no_header_survives(region: bytes) -> None:
    stuffed = p.stuff(region)
    assert p.unstuff(stuffed) == region
    # Every FF FF FD inside a stuffed region is followed by the stuffing FD.
    for i in range(len(stuffed) - 2):
        if stuffed[i : i + 3] == b"\xff\xff\xfd":
            assert stuffed[i + 3 : i + 4] == b"\xfd"


@settings(max_examples=60)
@given(st.lists(st.tuples(st.integers(0, 252), _bytes), min_size=1, max_size=5),
       st.lists(st.integers(1, 9), min_size=1, max_size=50))
def test_reader_frames_any_split_of_a_packet_stream(packets: list[tuple[int, bytes]],
                                                   cuts: list[int]) -> None:
    wire = b"".join(p.encode_instruction(i, Instruction.WRITE, b"\x74\x00" + d) for i, d in packets)
    reader = p.PacketReader()
    got: list[p.Packet | p.CrcFailure] = []
    pos = 0
    for n in cuts:
        got += reader.feed(wire[pos : pos + n])
        pos += n
    got += reader.feed(wire[pos:])
    assert all(isinstance(g, p.Packet) for g in got)
    assert [(g.id, g.params) for g in got] == [(i, b"\x74\x00" + d) for i, d in packets]
    assert reader.discarded == 0
