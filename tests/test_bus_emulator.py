"""DynamixelBus on the real dynamixel-sdk against the Protocol 2.0 emulator on a pty (paced at 1 Mbps)."""

from __future__ import annotations

import dataclasses
import io
import time
from collections.abc import Callable, Iterator
from pathlib import Path

import dynamixel_sdk as sdk
import pytest

from hardware import protocol
from hardware.bus import DynamixelBus
from hardware.config import RobotConfig, load_config
from hardware.control_table import XL2430_W250
from hardware.emulator.core import Emulator
from hardware.errors import (
    BusWatchdogError,
    CommError,
    HardwareAlertError,
    ModelMismatchError,
    MotorTimeoutError,
    PortLostError,
)
from hardware.robot import make_bus
from hardware.tools import scan

pytestmark = pytest.mark.integration

BAUD = 1_000_000
CONFIG: RobotConfig = load_config(None)
# The emulator is a thread in this test process, on two cores shared with whatever else runs: give its
# replies slack so a busy neighbour is not a fault. Tests of the deadline itself use the defaults.
SLACK = dataclasses.replace(CONFIG, bus=dataclasses.replace(CONFIG.bus, timeout_margin_ms=50.0, retries=3))


@pytest.fixture
def emulator() -> Iterator[Emulator]:
    emu = Emulator({mid: CONFIG.model_of(mid) for mid in CONFIG.all_ids}, baud=BAUD).start()
    yield emu
    emu.stop()


@pytest.fixture
def bus(emulator: Emulator) -> Iterator[DynamixelBus]:
    b = make_bus(SLACK, device=emulator.device_path, baud=BAUD)
    b.open()
    b.check_models()
    b.configure()
    yield b
    b.close()


def _sdk_timeout_ms(packet_length: int) -> float:
    """What the stock PortHandler itself computes for a packet of this length at BAUD."""
    stock = sdk.PortHandler("/dev/null")
    stock.baudrate = BAUD
    stock.tx_time_per_byte = (1000.0 / BAUD) * 10.0
    stock.setPacketTimeout(packet_length)
    return float(stock.packet_timeout)


def test_groups_by_model_with_fast_sync_read_for_the_xc330s(bus: DynamixelBus) -> None:
    assert bus.groups == [
        ("2XL430-W250", tuple(range(1, 11)), False),  # the 2XL430 has no Fast Sync Read
        ("XC330-T288", tuple(range(11, 16)), True),  # firmware 52 >= 46
    ]


def test_fast_sync_read_off_falls_back_to_sync_read(emulator: Emulator) -> None:
    b = DynamixelBus(device=emulator.device_path, baud=BAUD, motors={11: CONFIG.model_of(11)},
                     fast_sync_read="off", margin_s=0.05, retries=3)
    b.open()
    try:
        b.check_models()
        assert b.groups == [("XC330-T288", (11,), False)]
        assert b.read_state()[11].position == emulator.motors[11].read_item("Present_Position")
    finally:
        b.close()


def test_configure_sets_return_delay_mode_and_watchdog(bus: DynamixelBus, emulator: Emulator) -> None:
    bus.torque_on(CONFIG.all_ids)
    bus.set_watchdog()
    bus.read_state()  # Sync Writes get no reply: the next exchange shows they were handled
    for mid, m in emulator.motors.items():
        assert m.read_item("Return_Delay_Time") == 0, mid
        assert m.read_item("Operating_Mode") == 4, mid
        assert m.read_item("Torque_Enable") == 1, mid
        assert m.read_item("Bus_Watchdog") == 10, mid  # 200 ms in 20 ms units
    bus.set_watchdog(0)
    bus.torque_off(CONFIG.cable_ids)
    bus.read_state()
    assert all(emulator.motors[i].read_item("Torque_Enable") == 0 for i in CONFIG.cable_ids)
    assert all(emulator.motors[i].read_item("Torque_Enable") == 1 for i in CONFIG.roll_ids)
    assert all(m.read_item("Bus_Watchdog") == 0 for m in emulator.motors.values())


def test_state_matches_the_emulated_registers(bus: DynamixelBus, emulator: Emulator) -> None:
    state = bus.read_state()
    assert sorted(state) == list(CONFIG.all_ids)
    for mid, s in state.items():
        assert s.position == emulator.motors[mid].read_item("Present_Position")


def test_model_mismatch_names_expected_and_found(emulator: Emulator) -> None:
    models = {mid: CONFIG.model_of(mid) for mid in CONFIG.all_ids}
    models[12] = XL2430_W250  # the motor plugged in at roll ID 12 is a 2XL430
    emu = Emulator(models, baud=BAUD).start()
    try:
        b = make_bus(SLACK, device=emu.device_path, baud=BAUD)
        b.open()
        with pytest.raises(ModelMismatchError) as info:
            b.check_models()
        b.close()
    finally:
        emu.stop()
    err = info.value
    assert (err.motor_id, err.expected, err.found) == (12, 1220, 1090)
    assert "XC330-T288" in str(err) and "2XL430-W250" in str(err)


def test_missing_motor_times_out_naming_it_well_under_the_sdk_floor(emulator: Emulator) -> None:
    bus = make_bus(SLACK, device=emulator.device_path, baud=BAUD)
    bus.open()
    bus.check_models()
    # From here on the real-hardware defaults: a 4 ms margin, 1 retry.
    bus.port.margin_ms = CONFIG.bus.timeout_margin_ms
    bus.retries = CONFIG.bus.retries
    assert (bus.port.margin_ms, bus.retries) == (4.0, 1)
    emulator.faults.drop(5)
    # At the real margin a starved emulator (the parallel suite on two cores) can answer an earlier motor
    # late, and that motor is then rightly named: such a try says nothing about motor 5 and is repeated.
    late: list[str] = []
    for _try in range(5):
        with pytest.raises(MotorTimeoutError) as info:
            bus.read_state()
        if info.value.motor_id not in (1, 2, 3, 4):
            break
        late.append(str(info.value))
    assert info.value.motor_id == 5, (info.value, late)
    assert "motor 5" in str(info.value) and "joint 2 left cable" in str(info.value)
    # The deadline our port set for that sync read vs the one the stock SDK computes for it.
    sdk_ms = _sdk_timeout_ms((11 + 10) * 10)
    assert sdk_ms > 34.0
    assert bus.last_failed_timeout_ms < 34.0 / 3
    assert bus.last_failed_timeout_ms < sdk_ms / 3
    bus.close()


def test_missing_motor_in_the_fast_group_is_named(bus: DynamixelBus, emulator: Emulator) -> None:
    emulator.faults.drop(13)
    with pytest.raises(MotorTimeoutError) as info:
        bus.read_state()
    assert info.value.motor_id == 13 and "motor 13" in str(info.value)


def test_missing_motor_at_connect_is_named(emulator: Emulator) -> None:
    emulator.faults.drop(9)
    b = make_bus(SLACK, device=emulator.device_path, baud=BAUD)
    b.open()
    try:
        with pytest.raises(MotorTimeoutError) as info:
            b.check_models()
    finally:
        b.close()
    assert info.value.motor_id == 9 and info.value.attempted == "ping"


def test_alert_bit_raises_with_decoded_bits(bus: DynamixelBus, emulator: Emulator) -> None:
    bus.torque_on(CONFIG.all_ids)
    emulator.faults.set_hardware_error(4, 0x20)
    with pytest.raises(HardwareAlertError) as info:
        bus.read_state()
    assert (info.value.motor_id, info.value.bits) == (4, 0x20)
    assert "overload" in str(info.value)
    assert bus.alerts[4] and bus.health[4].error_bits == 0x20
    bus.reboot(4)
    assert bus.read_state()[4].position == emulator.motors[4].read_item("Present_Position")
    assert not bus.alerts[4]


def test_alert_in_the_fast_group_is_surfaced(bus: DynamixelBus, emulator: Emulator) -> None:
    emulator.faults.set_hardware_error(14, 0x04 | 0x01)
    with pytest.raises(HardwareAlertError) as info:
        bus.read_state()
    assert (info.value.motor_id, info.value.bits) == (14, 0x05)
    assert "overheating" in str(info.value) and "input voltage" in str(info.value)


def test_health_reads_voltage_temperature_and_errors(bus: DynamixelBus, emulator: Emulator) -> None:
    health = bus.read_health()
    for mid, h in health.items():
        m = emulator.motors[mid]
        assert h.voltage_v == pytest.approx(m.read_item("Present_Input_Voltage") / 10)
        assert h.temperature_c == m.read_item("Present_Temperature")
        assert h.error_bits == 0


def _wait_until(predicate: Callable[[], bool], *, what: str, timeout_s: float = 10.0) -> None:
    deadline = time.monotonic() + timeout_s
    while not predicate():
        assert time.monotonic() < deadline, f"timed out after {timeout_s} s waiting for {what}"
        time.sleep(0.01)


def test_fired_watchdog_is_read_by_health_raised_and_rearmed(
    bus: DynamixelBus, emulator: Emulator
) -> None:
    bus.torque_on(CONFIG.all_ids)
    bus.set_watchdog(100)
    # The host goes quiet (only the test peeks at the emulator's registers, off the bus).
    _wait_until(lambda: all(m.read_item("Bus_Watchdog") == -1 for m in emulator.motors.values()),
                what="every motor's watchdog to fire")
    bus.check_watchdog()  # nothing read yet: nothing known to raise
    health = bus.read_health()
    assert all(h.watchdog == -1 for h in health.values())
    with pytest.raises(BusWatchdogError) as info:
        bus.check_watchdog()
    err = info.value
    assert err.code == "bus_watchdog" and err.motor_id == 1 and err.tripped == tuple(CONFIG.all_ids)
    assert "motor 1 (2XL430-W250, joint 0 left cable)" in str(err) and "100 ms" in str(err), str(err)
    # Re-arm: 0 clears the fired state, then the configured value (200 ms) is armed again.
    bus.set_watchdog()
    bus.read_state()
    assert all(m.read_item("Bus_Watchdog") == 10 and not m.watchdog_fired for m in emulator.motors.values())
    bus.check_watchdog()
    assert all(h.watchdog == 10 for h in bus.read_health().values())
    bus.set_watchdog(0)


def test_goal_with_header_bytes_reaches_the_servo(bus: DynamixelBus, emulator: Emulator) -> None:
    goal = -131073  # FF FF FD FF on the wire: must be stuffed
    sent: list[bytes] = []
    bus.port.on_write = sent.append
    goals = {mid: 2048 for mid in CONFIG.all_ids} | {11: goal}
    bus.write_goals(goals)
    bus.read_state()  # one more exchange: the write has been handled by then
    assert emulator.motors[11].read_item("Goal_Position") == goal
    payload = {mid: int(v).to_bytes(4, "little", signed=True) for mid, v in goals.items()}
    expected = protocol.encode_instruction(
        protocol.BROADCAST_ID, protocol.Instruction.SYNC_WRITE, protocol.sync_write_params(116, 4, payload)
    )
    assert sent[0] == expected
    assert b"\xff\xff\xfd\xfd" in sent[0][7:]


def test_goal_that_does_not_fit_names_the_motor_and_sends_nothing(bus: DynamixelBus) -> None:
    sent: list[bytes] = []
    bus.port.on_write = sent.append
    with pytest.raises(ValueError, match=r"motor 3 .*joint 1 left cable.*Goal_Position: value 2147483648"):
        bus.write_goals({1: 100, 3: 2**31})
    with pytest.raises(ValueError, match="motor 99"):
        bus.write_goals({1: 100, 99: 0})
    assert sent == []
    # The group is intact: the next good write goes out with exactly its own motors.
    bus.write_goals({1: 100})
    assert sent == [protocol.encode_instruction(
        protocol.BROADCAST_ID, protocol.Instruction.SYNC_WRITE,
        protocol.sync_write_params(116, 4, {1: (100).to_bytes(4, "little", signed=True)}),
    )]


def test_corrupt_replies_are_retried_then_raised(bus: DynamixelBus, emulator: Emulator) -> None:
    emulator.faults.corrupt_crc_every(25)  # occasional noise: one retry absorbs it
    for _ in range(10):
        state = bus.read_state()
        assert state[3].position == emulator.motors[3].read_item("Present_Position")
    emulator.faults.corrupt_crc_every(1)  # every reply broken: typed error after bounded retries
    with pytest.raises(CommError) as info:
        bus.read_state()
    assert info.value.motor_id == 1


def test_pulled_port_raises_port_lost_and_stays_failed(bus: DynamixelBus, emulator: Emulator) -> None:
    bus.read_state()
    emulator.pull_port()
    with pytest.raises(PortLostError):
        for _ in range(3):
            bus.read_state()
    with pytest.raises(PortLostError):
        bus.read_state()  # never old data after a loss


def test_scan_lists_every_motor(emulator: Emulator) -> None:
    out, err = io.StringIO(), io.StringIO()
    assert scan(device=emulator.device_path, baud=BAUD, out=out, err=err) == 0
    lines = out.getvalue().splitlines()
    rows = {int(line.split()[0]): line.split()[1:] for line in lines[1:-1]}
    assert sorted(rows) == list(CONFIG.all_ids)
    assert rows[1] == ["2XL430-W250", "1090", "46"]
    assert rows[15] == ["XC330-T288", "1220", "52"]


def test_scan_refuses_bad_baud_and_missing_port(emulator: Emulator, tmp_path: Path) -> None:
    err = io.StringIO()
    assert scan(device=emulator.device_path, baud=250_000, out=io.StringIO(), err=err) == 2
    assert err.getvalue().count("\n") == 1 and "250000" in err.getvalue()
    err = io.StringIO()
    assert scan(device=str(tmp_path / "ttyUSB7"), baud=BAUD, out=io.StringIO(), err=err) == 2
    assert err.getvalue().count("\n") == 1 and "ttyUSB7" in err.getvalue()


def test_milr_scan_command_line(emulator: Emulator, capsys: pytest.CaptureFixture[str]) -> None:
    from server.cli import main

    assert main(["scan", "--device", emulator.device_path, "--baud", str(BAUD)]) == 0
    out = capsys.readouterr().out
    assert "XC330-T288" in out and "15 motor(s)" in out
    with pytest.raises(SystemExit) as refused:  # refused by the flag's own check, before any port opens
        main(["scan", "--device", emulator.device_path, "--baud", "1234"])
    assert refused.value.code == 2
    err = capsys.readouterr().err
    assert "milr scan: error: argument --baud: must be one of the Dynamixel rates" in err
    assert "got 1234" in err


def test_clear_multi_turn_brings_the_position_within_one_turn(bus: DynamixelBus, emulator: Emulator) -> None:
    bus.torque_on([11])
    bus.write_goals({11: 3 * 4096 + 100})
    # A generous deadline to finish the ~2.5 s move, not a timing claim: loaded CI boxes stall threads.
    deadline = time.monotonic() + 30.0
    while time.monotonic() < deadline:
        s = bus.read_state()[11]
        if s.position == 3 * 4096 + 100 and s.velocity == 0:
            break
        time.sleep(0.02)
    assert bus.read_state()[11].position == 3 * 4096 + 100
    bus.torque_off([11])
    bus.clear_multi_turn(11)
    assert bus.read_state()[11].position == 100


def test_deadlines_scale_with_the_baud_rate(emulator: Emulator) -> None:
    deadlines = {}
    for baud in (57_600, 1_000_000):
        b = DynamixelBus(device=emulator.device_path, baud=baud, motors={1: CONFIG.model_of(1)})
        b.open()
        try:
            deadlines[baud] = b.port.timeout_ms_for(tx_bytes=24, rx_bytes=210) - b.port.extra_latency_ms()
        finally:
            b.close()
    assert deadlines[1_000_000] == pytest.approx(234 * 10 / 1000)  # 10 bits per byte at 1 Mbps, in ms
    assert deadlines[57_600] == pytest.approx(deadlines[1_000_000] * 1_000_000 / 57_600)


def test_read_state_calls_between_between_the_group_reads_and_it_may_write(
    bus: DynamixelBus, emulator: Emulator
) -> None:
    """The hook an e-stop uses: called after one group's reply and before the next group's request,
    and a write it makes goes on the wire there (read back from the emulator's arrival order)."""
    received = emulator.keep_received()
    reads = (protocol.Instruction.SYNC_READ, protocol.Instruction.FAST_SYNC_READ)
    seen: list[int] = []
    xl = [mid for mid, model in bus.motors.items() if model.name == XL2430_W250.name]
    assert xl and len(bus.groups) == 2
    bus.torque_on(xl)
    _wait_until(lambda: all(emulator.motors[m].torque_on for m in xl), what="XL430 torque on")
    received.clear()

    def hook() -> None:
        seen.append(sum(r.instruction in reads for r in received))
        bus.torque_off(xl)

    bus.read_state(between=hook)
    assert seen == [1] * (len(bus.groups) - 1)  # after the first group's read, before any other
    order = [(r.instruction, int.from_bytes(r.address, "little")) for r in received]
    torque_off = (protocol.Instruction.SYNC_WRITE, 64)
    assert order.index(torque_off) == 1 and len(order) == len(bus.groups) + 1
    assert all(order[k][0] in reads for k in (0, 2))
    _wait_until(lambda: not any(emulator.motors[m].torque_on for m in xl), what="XL430 torque off")

    seen.clear()
    bus.read_state()
    assert seen == []
