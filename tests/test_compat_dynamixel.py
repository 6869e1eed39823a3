"""dynamixel-sdk still has every internal ``hardware.compat_dynamixel`` relies on, in the shape it needs.

Each assertion names the installed version and what changed, so an SDK upgrade fails here, clearly,
before it fails as a bus that times out or a servo whose alert bit is never seen."""

from __future__ import annotations

import inspect

import dynamixel_sdk as sdk
import pytest
from dynamixel_sdk import robotis_def

from hardware import compat_dynamixel as compat
from hardware.bus_groups import CheckedSyncRead
from hardware.port import BlockingPortHandler, StuffingPacketHandler

pytestmark = pytest.mark.unit

VERSION = f"dynamixel-sdk {compat.installed_version()} (checked on {compat.CHECKED_ON})"


def _port() -> sdk.PortHandler:
    return sdk.PortHandler("/dev/null")  # the constructor opens nothing


def test_module_constants() -> None:
    assert sdk.port_handler.LATENCY_TIMER == compat.SDK_LATENCY_TIMER_MS, (
        f"{VERSION}: port_handler.LATENCY_TIMER is no longer what compat_dynamixel read")
    ph = sdk.protocol2_packet_handler
    assert (ph.PKT_LENGTH_L, ph.PKT_LENGTH_H) == (5, 6), (
        f"{VERSION}: protocol2_packet_handler.PKT_LENGTH_L/_H moved from bytes 5 and 6 of the packet "
        "(StuffingPacketHandler.addStuffing reads and writes the LENGTH field there)")
    assert (compat.PKT_LENGTH_L, compat.PKT_LENGTH_H) == (ph.PKT_LENGTH_L, ph.PKT_LENGTH_H)


def test_packet_deadline_attributes() -> None:
    port = _port()
    for name in ("packet_start_time", "packet_timeout", "is_using", "tx_time_per_byte", "is_open", "ser",
                 "baudrate", "port_name"):
        assert hasattr(port, name), f"{VERSION}: PortHandler instances have no {name} any more"
    compat.start_deadline(port, 12.5)
    assert port.packet_timeout == 12.5
    assert compat.deadline_ms(port) == pytest.approx(port.packet_start_time + 12.5)
    # The SDK's own check must read the same two attributes: past the deadline, it reports a timeout.
    port.packet_start_time = port.getCurrentTime() - 100.0
    port.packet_timeout = 50.0
    assert port.isPacketTimeout(), (
        f"{VERSION}: isPacketTimeout no longer compares packet_start_time and packet_timeout "
        "(BlockingPortHandler's deadline would not be the SDK's)")
    compat.start_deadline(port, 1000.0)
    assert not port.isPacketTimeout(), f"{VERSION}: isPacketTimeout fires before the deadline set"


def test_the_busy_flag_is_the_one_the_packet_handler_checks() -> None:
    port = _port()
    port.is_using = True
    result = sdk.Protocol2PacketHandler().txPacket(port, [0xFF, 0xFF, 0xFD, 0, 1, 3, 0, 1, 0, 0])
    assert result == robotis_def.COMM_PORT_BUSY, (
        f"{VERSION}: txPacket no longer refuses a port whose is_using is set (compat_dynamixel.release "
        "clears that flag after an interrupted transaction)")
    compat.release(port)
    assert port.is_using is False


def test_group_state() -> None:
    port, ph = _port(), sdk.Protocol2PacketHandler()
    write = sdk.GroupSyncWrite(port, ph, 116, 4)
    assert hasattr(write, "is_param_changed"), f"{VERSION}: GroupSyncWrite has no is_param_changed"
    compat.mark_params_changed(write)
    assert write.is_param_changed is True
    read = sdk.GroupSyncRead(port, ph, 132, 4)
    read.addParam(3)
    assert compat.read_length(read) == 4, f"{VERSION}: GroupSyncRead has no data_length"
    compat.read_results(read)[3] = [1, 0, 0, 0]
    compat.set_read_ok(read, True)
    assert read.isAvailable(3, 132, 4) and read.getData(3, 132, 4) == 1, (
        f"{VERSION}: GroupSyncRead.getData/isAvailable no longer read data_dict and last_result "
        "(CheckedSyncRead fills them)")
    compat.set_read_ok(read, False)
    assert not read.isAvailable(3, 132, 4), f"{VERSION}: isAvailable ignores last_result"


@pytest.mark.parametrize(("base", "name"), [(b, n) for b, names in compat.HOOKS.items() for n in names])
def test_overridden_methods_still_exist(base: type, name: str) -> None:
    assert callable(getattr(base, name, None)), (
        f"{VERSION}: {base.__name__}.{name} is gone; hardware/port.py or bus_groups.py overrides it")


def _calls(func: object, name: str) -> bool:
    return f".{name}(" in inspect.getsource(func)  # type: ignore[arg-type]


@pytest.mark.parametrize(("caller", "hook"), [
    (sdk.Protocol2PacketHandler.txRxPacket, "setPacketTimeout"),
    (sdk.Protocol2PacketHandler.readTx, "setPacketTimeout"),
    (sdk.Protocol2PacketHandler.syncReadTx, "setPacketTimeout"),
    (sdk.Protocol2PacketHandler.rxPacket, "isPacketTimeout"),
    (sdk.Protocol2PacketHandler.txPacket, "writePort"),
    (sdk.Protocol2PacketHandler.rxPacket, "readPort"),
    (sdk.GroupSyncRead.txRxPacket, "rxPacket"),
    (sdk.GroupSyncRead.fastSyncRead, "fastSyncReadRxPacket"),
])
def test_the_sdk_still_calls_the_hooks(caller: object, hook: str) -> None:
    assert _calls(caller, hook), (
        f"{VERSION}: {caller.__qualname__} no longer calls {hook}, which our subclass overrides "  # type: ignore[attr-defined]
        "(its version would never run)")


def test_add_stuffing_is_called_in_place() -> None:
    """txPacket stuffs through self.addStuffing and sends the list it passed (it drops the return)."""
    seen: list[list[int]] = []

    class Spy(StuffingPacketHandler):
        def addStuffing(self, packet: list[int]) -> list[int]:
            seen.append(packet)
            return super().addStuffing(packet)

    sent: list[bytes] = []

    class Port(BlockingPortHandler):
        def writePort(self, packet: list[int] | bytes) -> int:
            sent.append(bytes(packet))
            return len(packet)

        def clearPort(self) -> None:
            pass

    port = Port("/dev/null")
    # A Write of FF FF FD to address 0x00FF...: the payload holds the header pattern, so it must be stuffed.
    packet = [0xFF, 0xFF, 0xFD, 0x00, 1, 0, 0, 0x03, 0x00, 0x00, 0xFF, 0xFF, 0xFD, 0, 0]
    packet[5], packet[6] = len(packet) - 7, 0
    result = Spy().txPacket(port, packet)
    assert seen, f"{VERSION}: Protocol2PacketHandler.txPacket no longer calls self.addStuffing"
    assert result == robotis_def.COMM_SUCCESS and sent, f"{VERSION}: txPacket sent nothing ({result})"
    assert sent[0].count(bytes([0xFF, 0xFF, 0xFD, 0xFD])) == 1, (
        f"{VERSION}: txPacket did not send the list addStuffing stuffed in place: {sent[0].hex(' ')}")


def test_checked_sync_read_is_reached_through_txrxpacket() -> None:
    port, ph = _port(), sdk.Protocol2PacketHandler()
    group = CheckedSyncRead(port, ph, 132, 4, [1])  # type: ignore[arg-type]
    called: list[str] = []
    group.txPacket = lambda: robotis_def.COMM_SUCCESS  # type: ignore[method-assign]
    group.rxPacket = lambda: called.append("rx") or robotis_def.COMM_SUCCESS  # type: ignore[method-assign]
    group.txRxPacket()
    assert called == ["rx"], f"{VERSION}: GroupSyncRead.txRxPacket no longer returns through self.rxPacket"


@pytest.mark.parametrize("result", [robotis_def.COMM_TX_FAIL, robotis_def.COMM_RX_TIMEOUT,
                                    robotis_def.COMM_RX_CORRUPT, robotis_def.COMM_PORT_BUSY])
def test_result_strings(result: int) -> None:
    text = sdk.Protocol2PacketHandler().getTxRxResult(result)
    assert isinstance(text, str) and text, (
        f"{VERSION}: getTxRxResult({result}) is empty: the bus's errors would say only 'result {result}'")
