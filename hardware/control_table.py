"""Per-model Dynamixel control tables: the one source of truth for the bus and the emulator.

Addresses, sizes, defaults and ranges follow the ROBOTIS e-manual pages of the XC330-T288-T
(model 1220), the XC330-M288-T (model 1240) and the 2XL430-W250-T (model 1090). Item names
follow the e-manual's data names in lerobot style (``Present_Position``).

Address 126 differs between the families: ``Present_Current`` (1 mA, signed) on the XC330,
``Present_Load`` (0.1 %, signed) on the 2XL430, which has no current sensor. Use
:func:`MotorModel.item_at` or :data:`LOAD_OR_CURRENT_ADDRESS` when either will do.
"""

from __future__ import annotations

import itertools
import math
from collections.abc import Iterable, Mapping
from dataclasses import dataclass, field
from types import MappingProxyType
from typing import Literal

# The no-load speeds (e-manual, 12 V) are kinematics' facts too (feasibility, transition limits): one copy.
from kinematics.motors import MOTOR_NO_LOAD_RPM

TICKS_PER_REV = 4096
"""Encoder ticks per output revolution (12-bit absolute encoder) on all three models."""

RAD_PER_TICK = 2.0 * math.pi / TICKS_PER_REV
"""Output shaft radians per position tick."""

VELOCITY_UNIT_RPM = 0.229
"""One unit of Present/Goal/Profile Velocity, Velocity Limit and Moving Threshold, in rev/min."""

PROFILE_ACCELERATION_UNIT_RPM2 = 214.577
"""One unit of Profile Acceleration (velocity-based profile), in rev/min^2."""

RETURN_DELAY_UNIT_S = 2e-6
"""One unit of Return Delay Time (9): 2 us."""

BUS_WATCHDOG_UNIT_S = 0.020
"""One unit of Bus Watchdog (98): 20 ms."""

EXTENDED_POSITION_LIMIT = 1_048_575
"""Goal Position range (+-) in extended position mode (Operating Mode 4)."""

LOAD_OR_CURRENT_ADDRESS = 126
"""Present Current on the XC330, Present Load on the 2XL430."""

BAUD_RATES: Mapping[int, int] = MappingProxyType(
    {
        0: 9_600,
        1: 57_600,
        2: 115_200,
        3: 1_000_000,
        4: 2_000_000,
        5: 3_000_000,
        6: 4_000_000,
        7: 4_500_000,
    }
)
"""Baud Rate (8) register value -> bits per second."""

BAUD_REGISTER_BY_RATE: Mapping[int, int] = MappingProxyType({v: k for k, v in BAUD_RATES.items()})
"""Bits per second -> Baud Rate (8) register value."""


class OperatingMode:
    """Operating Mode (11) values."""

    CURRENT = 0
    VELOCITY = 1
    POSITION = 3
    EXTENDED_POSITION = 4
    CURRENT_BASED_POSITION = 5
    PWM = 16


class HardwareErrorBit:
    """Hardware Error Status (70) bits (also the Shutdown (63) mask)."""

    INPUT_VOLTAGE = 0x01
    OVERHEATING = 0x04
    MOTOR_ENCODER = 0x08
    ELECTRICAL_SHOCK = 0x10
    OVERLOAD = 0x20


HARDWARE_ERROR_BITS: Mapping[int, str] = MappingProxyType(
    {
        HardwareErrorBit.INPUT_VOLTAGE: "input voltage error",
        HardwareErrorBit.OVERHEATING: "overheating error",
        HardwareErrorBit.MOTOR_ENCODER: "motor encoder error",
        HardwareErrorBit.ELECTRICAL_SHOCK: "electrical shock error",
        HardwareErrorBit.OVERLOAD: "overload error",
    }
)
"""Hardware Error Status bit -> e-manual name."""


def describe_hardware_error(bits: int) -> str:
    """Human-readable list of the set Hardware Error Status bits, e.g. ``"overload error"``."""
    names = [name for bit, name in HARDWARE_ERROR_BITS.items() if bits & bit]
    unknown = bits & ~sum(HARDWARE_ERROR_BITS)
    if unknown:
        names.append(f"unknown bits 0x{unknown:02X}")
    return ", ".join(names) if names else "no error"


Access = Literal["R", "RW"]
Area = Literal["EEPROM", "RAM"]
RangeRule = Literal["symmetric", "position"]


@dataclass(frozen=True)
class ControlItem:
    """One entry of a control table."""

    name: str
    """Data name, lerobot style (``Goal_Position``)."""
    address: int
    """Start address in the control table."""
    size: int
    """Width in bytes: 1, 2 or 4 (little endian on the wire)."""
    signed: bool
    """Two's complement value (positions, velocities, currents, loads)."""
    unit: str
    """Physical unit of one count, e.g. ``"0.229 rev/min"``; ``""`` for plain numbers and flags."""
    access: Access
    """``"R"`` read only, ``"RW"`` read and write."""
    area: Area
    """``"EEPROM"`` items are write-locked while Torque Enable is 1; ``"RAM"`` items reset on reboot."""
    default: int = 0
    """Initial value after power-up or reboot (present values: the emulator's starting value)."""
    min: int | None = None
    """Lowest value a write accepts (None: no fixed bound, see ``range_rule``)."""
    max: int | None = None
    """Highest value a write accepts (None: no fixed bound, see ``range_rule``)."""
    range_rule: RangeRule | None = None
    """Range that depends on other items: ``"symmetric"`` = +-value of ``range_ref``;
    ``"position"`` = Min..Max Position Limit in position mode, +-EXTENDED_POSITION_LIMIT in
    extended position mode."""
    range_ref: str | None = None
    """Item that bounds a ``"symmetric"`` range (e.g. ``PWM_Limit`` for ``Goal_PWM``)."""

    @property
    def writable(self) -> bool:
        return self.access == "RW"

    @property
    def end(self) -> int:
        """First address after this item."""
        return self.address + self.size

    def to_bytes(self, value: int) -> bytes:
        """Little-endian encoding; raises ValueError naming the item if the value does not fit."""
        try:
            return int(value).to_bytes(self.size, "little", signed=self.signed)
        except OverflowError:
            bits = self.size * 8
            lo, hi = (-(1 << (bits - 1)), (1 << (bits - 1)) - 1) if self.signed else (0, (1 << bits) - 1)
            raise ValueError(
                f"{self.name}: value {value} does not fit {self.size} byte(s) ({lo}..{hi})"
            ) from None

    def from_bytes(self, data: bytes | bytearray | memoryview) -> int:
        """Decode exactly ``size`` little-endian bytes."""
        if len(data) != self.size:
            raise ValueError(f"{self.name}: expected {self.size} byte(s), got {len(data)}")
        return int.from_bytes(bytes(data), "little", signed=self.signed)


@dataclass(frozen=True)
class MotorModel:
    """A Dynamixel model: its control table and the facts the bus and emulator need."""

    number: int
    """Model Number (address 0)."""
    name: str
    """Marketing name, e.g. ``"XC330-T288"``."""
    table: Mapping[str, ControlItem]
    """Item name -> item, in address order."""
    firmware_version: int
    """Firmware Version (6) the emulator reports."""
    fast_sync_read_min_firmware: int | None
    """First firmware that supports Fast Sync Read / Fast Bulk Read; None = never."""
    no_load_speed_rpm: float
    """No-load output speed at ``rated_voltage_v``, rev/min (e-manual specification)."""
    rated_voltage_v: float
    """Supply voltage the speed refers to: 12 V where the model takes it, else its maximum."""
    max_baud_register: int
    """Highest Baud Rate (8) register value the model accepts."""
    operating_modes: frozenset[int]
    """Operating Mode (11) values the model accepts."""
    has_current_sensor: bool
    """True: address 126 is Present Current (mA). False: Present Load (0.1 %)."""
    rad_per_tick: float = RAD_PER_TICK
    """Output radians per position tick."""
    velocity_unit_rpm: float = VELOCITY_UNIT_RPM
    """rev/min per velocity count."""
    _by_address: Mapping[int, ControlItem] = field(init=False, repr=False, compare=False)

    def __post_init__(self) -> None:
        object.__setattr__(self, "table", MappingProxyType(dict(self.table)))
        object.__setattr__(
            self, "_by_address", MappingProxyType({it.address: it for it in self.table.values()})
        )

    @property
    def supports_fast_sync_read(self) -> bool:
        """Fast Sync Read (0x8A) at ``firmware_version``."""
        return self.supports_fast_sync_read_at(self.firmware_version)

    def supports_fast_sync_read_at(self, firmware: int) -> bool:
        m = self.fast_sync_read_min_firmware
        return m is not None and firmware >= m

    @property
    def max_speed_ticks_per_s(self) -> float:
        """No-load speed in position ticks per second."""
        return self.no_load_speed_rpm / 60.0 * TICKS_PER_REV

    @property
    def max_speed_rad_s(self) -> float:
        """No-load speed in output rad/s."""
        return self.no_load_speed_rpm * 2.0 * math.pi / 60.0

    @property
    def load_item(self) -> ControlItem:
        """The item at address 126 (Present_Current or Present_Load)."""
        return self._by_address[LOAD_OR_CURRENT_ADDRESS]

    def item(self, name: str) -> ControlItem:
        """Look an item up by name; KeyError names the model and the item."""
        try:
            return self.table[name]
        except KeyError:
            raise KeyError(f"{self.name} (model {self.number}) has no control table item {name!r}") from None

    def item_at(self, address: int) -> ControlItem | None:
        """The item starting at ``address``, or None."""
        return self._by_address.get(address)

    def has(self, name: str) -> bool:
        return name in self.table


def _table(items: Iterable[ControlItem]) -> dict[str, ControlItem]:
    ordered = sorted(items, key=lambda it: it.address)
    for a, b in itertools.pairwise(ordered):
        if a.end > b.address:
            raise ValueError(f"control table items overlap: {a.name} and {b.name}")
    return {it.name: it for it in ordered}


def _e(name: str, addr: int, size: int, default: int, lo: int | None, hi: int | None, unit: str = "",
       *, access: Access = "RW", signed: bool = False) -> ControlItem:
    return ControlItem(name, addr, size, signed, unit, access, "EEPROM", default, lo, hi)


def _r(name: str, addr: int, size: int, default: int = 0, lo: int | None = None, hi: int | None = None,
       unit: str = "", *, access: Access = "RW", signed: bool = False, range_rule: RangeRule | None = None,
       range_ref: str | None = None) -> ControlItem:
    return ControlItem(name, addr, size, signed, unit, access, "RAM", default, lo, hi, range_rule, range_ref)


_V = f"{VELOCITY_UNIT_RPM} rev/min"


def _common_eeprom(*, model_number: int, firmware: int, max_baud: int, drive_mode_max: int,
                   protocol_range: tuple[int, int], temp_limit: int, volt_max: int, volt_min: int,
                   volt_range: tuple[int, int], velocity_limit: int, velocity_limit_max: int
                   ) -> list[ControlItem]:
    return [
        _e("Model_Number", 0, 2, model_number, None, None, access="R"),
        _e("Model_Information", 2, 4, 0, None, None, access="R"),
        _e("Firmware_Version", 6, 1, firmware, None, None, access="R"),
        _e("ID", 7, 1, 1, 0, 252),
        _e("Baud_Rate", 8, 1, 1, 0, max_baud),
        _e("Return_Delay_Time", 9, 1, 250, 0, 254, "2 us"),
        _e("Drive_Mode", 10, 1, 0, 0, drive_mode_max),
        _e("Operating_Mode", 11, 1, OperatingMode.POSITION, 0, 16),
        _e("Secondary_ID", 12, 1, 255, 0, 255),
        _e("Protocol_Type", 13, 1, 2, *protocol_range),
        _e("Homing_Offset", 20, 4, 0, -1_044_479, 1_044_479, "1 pulse", signed=True),
        _e("Moving_Threshold", 24, 4, 10, 0, 1023, _V),
        _e("Temperature_Limit", 31, 1, temp_limit, 0, 100, "1 degC"),
        _e("Max_Voltage_Limit", 32, 2, volt_max, *volt_range, "0.1 V"),
        _e("Min_Voltage_Limit", 34, 2, volt_min, *volt_range, "0.1 V"),
        _e("PWM_Limit", 36, 2, 885, 0, 885, "0.113 %"),
        _e("Velocity_Limit", 44, 4, velocity_limit, 0, velocity_limit_max, _V),
        _e("Max_Position_Limit", 48, 4, 4095, 0, 4095, "1 pulse"),
        _e("Min_Position_Limit", 52, 4, 0, 0, 4095, "1 pulse"),
        _e("Shutdown", 63, 1, 0x34, 0, 0xFF),
    ]


def _common_ram(*, gains: tuple[int, int, int, int, int]) -> list[ControlItem]:
    vi, vp, pd, pi, pp = gains
    return [
        _r("Torque_Enable", 64, 1, 0, 0, 1),
        _r("LED", 65, 1, 0, 0, 1),
        _r("Status_Return_Level", 68, 1, 2, 0, 2),
        _r("Registered_Instruction", 69, 1, 0, access="R"),
        _r("Hardware_Error_Status", 70, 1, 0, access="R"),
        _r("Velocity_I_Gain", 76, 2, vi, 0, 16_383),
        _r("Velocity_P_Gain", 78, 2, vp, 0, 16_383),
        _r("Position_D_Gain", 80, 2, pd, 0, 16_383),
        _r("Position_I_Gain", 82, 2, pi, 0, 16_383),
        _r("Position_P_Gain", 84, 2, pp, 0, 16_383),
        _r("Feedforward_2nd_Gain", 88, 2, 0, 0, 16_383),
        _r("Feedforward_1st_Gain", 90, 2, 0, 0, 16_383),
        # 0 disables; the firmware itself writes -1 (0xFF) when the watchdog fires.
        _r("Bus_Watchdog", 98, 1, 0, 0, 127, "20 ms", signed=True),
        _r("Goal_PWM", 100, 2, 0, unit="0.113 %", signed=True, range_rule="symmetric", range_ref="PWM_Limit"),
        _r("Goal_Velocity", 104, 4, 0, unit=_V, signed=True, range_rule="symmetric",
           range_ref="Velocity_Limit"),
        _r("Profile_Acceleration", 108, 4, 0, 0, 32_767, f"{PROFILE_ACCELERATION_UNIT_RPM2} rev/min^2"),
        _r("Profile_Velocity", 112, 4, 0, 0, 32_767, _V),
        _r("Goal_Position", 116, 4, 0, unit="1 pulse", signed=True, range_rule="position"),
        _r("Realtime_Tick", 120, 2, 0, unit="1 ms", access="R"),
        _r("Moving", 122, 1, 0, access="R"),
        _r("Moving_Status", 123, 1, 0, access="R"),
        _r("Present_PWM", 124, 2, 0, unit="0.113 %", access="R", signed=True),
        _r("Present_Velocity", 128, 4, 0, unit=_V, access="R", signed=True),
        _r("Present_Position", 132, 4, 0, unit="1 pulse", access="R", signed=True),
        _r("Velocity_Trajectory", 136, 4, 0, unit=_V, access="R", signed=True),
        _r("Position_Trajectory", 140, 4, 0, unit="1 pulse", access="R", signed=True),
        _r("Present_Input_Voltage", 144, 2, 120, unit="0.1 V", access="R"),
        _r("Present_Temperature", 146, 1, 30, unit="1 degC", access="R"),
    ]


_XC330_FIRMWARE = 52
_XC330_FAST_SYNC_FROM = 46
_XC330_MODES = frozenset({0, 1, 3, 4, 5, 16})


def _xc330(*, number: int, name: str, volt: tuple[int, int, int, int], current_limit: int,
           velocity_limit: int, gains: tuple[int, int, int, int, int], pwm_slope: int,
           no_load_rpm: float, rated_v: float, input_voltage: int) -> MotorModel:
    vmax, vmin, vlo, vhi = volt
    eeprom = [
        *_common_eeprom(
            model_number=number, firmware=_XC330_FIRMWARE, max_baud=6, drive_mode_max=5,
            protocol_range=(2, 22), temp_limit=70, volt_max=vmax, volt_min=vmin, volt_range=(vlo, vhi),
            velocity_limit=velocity_limit, velocity_limit_max=2047,
        ),
        _e("Current_Limit", 38, 2, current_limit, 0, current_limit, "1 mA"),
        _e("Startup_Configuration", 60, 1, 0, 0, 3),
        _e("PWM_Slope", 62, 1, pwm_slope, 1, 255),
    ]
    ram = [
        *(
            it
            if it.name != "Present_Input_Voltage"
            else _r(it.name, 144, 2, input_voltage, unit="0.1 V", access="R")
            for it in _common_ram(gains=gains)
        ),
        _r("Goal_Current", 102, 2, 0, unit="1 mA", signed=True, range_rule="symmetric",
           range_ref="Current_Limit"),
        _r("Present_Current", 126, 2, 0, unit="1 mA", access="R", signed=True),
        _r("Backup_Ready", 147, 1, 0, access="R"),
    ]
    return MotorModel(
        number=number, name=name, table=_table(eeprom + ram), firmware_version=_XC330_FIRMWARE,
        fast_sync_read_min_firmware=_XC330_FAST_SYNC_FROM, no_load_speed_rpm=no_load_rpm,
        rated_voltage_v=rated_v, max_baud_register=6, operating_modes=_XC330_MODES, has_current_sensor=True,
    )


XC330_T288 = _xc330(
    number=1220, name="XC330-T288", volt=(140, 55, 55, 140), current_limit=910, velocity_limit=320,
    gains=(1200, 40, 0, 0, 900), pwm_slope=255, no_load_rpm=MOTOR_NO_LOAD_RPM["XC330-T288"], rated_v=12.0,
    input_voltage=120,
)
"""XC330-T288-T: rolling-base motor (12 V, 71 rev/min no load)."""

XC330_M288 = _xc330(
    number=1240, name="XC330-M288", volt=(70, 35, 31, 70), current_limit=2352, velocity_limit=350,
    gains=(1600, 50, 500, 0, 1100), pwm_slope=140, no_load_rpm=97.0, rated_v=6.0, input_voltage=50,
)
"""XC330-M288-T: 5 V variant (no 12 V rating: 97 rev/min at its 6 V maximum)."""


def _xl2430() -> MotorModel:
    number = 1090
    firmware = 46
    eeprom = _common_eeprom(
        model_number=number, firmware=firmware, max_baud=7,
        # Drive Mode bits 0 (reverse), 2 (time-based profile), 3 (torque on by goal update) as on the
        # other X-series; an older e-manual revision lists the range as 0 ~ 1.
        drive_mode_max=13, protocol_range=(1, 2), temp_limit=72, volt_max=140, volt_min=60,
        volt_range=(60, 140), velocity_limit=250, velocity_limit_max=1023,
    )
    ram = [
        *_common_ram(gains=(1800, 100, 2000, 0, 640)),
        _r("Present_Load", 126, 2, 0, -1000, 1000, "0.1 %", access="R", signed=True),
    ]
    return MotorModel(
        number=number, name="2XL430-W250", table=_table(eeprom + ram), firmware_version=firmware,
        fast_sync_read_min_firmware=None, no_load_speed_rpm=MOTOR_NO_LOAD_RPM["2XL430-W250"],
        rated_voltage_v=12.0, max_baud_register=7,
        operating_modes=frozenset({1, 3, 4, 16}), has_current_sensor=False,
    )


XL2430_W250 = _xl2430()
"""2XL430-W250-T: one axis of the dual-axis cable servo (12 V, 61 rev/min no load, no Fast Sync Read)."""

MODELS_BY_NUMBER: Mapping[int, MotorModel] = MappingProxyType(
    {m.number: m for m in (XC330_T288, XC330_M288, XL2430_W250)}
)
"""Model Number -> model."""

MODELS_BY_NAME: Mapping[str, MotorModel] = MappingProxyType({m.name: m for m in MODELS_BY_NUMBER.values()})
"""Model name -> model."""


def model_by_number(number: int) -> MotorModel:
    """The model for a Model Number; KeyError lists the known ones."""
    try:
        return MODELS_BY_NUMBER[number]
    except KeyError:
        known = ", ".join(f"{m.number} ({m.name})" for m in MODELS_BY_NUMBER.values())
        raise KeyError(f"unknown Dynamixel model number {number}; known: {known}") from None


_WATCHDOG_STEP_MS = round(BUS_WATCHDOG_UNIT_S * 1000)
_WATCHDOG_MAX_UNITS = max(m.item("Bus_Watchdog").max or 0 for m in MODELS_BY_NUMBER.values())


def watchdog_units(ms: float, *, field: str = "watchdog_ms") -> int:
    """Bus Watchdog (98) register value for a timeout of ``ms``: 20 ms units, 0 (off) to 127.

    ValueError names ``field``, the bound and the value for anything the register cannot hold exactly
    (rounding 10 ms to 0 would silently switch the watchdog off).
    """
    top = _WATCHDOG_MAX_UNITS * _WATCHDOG_STEP_MS
    number = isinstance(ms, int | float) and not isinstance(ms, bool)
    if not number or ms % _WATCHDOG_STEP_MS or not 0 <= ms <= top:
        raise ValueError(f"{field}: must be a multiple of {_WATCHDOG_STEP_MS} ms in 0..{top}, got {ms!r}")
    return int(ms // _WATCHDOG_STEP_MS)
