"""Control tables against the e-manual's tables (XC330-T288, XC330-M288, 2XL430-W250)."""

from __future__ import annotations

import math

import pytest

from hardware.control_table import (
    BAUD_RATES,
    HARDWARE_ERROR_BITS,
    MODELS_BY_NUMBER,
    XC330_M288,
    XC330_T288,
    XL2430_W250,
    MotorModel,
    describe_hardware_error,
    model_by_number,
)

pytestmark = pytest.mark.unit

# (name, address, size, signed, access) from the e-manual control tables, common to all three.
COMMON = [
    ("Model_Number", 0, 2, False, "R"), ("Model_Information", 2, 4, False, "R"),
    ("Firmware_Version", 6, 1, False, "R"), ("ID", 7, 1, False, "RW"), ("Baud_Rate", 8, 1, False, "RW"),
    ("Return_Delay_Time", 9, 1, False, "RW"), ("Drive_Mode", 10, 1, False, "RW"),
    ("Operating_Mode", 11, 1, False, "RW"), ("Secondary_ID", 12, 1, False, "RW"),
    ("Protocol_Type", 13, 1, False, "RW"), ("Homing_Offset", 20, 4, True, "RW"),
    ("Moving_Threshold", 24, 4, False, "RW"), ("Temperature_Limit", 31, 1, False, "RW"),
    ("Max_Voltage_Limit", 32, 2, False, "RW"), ("Min_Voltage_Limit", 34, 2, False, "RW"),
    ("PWM_Limit", 36, 2, False, "RW"), ("Velocity_Limit", 44, 4, False, "RW"),
    ("Max_Position_Limit", 48, 4, False, "RW"), ("Min_Position_Limit", 52, 4, False, "RW"),
    ("Shutdown", 63, 1, False, "RW"), ("Torque_Enable", 64, 1, False, "RW"), ("LED", 65, 1, False, "RW"),
    ("Status_Return_Level", 68, 1, False, "RW"), ("Registered_Instruction", 69, 1, False, "R"),
    ("Hardware_Error_Status", 70, 1, False, "R"), ("Velocity_I_Gain", 76, 2, False, "RW"),
    ("Velocity_P_Gain", 78, 2, False, "RW"), ("Position_D_Gain", 80, 2, False, "RW"),
    ("Position_I_Gain", 82, 2, False, "RW"), ("Position_P_Gain", 84, 2, False, "RW"),
    ("Feedforward_2nd_Gain", 88, 2, False, "RW"), ("Feedforward_1st_Gain", 90, 2, False, "RW"),
    ("Bus_Watchdog", 98, 1, True, "RW"), ("Goal_PWM", 100, 2, True, "RW"),
    ("Goal_Velocity", 104, 4, True, "RW"),
    ("Profile_Acceleration", 108, 4, False, "RW"), ("Profile_Velocity", 112, 4, False, "RW"),
    ("Goal_Position", 116, 4, True, "RW"), ("Realtime_Tick", 120, 2, False, "R"),
    ("Moving", 122, 1, False, "R"),
    ("Moving_Status", 123, 1, False, "R"), ("Present_PWM", 124, 2, True, "R"),
    ("Present_Velocity", 128, 4, True, "R"), ("Present_Position", 132, 4, True, "R"),
    ("Velocity_Trajectory", 136, 4, True, "R"), ("Position_Trajectory", 140, 4, True, "R"),
    ("Present_Input_Voltage", 144, 2, False, "R"), ("Present_Temperature", 146, 1, False, "R"),
]
MODELS = [XC330_T288, XC330_M288, XL2430_W250]


@pytest.mark.parametrize("model", MODELS, ids=lambda m: m.name)
def test_common_items(model: MotorModel) -> None:
    for name, address, size, signed, access in COMMON:
        it = model.item(name)
        assert (it.address, it.size, it.signed, it.access) == (address, size, signed, access), name
        assert it.area == ("EEPROM" if address < 64 else "RAM"), name
        assert model.item_at(address) is it


def test_address_126_and_current_items_differ_by_family() -> None:
    for xc in (XC330_T288, XC330_M288):
        assert xc.load_item.name == "Present_Current" and xc.load_item.signed and xc.load_item.unit == "1 mA"
        assert xc.item("Current_Limit").address == 38 and xc.item("Goal_Current").address == 102
        assert xc.has_current_sensor
    assert XL2430_W250.load_item.name == "Present_Load" and XL2430_W250.load_item.unit == "0.1 %"
    assert not XL2430_W250.has("Current_Limit") and not XL2430_W250.has("Goal_Current")
    with pytest.raises(KeyError, match=r"2XL430-W250 .* no control table item 'Goal_Current'"):
        XL2430_W250.item("Goal_Current")


def test_defaults_from_the_emanual() -> None:
    assert XC330_T288.item("Return_Delay_Time").default == 250
    assert XC330_T288.item("Current_Limit").default == 910
    assert XC330_M288.item("Current_Limit").default == 2352
    assert XC330_T288.item("Velocity_Limit").default == 320
    assert XL2430_W250.item("Velocity_Limit").default == 250
    assert XL2430_W250.item("Temperature_Limit").default == 72
    assert XL2430_W250.item("Min_Voltage_Limit").default == 60
    assert XC330_M288.item("Max_Voltage_Limit").default == 70
    assert all(m.item("Operating_Mode").default == 3 for m in MODELS)
    assert all(m.item("Shutdown").default == 0x34 for m in MODELS)
    assert XL2430_W250.item("Position_P_Gain").default == 640
    assert XC330_T288.item("Position_P_Gain").default == 900


def test_models_and_their_facts() -> None:
    assert {n: m.name for n, m in MODELS_BY_NUMBER.items()} == {
        1220: "XC330-T288", 1240: "XC330-M288", 1090: "2XL430-W250"}
    assert XC330_T288.supports_fast_sync_read and XC330_T288.fast_sync_read_min_firmware == 46
    assert not XC330_T288.supports_fast_sync_read_at(45)
    assert not XL2430_W250.supports_fast_sync_read and not XL2430_W250.supports_fast_sync_read_at(99)
    assert XL2430_W250.rad_per_tick == pytest.approx(2 * math.pi / 4096)
    assert XL2430_W250.velocity_unit_rpm == 0.229
    assert XL2430_W250.max_speed_rad_s == pytest.approx(61 * 2 * math.pi / 60)
    assert XC330_T288.no_load_speed_rpm == 71 and XC330_T288.rated_voltage_v == 12
    assert (XC330_T288.max_baud_register, XL2430_W250.max_baud_register) == (6, 7)
    with pytest.raises(KeyError, match="unknown Dynamixel model number 1030"):
        model_by_number(1030)


def test_baud_map_and_error_bits() -> None:
    assert BAUD_RATES == {0: 9600, 1: 57600, 2: 115200, 3: 1_000_000, 4: 2_000_000, 5: 3_000_000,
                          6: 4_000_000, 7: 4_500_000}
    assert set(HARDWARE_ERROR_BITS) == {0x01, 0x04, 0x08, 0x10, 0x20}
    assert describe_hardware_error(0x24) == "overheating error, overload error"
    assert describe_hardware_error(0) == "no error"
    assert "unknown bits 0x02" in describe_hardware_error(0x02)


def test_item_codec_names_the_item_on_overflow() -> None:
    it = XL2430_W250.item("Goal_Position")
    assert it.from_bytes(it.to_bytes(-131073)) == -131073
    assert it.to_bytes(-131073) == bytes.fromhex("FF FF FD FF")
    with pytest.raises(ValueError, match="LED: value 300 does not fit 1 byte"):
        XL2430_W250.item("LED").to_bytes(300)
