"""Faults and warnings: what the user is told went wrong, naming the motor and what was attempted."""

from __future__ import annotations

import logging

from hardware.errors import HardwareAlertError, HardwareError
from server.core.state import Issue

log = logging.getLogger(__name__)

MAX_FAULTS = 8
"""Faults kept (newest last); a flapping fault does not grow the snapshot."""
MAX_WARNINGS = 32
"""Distinct warnings kept in the snapshot (each lives ``warning_ttl_s``)."""


def hardware_issue(exc: HardwareError, *, attempted: str) -> Issue:
    """The fault a hardware error stands for: its code, the motor, and what was being done."""
    what = getattr(exc, "attempted", None) or attempted
    mid = getattr(exc, "motor_id", None)
    msg = str(exc)
    if mid is not None and f"{mid}" not in msg:
        msg = f"motor {mid}: {msg}"
    if isinstance(exc, HardwareAlertError):
        msg += f" (hardware error bits 0x{exc.bits:02x})"
    return Issue(code=exc.code, message=f"{msg} [while: {what}]", motor_id=mid)


class IssueBoard:
    """Faults (kept until reset) and warnings (kept ``ttl_s``). Gait thread only; times passed in."""

    def __init__(self, *, ttl_s: float) -> None:
        self.ttl_s = ttl_s
        self.faults: tuple[Issue, ...] = ()
        self._warnings: list[tuple[Issue, float]] = []

    def fault(self, issue: Issue) -> bool:
        """Record a fault (logged once); True if it is new."""
        if issue in self.faults:
            return False
        log.error("fault: %s", issue.message)
        self.faults = (*self.faults, issue)[-MAX_FAULTS:]
        return True

    def clear_faults(self) -> None:
        self.faults = ()

    def clear_code(self, code: str) -> bool:
        """Drop the faults with ``code`` (a condition that is over); True if there were any."""
        kept = tuple(f for f in self.faults if f.code != code)
        cleared = len(kept) != len(self.faults)
        self.faults = kept
        return cleared

    def warn(
        self, code: str, message: str, motor_id: int | None = None, *, now: float, quiet: bool = False
    ) -> bool:
        """Show a warning until ``now + ttl_s`` (and log it, unless ``quiet``); True if it is new.

        A lasting condition warns every tick: one entry is kept and refreshed, or the snapshot and the
        log would grow by the loop rate.
        """
        issue = Issue(code, message, motor_id)
        expiry = now + self.ttl_s
        for k, (w, _) in enumerate(self._warnings):
            if w == issue:
                self._warnings[k] = (w, expiry)
                return False
        if not quiet:
            log.warning("%s", message)
        self._warnings = [*self._warnings, (issue, expiry)][-MAX_WARNINGS:]
        return True

    def warnings(self, now: float) -> tuple[Issue, ...]:
        """The warnings still live at ``now`` (expired ones are dropped)."""
        self._warnings = [(w, exp) for w, exp in self._warnings if exp > now]
        return tuple(w for w, _ in self._warnings)
