"""Fault injection for the emulator: what tests and `milr emulate` flags can break on purpose."""

from __future__ import annotations

import threading
from collections.abc import Callable


class Faults:
    """Injected faults, safe to change from any thread while the emulator runs.

    * :meth:`drop` a motor: it neither hears nor answers (a cut cable or dead servo).
    * :meth:`corrupt_crc_every`: flip the CRC of every k-th reply (noise on the line).
    * :meth:`set_hardware_error`: raise Hardware Error Status bits on a motor, as a real shutdown
      (torque off, alert bit on its every status until a Reboot).
    * :meth:`cap_speed`: a motor reaches only a fraction of its no-load speed (a worn gearbox, a sagging
      supply): it still answers and reports truthfully, it just falls behind a fast goal.
    * :attr:`latency_s`: extra delay before the replies to each instruction (USB or hub latency).
    """

    def __init__(self, *, on_hardware_error: Callable[[int, int], None],
                 on_speed_cap: Callable[[int, float], None] | None = None) -> None:
        # Guards the fault settings, read by the emulator thread at each reply.
        self._lock = threading.Lock()
        self._dropped: set[int] = set()
        self._crc_every = 0
        self._reply_count = 0
        self._latency_s = 0.0
        self._on_hardware_error = on_hardware_error
        self._on_speed_cap = on_speed_cap

    # --- dropped motors -----------------------------------------------------------------------

    def drop(self, motor_id: int) -> None:
        """Stop motor ``motor_id`` from hearing or answering anything."""
        with self._lock:
            self._dropped.add(int(motor_id))

    def restore(self, motor_id: int) -> None:
        """Undo :meth:`drop`."""
        with self._lock:
            self._dropped.discard(int(motor_id))

    def is_dropped(self, motor_id: int) -> bool:
        with self._lock:
            return motor_id in self._dropped

    @property
    def dropped(self) -> frozenset[int]:
        with self._lock:
            return frozenset(self._dropped)

    # --- CRC corruption -----------------------------------------------------------------------

    def corrupt_crc_every(self, k: int) -> None:
        """Corrupt the CRC of every ``k``-th reply packet (0 turns it off)."""
        if k < 0:
            raise ValueError(f"corrupt_crc_every: k must be >= 0, got {k}")
        with self._lock:
            self._crc_every = int(k)
            self._reply_count = 0

    def next_reply_corrupt(self) -> bool:
        """Count one reply; True when its CRC must be corrupted."""
        with self._lock:
            if self._crc_every <= 0:
                return False
            self._reply_count += 1
            return self._reply_count % self._crc_every == 0

    # --- hardware errors ----------------------------------------------------------------------

    def set_hardware_error(self, motor_id: int, bits: int = 0x20) -> None:
        """Raise Hardware Error Status ``bits`` (default 0x20 overload) on a motor."""
        if not 0 < bits <= 0xFF:
            raise ValueError(f"set_hardware_error: bits must be in 1..255, got {bits}")
        self._on_hardware_error(int(motor_id), int(bits))

    # --- speed caps ---------------------------------------------------------------------------

    def cap_speed(self, motor_id: int, fraction: float) -> None:
        """Let motor ``motor_id`` turn at most ``fraction`` (in (0, 1]; 1 removes the cap) of its no-load
        speed."""
        if not 0.0 < fraction <= 1.0:
            raise ValueError(f"cap_speed: fraction must be in (0, 1], got {fraction}")
        if self._on_speed_cap is None:
            raise RuntimeError("cap_speed: this emulator has no motors to cap")
        self._on_speed_cap(int(motor_id), float(fraction))

    # --- latency ------------------------------------------------------------------------------

    @property
    def latency_s(self) -> float:
        """Extra delay before each reply, seconds."""
        with self._lock:
            return self._latency_s

    @latency_s.setter
    def latency_s(self, value: float) -> None:
        if not value >= 0.0:
            raise ValueError(f"latency_s must be >= 0, got {value}")
        with self._lock:
            self._latency_s = float(value)
