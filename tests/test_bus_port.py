"""The SDK port and packet handler fixes, on a bare pty (this test reads and writes the other end itself)."""

from __future__ import annotations

import contextlib
import os
import subprocess
import sys
import threading
import time
from collections.abc import Callable, Iterator

import dynamixel_sdk as sdk
import pytest
from dynamixel_sdk.robotis_def import COMM_RX_TIMEOUT, COMM_SUCCESS

from hardware import protocol
from hardware.bus import DynamixelBus
from hardware.errors import PortLostError
from hardware.port import BlockingPortHandler, StuffingPacketHandler, sdk_packet_timeout_ms

pytestmark = pytest.mark.integration

Pty = tuple[int, str]

# -131073 is FF FF FD FF little endian, inside the extended-position range: it must be stuffed.
TRICKY_GOAL = -131073


@pytest.fixture
def pty_pair() -> Iterator[tuple[int, str]]:
    master, slave = os.openpty()
    path = os.ttyname(slave)
    yield master, path
    for fd in (master, slave):
        with contextlib.suppress(OSError):  # already closed by the test
            os.close(fd)


@pytest.fixture
def port(pty_pair: tuple[int, str]) -> Iterator[BlockingPortHandler]:
    _, path = pty_pair
    p = BlockingPortHandler(path)
    assert p.setBaudRate(1_000_000)
    yield p
    p.closePort()


def _read_master(master: int, n: int) -> bytes:
    out = b""
    while len(out) < n:
        out += os.read(master, n - len(out))
    return out


def test_goal_with_header_bytes_goes_out_stuffed(pty_pair: Pty, port: BlockingPortHandler) -> None:
    master, _ = pty_pair
    raw = TRICKY_GOAL.to_bytes(4, "little", signed=True)
    assert raw[:3] == b"\xff\xff\xfd"
    written: list[bytes] = []
    port.on_write = written.append
    result = StuffingPacketHandler().write4ByteTxOnly(port, 3, 116, TRICKY_GOAL & 0xFFFFFFFF)
    assert result == COMM_SUCCESS
    expected = protocol.encode_instruction(3, protocol.Instruction.WRITE, protocol.write_params(116, raw))
    assert written == [expected]
    wire = _read_master(master, len(expected))
    assert wire == expected
    assert b"\xff\xff\xfd\xfd" in wire[7:]  # the stuffing byte really is on the wire
    decoded = protocol.decode_packet(wire)
    assert protocol.parse_write_params(decoded.params) == (116, raw)


def test_stock_sdk_drops_the_stuffing(pty_pair: tuple[int, str]) -> None:
    """The defect worked around above: dynamixel-sdk 4.1.0's txPacket discards addStuffing's result."""
    master, path = pty_pair
    stock = sdk.PortHandler(path)
    assert stock.openPort()
    try:
        sdk.Protocol2PacketHandler().write4ByteTxOnly(stock, 3, 116, TRICKY_GOAL & 0xFFFFFFFF)
        raw = TRICKY_GOAL.to_bytes(4, "little", signed=True)
        unstuffed = protocol.encode_instruction(
            3, protocol.Instruction.WRITE, protocol.write_params(116, raw), stuffing=False
        )
        assert _read_master(master, len(unstuffed)) == unstuffed
    finally:
        stock.closePort()


def test_packets_without_header_bytes_are_unchanged(pty_pair: Pty, port: BlockingPortHandler) -> None:
    master, _ = pty_pair
    StuffingPacketHandler().write4ByteTxOnly(port, 7, 116, 2048)
    expected = protocol.encode_instruction(
        7, protocol.Instruction.WRITE, protocol.write_params(116, (2048).to_bytes(4, "little"))
    )
    assert _read_master(master, len(expected)) == expected


def test_timeout_follows_wire_time_not_the_sdk_latency_constant(port: BlockingPortHandler) -> None:
    ph = StuffingPacketHandler()
    # Nobody answers on this pty: the read times out, after the deadline the port computed.
    data, result, _ = ph.readTxRx(port, 5, 132, 4)
    assert result == COMM_RX_TIMEOUT and data == []
    tx_bytes, rx_bytes = 14, 4 + 11  # READ instruction; the SDK's expected status length
    byte_ms = 10 / 1000.0  # 10 bits at 1 Mbps
    assert port.last_timeout_ms == pytest.approx((tx_bytes + rx_bytes) * byte_ms + port.extra_latency_ms())
    stock = sdk_packet_timeout_ms(baud=1_000_000, packet_length=rx_bytes)
    assert stock == pytest.approx(34.15)
    assert port.last_timeout_ms < stock / 4


def test_read_blocks_until_late_bytes_arrive(pty_pair: Pty, port: BlockingPortHandler) -> None:
    master, _ = pty_pair
    port.setPacketTimeoutMillis(5000.0)
    sender = threading.Timer(0.05, os.write, args=(master, b"0123456789"))
    sender.start()
    try:
        got = port.readPort(10)
    finally:
        sender.join()
    assert got == b"0123456789"


def test_read_returns_what_arrived_by_the_deadline(pty_pair: Pty, port: BlockingPortHandler) -> None:
    master, _ = pty_pair
    os.write(master, b"abc")
    port.setPacketTimeoutMillis(20.0)
    assert port.readPort(10) == b"abc"
    assert port.isPacketTimeout()


def test_vanished_port_raises_port_lost(pty_pair: Pty, port: BlockingPortHandler) -> None:
    master, _ = pty_pair
    os.close(master)
    port.setPacketTimeoutMillis(1000.0)
    with pytest.raises(PortLostError) as info:
        port.readPort(11)
    assert port.port_name in str(info.value)


def test_missing_device_is_a_port_lost_error(tmp_path: os.PathLike[str]) -> None:
    bus = DynamixelBus(device=f"{tmp_path}/ttyUSB9", baud=1_000_000)
    with pytest.raises(PortLostError) as info:
        bus.open()
    assert "ttyUSB9" in str(info.value)


def test_unsupported_baud_is_refused(port: BlockingPortHandler) -> None:
    bus = DynamixelBus(device=port.port_name, baud=123_456)
    with pytest.raises(PortLostError) as info:
        bus.open()
    assert "123456" in str(info.value)


@pytest.mark.parametrize("ms", [10, 30, -20, 2560])
def test_watchdog_the_register_cannot_hold_is_refused_naming_bound_and_value(ms: int) -> None:
    # 10 ms would round to 0 (watchdog off) and 2560 ms overflows the 127-unit register.
    with pytest.raises(ValueError, match=rf"watchdog_ms: must be a multiple of 20 ms in 0\.\.2540, got {ms}"):
        DynamixelBus(device="/dev/null", baud=1_000_000, watchdog_ms=ms)


def test_write_larger_than_the_output_queue_is_sent_whole(pty_pair: Pty, port: BlockingPortHandler) -> None:
    # The pty's queue holds a few kB: the write must wait for the reader and report the packet once,
    # whole, so the next deadline counts every byte written.
    master, _ = pty_pair
    data = bytes(range(256)) * 256  # 64 KiB
    written: list[bytes] = []
    port.on_write = written.append
    received = bytearray()

    def drain() -> None:
        while len(received) < len(data):
            received.extend(os.read(master, 65536))

    reader = threading.Thread(target=drain, daemon=True)
    reader.start()
    assert port.writePort(data) == len(data)
    reader.join(timeout=10)
    assert not reader.is_alive()
    assert bytes(received) == data
    assert written == [data]
    assert port.timeout_ms_for(tx_bytes=len(data), rx_bytes=0) == pytest.approx(
        port.extra_latency_ms() + len(data) * 10 / 1000.0
    )
    port.setPacketTimeout(0)
    assert port.last_timeout_ms == pytest.approx(port.timeout_ms_for(tx_bytes=len(data), rx_bytes=0))


def test_unknown_fast_sync_read_option_is_refused() -> None:
    # "yes" used to pass as "auto" without a word.
    expected = r"fast_sync_read: must be one of \('auto', 'on', 'off'\), got 'yes'"
    with pytest.raises(ValueError, match=expected):
        DynamixelBus(device="/dev/null", baud=1_000_000, fast_sync_read="yes")  # type: ignore[arg-type]


def _returns_within(fn: Callable[[], object], *, deadline_s: float) -> BaseException | None:
    """Run ``fn`` in a thread; the exception it raised, or fail if it is still running at the deadline
    (the deadline only turns a hang into a failure: it is not a timing claim)."""
    caught: list[BaseException] = []

    def run() -> None:
        try:
            fn()
        except BaseException as exc:
            caught.append(exc)

    t = threading.Thread(target=run, daemon=True)
    t.start()
    t.join(deadline_s)
    assert not t.is_alive(), "the call never returned: the gait thread would never cut torque"
    return caught[0] if caught else None


def test_a_port_that_takes_no_data_is_a_lost_port_not_a_hung_write(pty_pair: Pty,
                                                                    port: BlockingPortHandler) -> None:
    # Nobody reads the master: the pty's buffer fills and every further write would block.
    exc = _returns_within(lambda: port.writePort(bytes(1 << 20)), deadline_s=30.0)
    assert isinstance(exc, PortLostError), exc
    assert "takes no data" in str(exc) and "not written within" in str(exc)


_BABBLER = """
import os, sys, time
fd = int(sys.argv[1])
try:  # a servo stuck sending never pauses; the host's scheduler must not make this one pause either
    os.sched_setscheduler(0, os.SCHED_FIFO, os.sched_param(10))
except (OSError, AttributeError):
    pass  # no real-time priority here: a pause then shows in the worst gap and the try is repeated
os.set_blocking(fd, False)
worst, last = 0.0, time.monotonic()
deadline = last + float(sys.argv[2])
while last < deadline:
    try:  # BlockingIOError included: the host reads when it reads
        os.write(fd, b"\\x00" * 64)
    except OSError:
        pass
    try:
        os.read(fd, 4096)  # and what the host sends is swallowed
    except OSError:
        pass
    now = time.monotonic()
    worst, last = max(worst, now - last), now
    time.sleep(0.0005)
print(worst)
"""


def test_a_line_that_never_goes_quiet_is_a_comm_fault_not_a_hung_drain(pty_pair: Pty) -> None:
    from hardware.bus_link import DRAIN_QUIET_MAX_MS, BusLink
    from hardware.errors import CommError, MotorTimeoutError

    master, path = pty_pair
    outcomes: list[str] = []
    # The premise is a line that never pauses: a talker process at real-time priority (the machine's root
    # grants it, as it does the gait thread). Should it still pause for as long as the drain's quiet gap,
    # the line did go quiet and the drain rightly ends: such a try proves nothing either way, so it is
    # repeated (up to 5 times); a try whose talker never paused must give the fault, and every try must
    # return.
    for _try in range(5):
        talker = subprocess.Popen([sys.executable, "-c", _BABBLER, str(master), "1.5"], pass_fds=(master,),
                                  stdout=subprocess.PIPE, text=True)
        link = BusLink(device=path, baud=1_000_000, retries=0)
        link.open()
        quiet_ms = min(link.port.extra_latency_ms(), DRAIN_QUIET_MAX_MS)
        try:
            time.sleep(0.2)  # the talker is talking before the host asks anything
            exc = _returns_within(lambda link=link: link.ping(7), deadline_s=30.0)
        finally:
            out, _ = talker.communicate(timeout=30)
            link.close()
        worst_ms = float(out) * 1000.0
        assert isinstance(exc, CommError | MotorTimeoutError), exc
        if isinstance(exc, CommError) and "never went quiet" in str(exc):
            return  # the fault, whatever the talker's pauses (a pause shorter than the gap is still talk)
        # The drain ended as if the line had gone quiet: wrong, unless the talker did pause that long.
        assert worst_ms >= quiet_ms / 2, (exc, f"the talker paused at most {worst_ms:.1f} ms")
        outcomes.append(f"{exc} (the talker paused {worst_ms:.1f} ms, the quiet gap is {quiet_ms:g} ms)")
    raise AssertionError(f"the talker paused in every try, the premise never held: {outcomes}")
