"""Gait-loop timing: the thread's scheduling, absolute deadlines, skipped periods, lateness statistics."""

from __future__ import annotations

import logging
import math
import time

import numpy as np

from hardware.backends import traits
from hardware.os_thread import request_realtime

log = logging.getLogger(__name__)


def gait_thread_scheduling(priority: int, *, time_scale: float, backend: str) -> str:
    """Ask for SCHED_FIFO at ``priority`` for the calling (gait) thread and log what it got.

    Only for a loop that keeps the wall clock's pace: a twin run faster (or in lockstep) computes
    physics without a pause, and at real-time priority it would starve the rest of the machine.
    """
    if time_scale > 1.0:
        got = f"normal priority (the loop runs {time_scale:g} times faster than the wall clock)"
    else:
        got = request_realtime(priority)
    refused = priority > 0 and not got.startswith("SCHED_FIFO")
    # On the robot a refused priority costs ticks under load: say so loudly there, quietly elsewhere.
    level = logging.WARNING if refused and traits(backend).real_hardware else logging.INFO
    log.log(level, "gait thread: %s", got)
    return got


def sleep_until(deadline: float) -> None:
    """Sleep until ``time.monotonic() >= deadline``.

    Linux hrtimers wake a plain sleep within tens of microseconds, so there is no busy final wait (a spin
    would cost CPU on a 2-core machine).
    """
    while True:
        remaining = deadline - time.monotonic()
        if remaining <= 0:
            return
        time.sleep(remaining)


def next_tick(k: int, *, t0: float, period: float, now: float) -> tuple[int, int]:
    """Index of the next tick to run after tick ``k`` finished at ``now``, and how many were skipped.

    A tick that ends past the next deadline does not bunch the missed ones up: every deadline already in
    the past is skipped (and counted), and the loop waits for the first deadline still ahead.
    """
    nxt = k + 1
    if now > t0 + nxt * period:
        first_ahead = math.floor((now - t0) / period) + 1
        return first_ahead, first_ahead - nxt
    return nxt, 0


def tick_lateness(*, start: float, end: float, deadline: float, period: float, skipped: int) -> float:
    """How late a tick was: its start past its deadline, or, when it overran and periods were skipped,
    its end past the next deadline it missed. Without the second case a 1 s stall would show as skipped
    periods and no lateness, since the tick after it starts on time."""
    if skipped:
        return end - (deadline + period)
    return start - deadline


class LoopStats:
    """Ring buffers of tick start times and lateness; cheap to update every tick."""

    def __init__(self, *, nominal_rate_hz: float, window: int = 1000) -> None:
        self.nominal_rate_hz = nominal_rate_hz
        self._lateness = np.zeros(window)
        self._starts = np.zeros(window)
        self._n = 0
        self._window = window
        self.overruns = 0
        self.lateness_max_s = 0.0
        # Percentiles cost ~20 us on 1000 samples: recompute a few times a second, not every tick.
        self._cached: tuple[float, float, float, float] = (0.0, 0.0, 0.0, 0.0)
        self._last_compute_n = 0

    def record(self, *, start: float, lateness: float, skipped: int) -> None:
        i = self._n % self._window
        self._lateness[i] = lateness
        self._starts[i] = start
        self._n += 1
        self.overruns += skipped
        self.lateness_max_s = max(self.lateness_max_s, lateness)

    @property
    def count(self) -> int:
        return self._n

    def summary(self) -> tuple[float, float, float, float]:
        """(achieved rate Hz, lateness p50 s, p99 s, max s) over the window (its last ``window`` ticks)."""
        if self._n - self._last_compute_n >= 20 or self._last_compute_n == 0:
            n = min(self._n, self._window)
            if n >= 2:
                lat = self._lateness[:n] if self._n <= self._window else self._lateness
                p50, p99 = np.percentile(lat, [50, 99])
                newest = self._starts[(self._n - 1) % self._window]
                oldest = self._starts[self._n % self._window] if self._n > self._window else self._starts[0]
                span = newest - oldest
                rate = (n - 1) / span if span > 0 else 0.0
                self._cached = (float(rate), float(p50), float(p99), float(lat.max()))
                self._last_compute_n = self._n
        return self._cached
