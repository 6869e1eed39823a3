"""The fault matrix: every injected fault in every mode, what the console must do, and how to recover.

One table drives both ``tests/test_fault_matrix.py`` and the table in ``docs/reliability.md``
(``python -m tests.fault_matrix`` prints it; a test checks the doc holds exactly that text)."""

from __future__ import annotations

import sys
from dataclasses import dataclass

MODES: tuple[str, ...] = ("idle", "running", "transitioning", "stopping", "estop")
"""The modes each fault is injected in."""

MOTOR = 7
"""The motor the motor-specific faults hit (joint 3's left cable with the default ID plan)."""


@dataclass(frozen=True)
class Fault:
    """One injected fault and what must follow."""

    key: str
    """Short name (test ids)."""
    what: str
    """What is injected, through the emulator (or the API, for the reboot)."""
    codes: tuple[str, ...]
    """Fault codes that may report it (the first is the expected one; a loaded bus may time out first)."""
    names_motor: bool
    """Whether the fault must name ``MOTOR``."""
    recovery: str
    """The documented recovery, as the operator does it."""
    moving_refused: bool = False
    """The command is refused while the body moves (409) and nothing changes."""
    silent_in_estop: bool = False
    """In e-stop nothing is driven, so nothing reports it; the reset recovers all the same."""


FAULTS: tuple[Fault, ...] = (
    Fault("drop", f"motor {MOTOR} stops answering (cut cable, dead servo)", ("motor_timeout",), True,
          "reconnect the motor; Reset"),
    Fault("crc", "every reply's CRC corrupted (noise on the line)", ("comm_error", "motor_timeout"), False,
          "remove the noise; Reset"),
    Fault("overload", f"motor {MOTOR} raises Hardware Error 0x20 (overload shutdown)", ("hardware_alert",),
          True, "Reboot the motor (it then reports motor_rebooted); Reset"),
    Fault("port", "the USB adapter is pulled", ("port_lost", "motor_timeout", "comm_error"), False,
          "plug it back; Reconnect; Reset"),
    Fault("latency", "replies arrive 200 ms late (a hub or a loaded host)", ("motor_timeout",), False,
          "remove the delay; Reset"),
    Fault("reboot", f"POST /api/motors/{MOTOR}/reboot", ("motor_rebooted",), True, "Reset",
          moving_refused=True),
    Fault("stall", "the host sends nothing for longer than the Bus Watchdog", ("bus_watchdog",), False,
          "Reset (it re-arms the watchdog)", silent_in_estop=True),
)


def expected(fault: Fault, mode: str) -> str:
    """The outcome in words, for the table."""
    if fault.moving_refused and mode in ("running", "transitioning", "stopping"):
        return "refused (409: stop first); nothing changes"
    if mode == "estop":
        if fault.silent_in_estop:
            return "stays estop, nothing to report; Reset recovers"
        return f"stays estop, fault `{fault.codes[0]}` listed"
    return f"fault `{fault.codes[0]}`" + (f" naming motor {MOTOR}" if fault.names_motor else "")


def table() -> str:
    """The Markdown table of ``docs/reliability.md``."""
    head = "| fault | " + " | ".join(MODES) + " | recovery |"
    rule = "|" + "---|" * (len(MODES) + 2)
    rows = [f"| {f.what} | " + " | ".join(expected(f, m) for m in MODES) + f" | {f.recovery} |"
            for f in FAULTS]
    return "\n".join([head, rule, *rows]) + "\n"


if __name__ == "__main__":
    sys.stdout.write(table())
