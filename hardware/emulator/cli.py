"""`milr emulate` (and `python -m hardware.emulator`): the MILR robot's bus on a pty until SIGINT/SIGTERM."""

from __future__ import annotations

import argparse
import signal
import sys
import threading
from collections.abc import Sequence
from pathlib import Path

from hardware.control_table import BAUD_REGISTER_BY_RATE, HardwareErrorBit
from hardware.emulator.core import REALTIME_PRIORITY
from hardware.os_thread import check_realtime_priority, freeze_startup_heap

MAX_LATENCY_MS = 1000.0
"""The longest reply delay the emulator injects, ms (a second is past every deadline of the bus)."""
SIGNAL_POLL_S = 0.05
"""How often the main thread looks at the signals its handlers noted, s (the latency of Ctrl-C)."""


def run_emulator(*, baud: int, config_path: Path | None, drop_motor: Sequence[int], corrupt_crc_every: int,
                 overload_motor: Sequence[int], latency_ms: float, no_pacing: bool,
                 realtime_priority: int = REALTIME_PRIORITY, freeze_heap: bool = False,
                 stop_event: threading.Event | None = None) -> int:
    """Start the MILR emulator, print its device path, serve until SIGINT/SIGTERM (or ``stop_event``).

    Prints ``MILR emulator: 15 motors on /dev/pts/N at 1000000 baud`` and ``DEVICE=/dev/pts/N``
    (for scripts) on stdout. SIGUSR1 pulls the port (prints ``PULLED``); the next SIGUSR1 plugs a
    new pty in (prints a new ``DEVICE=`` line; the stable link follows). Returns 0 on a clean stop,
    2 on bad arguments (message on stderr). ``freeze_heap`` (the command lines set it) hides the started
    emulator's objects from the garbage collector, for a process that runs nothing else.
    """
    from hardware.emulator.milr import milr_emulator
    from hardware.emulator.process import die_with_parent

    die_with_parent()  # only when started by EmulatorProcess (it sets the parent's pid)

    if baud not in BAUD_REGISTER_BY_RATE:
        print(f"milr emulate: --baud {baud} is not a Dynamixel rate {sorted(BAUD_REGISTER_BY_RATE)}",
              file=sys.stderr)
        return 2
    if corrupt_crc_every < 0:
        print(f"milr emulate: --corrupt-crc-every must be >= 0, got {corrupt_crc_every}", file=sys.stderr)
        return 2
    if not 0 <= latency_ms <= MAX_LATENCY_MS:  # also refuses nan and inf
        print(f"milr emulate: --latency-ms must be in [0, {MAX_LATENCY_MS:g}] ms (a second is past every "
              f"deadline), got {latency_ms}", file=sys.stderr)
        return 2
    try:
        check_realtime_priority(realtime_priority, field="--realtime-priority")
    except ValueError as exc:
        print(f"milr emulate: {exc}", file=sys.stderr)
        return 2
    config = None
    if config_path is not None:
        from hardware.config import load_config

        try:
            config = load_config(Path(config_path))
        except ValueError as exc:
            print(f"milr emulate: {exc}", file=sys.stderr)
            return 2
    emulator = milr_emulator(config, baud=baud, pacing=not no_pacing, start=False,
                             realtime_priority=realtime_priority)
    known = sorted(emulator.motors)
    for flag, ids in (("--drop-motor", drop_motor), ("--overload-motor", overload_motor)):
        for mid in ids:
            if mid not in emulator.motors:
                print(f"milr emulate: {flag} {mid}: no such motor ID (IDs {known})", file=sys.stderr)
                return 2
    stop = stop_event or threading.Event()

    def toggle_port() -> None:
        if emulator.port_open:
            emulator.pull_port()
            print("PULLED (port closed; SIGUSR1 plugs a new one in)", flush=True)
        else:
            print(f"DEVICE={emulator.replug()}", flush=True)

    # A handler only notes the signal: it runs between two bytecodes of the main thread, possibly inside
    # an earlier handler, so one that took a lock (Event.set does) could wait on itself forever. A burst
    # of SIGTERM and SIGINT hung `milr emulate` that way. The main thread acts on what was noted.
    received: list[int] = []
    previous = {}
    if threading.current_thread() is threading.main_thread():
        # SIGUSR1 pulls the port (the pty vanishes); the next SIGUSR1 plugs a new one in.
        for sig in (signal.SIGINT, signal.SIGTERM, signal.SIGUSR1):
            previous[sig] = signal.signal(sig, lambda signum, _frame: received.append(signum))
    try:
        emulator.start()
        if freeze_heap:  # a full collection would stall the wire thread, which servos never do
            freeze_startup_heap()
        for mid in drop_motor:
            emulator.faults.drop(mid)
        for mid in overload_motor:
            emulator.faults.set_hardware_error(mid, HardwareErrorBit.OVERLOAD)
        emulator.faults.corrupt_crc_every(corrupt_crc_every)
        emulator.faults.latency_s = latency_ms / 1000.0
        path = emulator.device_path
        print(f"MILR emulator: {len(known)} motors on {path} at {baud} baud"
              f"{'' if not no_pacing else ' (no pacing)'}; stable link {emulator.stable_path}; "
              f"wire thread at {emulator.scheduling}; Ctrl-C stops")
        print(f"DEVICE={path}", flush=True)
        while not stop.wait(SIGNAL_POLL_S):
            while received:
                if received.pop(0) == signal.SIGUSR1:
                    toggle_port()
                else:
                    stop.set()
    finally:
        emulator.stop()
        for sig, handler in previous.items():
            signal.signal(sig, handler)
    return 0


def build_parser() -> argparse.ArgumentParser:
    """The same flags as `milr emulate` (kept here so hardware/ never imports server/)."""
    p = argparse.ArgumentParser(prog="python -m hardware.emulator", description="MILR Protocol 2.0 emulator")
    p.add_argument("--baud", type=int, default=1_000_000)
    p.add_argument("--config", type=Path, help="robot config TOML (motor ID plan)")
    p.add_argument("--drop-motor", type=int, action="append", default=[], metavar="ID")
    p.add_argument("--corrupt-crc-every", type=int, default=0, metavar="K")
    p.add_argument("--overload-motor", type=int, action="append", default=[], metavar="ID")
    p.add_argument("--latency-ms", type=float, default=0.0)
    p.add_argument("--no-pacing", action="store_true")
    p.add_argument("--realtime-priority", type=int, default=REALTIME_PRIORITY, metavar="P")
    return p


def main(argv: Sequence[str] | None = None) -> int:
    args = build_parser().parse_args(argv)
    return run_emulator(
        baud=args.baud, config_path=args.config, drop_motor=args.drop_motor,
        corrupt_crc_every=args.corrupt_crc_every, overload_motor=args.overload_motor,
        latency_ms=args.latency_ms, no_pacing=args.no_pacing, realtime_priority=args.realtime_priority,
        freeze_heap=True,
    )
