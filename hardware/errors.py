"""Typed hardware failures. Each names the motor and what was attempted."""

from __future__ import annotations


class HardwareError(Exception):
    """Base of every failure raised by the hardware layer."""

    code: str = "hardware_error"

    def __init__(self, message: str, *, motor_id: int | None = None, attempted: str | None = None) -> None:
        super().__init__(message)
        self.motor_id = motor_id
        self.attempted = attempted


class MotorTimeoutError(HardwareError):
    """A motor did not answer within the packet's timeout (after bounded retries)."""

    code = "motor_timeout"


class CommError(HardwareError):
    """A reply arrived but was unusable (bad CRC, wrong length, wrong ID)."""

    code = "comm_error"


class HardwareAlertError(HardwareError):
    """A motor set the alert bit; ``bits`` is its decoded Hardware Error Status (address 70)."""

    code = "hardware_alert"

    def __init__(
        self, message: str, *, motor_id: int, bits: int, attempted: str | None = None
    ) -> None:
        super().__init__(message, motor_id=motor_id, attempted=attempted)
        self.bits = bits


class ModelMismatchError(HardwareError):
    """The model number found at an ID is not the one the robot config expects."""

    code = "model_mismatch"

    def __init__(self, message: str, *, motor_id: int, expected: int, found: int) -> None:
        super().__init__(message, motor_id=motor_id, attempted="model check")
        self.expected = expected
        self.found = found


class PortLostError(HardwareError):
    """The serial port vanished or could not be opened."""

    code = "port_lost"


class NotCalibratedError(HardwareError):
    """The config holds no calibration zeros, so the backend refuses to move."""

    code = "not_calibrated"


class BusWatchdogError(HardwareError):
    """A motor's Bus Watchdog (98) fired: the host sent nothing for longer than the watchdog, so the
    motor stopped following goal positions (98 reads -1) until it is re-armed by a reset."""

    code = "bus_watchdog"

    def __init__(self, message: str, *, motor_id: int, tripped: tuple[int, ...], watchdog_ms: int,
                 attempted: str | None = None) -> None:
        super().__init__(message, motor_id=motor_id, attempted=attempted)
        self.tripped = tripped
        """Every motor whose watchdog read -1, ascending (``motor_id`` is the first)."""
        self.watchdog_ms = watchdog_ms
        """The watchdog that was armed, ms."""
