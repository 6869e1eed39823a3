"""One log line per kind of refusal at most every few seconds, with a count of the ones held back.

Hostile input arrives as fast as an attacker can send it; a log line (or a traceback) per refused frame
would turn a flood into a disk and CPU problem of its own. :class:`RateLimitedLog` writes the first
refusal of a kind at once and then at most one line per ``interval_s``, saying how many were held back.
"""

from __future__ import annotations

import logging
import threading
import time
from collections.abc import Callable


class RateLimitedLog:
    """``warn(key, message, *args)``: logged at once, then at most once per ``interval_s`` per ``key``."""

    def __init__(self, logger: logging.Logger, *, interval_s: float = 5.0,
                 clock: Callable[[], float] = time.monotonic) -> None:
        self.logger = logger
        self.interval_s = interval_s
        self._clock = clock
        # Guards _last and _held: refusals are logged from several event loops and threads.
        self._lock = threading.Lock()
        self._last: dict[str, float] = {}
        self._held: dict[str, int] = {}
        self.refused = 0
        """Refusals seen in all (logged or held back)."""

    def warn(self, key: str, message: str, *args: object) -> bool:
        """Log ``message % args`` unless ``key`` was logged within ``interval_s``; True when written."""
        now = self._clock()
        with self._lock:
            self.refused += 1
            last = self._last.get(key)
            if last is not None and now - last < self.interval_s:
                self._held[key] = self._held.get(key, 0) + 1
                return False
            held = self._held.pop(key, 0)
            self._last[key] = now
        suffix = f" ({held} more like it in the last {self.interval_s:g} s not logged)" if held else ""
        self.logger.warning(message + "%s", *args, suffix)
        return True
