"""The OS side of the threads that keep time with the bus: their names, real-time scheduling, and a
garbage collector that does not stall them.

A thread that waits on the serial port (the gait thread, the emulator's wire thread) must run the
moment its bytes arrive. Under the default time-sharing policy the kernel may first finish another
thread's slice: on a busy two-core machine that is milliseconds, and a tick of the gait loop then
overruns its period. ``SCHED_FIFO`` puts the thread ahead of every time-shared one. It needs
``CAP_SYS_NICE`` or an ``rtprio`` limit (``/etc/security/limits.d``), which root has and a plain user
usually does not; without it the thread stays at normal priority and the caller says so.
"""

from __future__ import annotations

import contextlib
import gc
import logging
import os
import sys
from pathlib import Path

log = logging.getLogger(__name__)

MAX_REALTIME_PRIORITY = 99
"""The highest ``SCHED_FIFO`` priority Linux takes (1 is the lowest; 0 means time-sharing here)."""


GIL_SWITCH_INTERVAL_S = 0.0005
"""The interpreter's switch interval in a process that runs the gait loop, s (Python's default is 5 ms)."""


def prompt_gil_handoff(interval_s: float = GIL_SWITCH_INTERVAL_S) -> float:
    """Shorten this process's GIL switch interval to at most ``interval_s``; returns the one in force.

    The gait thread (and an in-process emulator) must get the interpreter lock back promptly after a
    sleep or a serial wait: at the default 5 ms a busy HTTP or viser thread can delay a tick, or a servo
    reply past its timeout, by that much. It is the whole process's setting, so the entry point that runs
    a loop calls it (``server.app.Console.start``, the test suite's conftest), not the loop itself.
    """
    sys.setswitchinterval(min(sys.getswitchinterval(), interval_s))
    return sys.getswitchinterval()


def name_os_thread(name: str, *, native_id: int | None = None) -> None:
    """Name an OS thread of this process for top, psutil and /proc (Linux, 15 bytes): the calling one
    (``prctl(PR_SET_NAME)``), or the one with ``native_id`` (``threading.Thread.native_id``), such as a
    thread a library started."""
    if not sys.platform.startswith("linux"):
        return
    try:
        if native_id is not None:
            Path(f"/proc/self/task/{native_id}/comm").write_text(name[:15])
            return
        import ctypes

        ctypes.CDLL(None, use_errno=True).prctl(15, name.encode()[:15], 0, 0, 0)
    except (OSError, AttributeError) as exc:  # cosmetic only; say so and carry on
        log.debug("could not name the thread %r: %r", name, exc)


def check_realtime_priority(value: object, *, field: str = "realtime_priority") -> int:
    """``value`` as a priority: an integer in [0, 99]. ValueError names ``field``, the bound and the value."""
    if isinstance(value, bool) or not isinstance(value, int | float) or value != int(value):
        raise ValueError(f"{field} must be a whole number in [0, {MAX_REALTIME_PRIORITY}], got {value!r}")
    priority = int(value)
    if not 0 <= priority <= MAX_REALTIME_PRIORITY:
        raise ValueError(f"{field} must be in [0, {MAX_REALTIME_PRIORITY}] (0: normal priority), "
                         f"got {priority}")
    return priority


def request_realtime(priority: int, *, tid: int = 0) -> str:
    """Put OS thread ``tid`` (0: the calling one) under ``SCHED_FIFO`` at ``priority`` (0: leave it
    time-shared).

    Returns what the thread runs at, for the log: ``"SCHED_FIFO 20"``, or ``"normal priority (...)"``
    with the reason when the kernel refused or the platform has no real-time policy.
    """
    priority = check_realtime_priority(priority)
    if priority == 0:
        return "normal priority (real-time priority turned off)"
    if not hasattr(os, "sched_setscheduler"):
        return "normal priority (this platform has no SCHED_FIFO)"
    try:
        # Linux schedules threads, not processes: a thread id (0: the caller) names one thread.
        os.sched_setscheduler(tid, os.SCHED_FIFO, os.sched_param(priority))
    except PermissionError:
        return (f"normal priority (SCHED_FIFO {priority} refused: it needs CAP_SYS_NICE or an rtprio "
                f"limit of at least {priority})")
    except OSError as exc:
        return f"normal priority (SCHED_FIFO {priority} failed: {exc.strerror or exc})"
    return f"SCHED_FIFO {priority}"


def request_nice(nice: int) -> str:
    """Set the calling thread's niceness to ``nice`` (Linux keeps one per thread; the threads and the
    processes it starts afterwards inherit it; 0 leaves it as it is). Returns what it runs at, for the
    log: ``"niceness -10"``, or ``"niceness 0 (-10 refused: ...)"`` with the reason."""
    if not hasattr(os, "setpriority"):
        return "niceness unchanged (this platform has none)"
    current = os.getpriority(os.PRIO_PROCESS, 0)
    if nice == 0 or nice == current:
        return f"niceness {current}"
    try:
        os.setpriority(os.PRIO_PROCESS, 0, nice)
    except PermissionError:
        return f"niceness {current} ({nice} refused: it needs CAP_SYS_NICE or a nice limit of {nice})"
    except OSError as exc:
        return f"niceness {current} ({nice} failed: {exc.strerror or exc})"
    return f"niceness {nice}"


def lower_priority(nice: int) -> None:
    """Run the calling process at niceness ``nice`` or lower priority (a child of a console whose threads
    run at a negative niceness must not inherit it: its work is the kind that yields). Never raises."""
    with contextlib.suppress(OSError, AttributeError):
        if os.getpriority(os.PRIO_PROCESS, 0) < nice:
            os.setpriority(os.PRIO_PROCESS, 0, nice)


def thread_scheduling(tid: int) -> str:
    """The scheduling policy and priority of OS thread ``tid`` (any process), e.g. ``"SCHED_FIFO 20"``."""
    policy = os.sched_getscheduler(tid)
    names = {os.SCHED_OTHER: "SCHED_OTHER", os.SCHED_FIFO: "SCHED_FIFO", os.SCHED_RR: "SCHED_RR"}
    name = names.get(policy, f"policy {policy}")
    if policy in (os.SCHED_FIFO, os.SCHED_RR):
        return f"{name} {os.sched_getparam(tid).sched_priority}"
    return name


def thread_named(pid: int, comm: str) -> int | None:
    """The OS thread id of the thread named ``comm`` (``name_os_thread``) in process ``pid``, or None."""
    for task in Path(f"/proc/{pid}/task").iterdir():
        try:
            if (task / "comm").read_text().strip() == comm:
                return int(task.name)
        except OSError:  # the thread ended while we looked
            continue
    return None


def thread_cpu_s(pid: int, tid: int) -> tuple[str, float]:
    """The OS name and CPU seconds so far (user + system) of thread ``tid`` of process ``pid`` (Linux
    ``/proc``). OSError if the thread has ended."""
    stat = Path(f"/proc/{pid}/task/{tid}/stat").read_text()
    comm = stat[stat.index("(") + 1 : stat.rindex(")")]
    fields = stat[stat.rindex(")") + 2 :].split()  # from field 3 (state) on: utime, stime are 14, 15
    return comm, (int(fields[11]) + int(fields[12])) / os.sysconf("SC_CLK_TCK")


def freeze_startup_heap() -> None:
    """Collect once, then move every object alive after start-up out of the collector's sight.

    A full collection walks every object the process holds, and start-up (FastAPI, viser, the scene's
    meshes, numpy, MuJoCo) leaves hundreds of thousands: one took 35 ms, on whichever thread allocated
    last, the gait thread included, or holding the GIL it needs. Those objects live as long as the
    process, so freezing them loses nothing; objects made later are collected as before. Only for a
    process that runs nothing else (``milr serve``, ``milr emulate``), never inside a caller's.
    """
    gc.collect()
    gc.freeze()
    log.info("startup heap frozen: %d objects out of the collector's sight", gc.get_freeze_count())
