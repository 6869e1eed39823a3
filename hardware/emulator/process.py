"""EmulatorProcess: the MILR emulator in a subprocess, so it does not share the GIL with the code measured."""

from __future__ import annotations

import ctypes
import logging
import os
import select
import signal
import subprocess
import sys
import threading
import time
from collections.abc import Sequence
from pathlib import Path

_REPO_ROOT = Path(__file__).resolve().parents[2]
_PR_SET_PDEATHSIG = 1
PARENT_ENV = "MILR_EMULATOR_PARENT_PID"
"""Set by :class:`EmulatorProcess` for its child: the pid whose death must stop the emulator."""
log = logging.getLogger(__name__)


def die_with_parent() -> None:
    """In the child: SIGTERM when the parent named by ``PARENT_ENV`` dies, even by SIGKILL, so no emulator
    outlives the server that started it. Linux only (prctl); elsewhere the parent's stop is the only guard.
    Done in the child at start rather than in a ``preexec_fn``, which is unsafe in a threaded parent."""
    parent = os.environ.get(PARENT_ENV)
    if not parent:
        return
    try:
        libc = ctypes.CDLL(None, use_errno=True)
        libc.prctl(_PR_SET_PDEATHSIG, signal.SIGTERM)
    except (OSError, AttributeError):
        return  # no prctl here: nothing to arm
    if os.getppid() != int(parent):  # the parent died before prctl took effect
        os.kill(os.getpid(), signal.SIGTERM)


class EmulatorProcess:
    """Run ``python -m hardware.emulator`` and wait for its ``DEVICE=`` line.

    ``extra_args`` are more `milr emulate` flags (e.g. ``("--drop-motor", "3")``). Use as a
    context manager; on exit the process gets SIGTERM (then SIGKILL after ``stop_timeout_s``).
    """

    def __init__(self, *, baud: int = 1_000_000, extra_args: Sequence[str] = (),
                 config_path: Path | None = None, pacing: bool = True, start_timeout_s: float = 20.0,
                 stop_timeout_s: float = 5.0) -> None:
        self.baud = baud
        self.extra_args = tuple(str(a) for a in extra_args)
        if config_path is not None:
            self.extra_args += ("--config", str(config_path))
        if not pacing:
            self.extra_args += ("--no-pacing",)
        self.stable_path = ""
        """A symlink to the child's current pty that survives :meth:`pull_port` / :meth:`replug`."""
        self.start_timeout_s = start_timeout_s
        self.stop_timeout_s = stop_timeout_s
        self.proc: subprocess.Popen[bytes] | None = None
        self.device_path = ""
        """The pty slave path printed by the child."""
        self.banner = ""
        """The child's human-readable first line."""

    def start(self) -> EmulatorProcess:
        if self.proc is not None:
            return self
        env = dict(os.environ)
        env["PYTHONPATH"] = os.pathsep.join(p for p in (str(_REPO_ROOT), env.get("PYTHONPATH", "")) if p)
        env["PYTHONUNBUFFERED"] = "1"
        env[PARENT_ENV] = str(os.getpid())
        cmd = [sys.executable, "-m", "hardware.emulator", "--baud", str(self.baud), *self.extra_args]
        # Unbuffered bytes: a buffered reader would swallow the DEVICE= line that select() waits for.
        # Its own session: a terminal's Ctrl-C (SIGINT to the whole foreground process group) must reach
        # only the server, whose shutdown still needs the bus to turn the torque off and read it back.
        self.proc = subprocess.Popen(cmd, stdout=subprocess.PIPE, bufsize=0, env=env, cwd=_REPO_ROOT,
                                     start_new_session=True)
        lines = self._read_until("DEVICE=", self.start_timeout_s)
        self.device_path = lines[-1].removeprefix("DEVICE=")
        self.banner = lines[0]
        link = self.banner.partition("stable link ")[2].partition(";")[0].strip()
        self.stable_path = link or self.device_path
        threading.Thread(target=self._watch, args=(self.proc,), name="emulator-watch", daemon=True).start()
        return self

    def _watch(self, proc: subprocess.Popen[bytes]) -> None:
        code = proc.wait()
        if self.proc is proc:  # not stopped by us: the emulated robot is gone, like a pulled U2D2
            log.error("the emulator process (pid %d) exited with code %d: the emulated bus is gone; "
                      "restart the console", proc.pid, code)

    def _read_until(self, prefix: str, timeout_s: float) -> list[str]:
        """Read the child's stdout lines until one starts with ``prefix``; returns all lines read."""
        proc = self.proc
        if proc is None or proc.stdout is None:
            raise RuntimeError("emulator process is not running")
        deadline = time.monotonic() + timeout_s
        lines: list[str] = []
        while True:
            remaining = deadline - time.monotonic()
            if remaining <= 0:
                self.stop()
                raise TimeoutError(f"emulator process printed no {prefix} line within {timeout_s} s: {lines}")
            ready, _, _ = select.select([proc.stdout], [], [], remaining)
            if not ready:
                continue
            raw = proc.stdout.readline()
            if not raw:
                code = proc.wait()
                self.proc = None
                raise RuntimeError(f"emulator process exited with code {code} before {prefix}: {lines}")
            line = raw.decode(errors="replace").rstrip("\n")
            lines.append(line)
            if line.startswith(prefix):
                return lines

    def pull_port(self) -> None:
        """Unplug the child's port (SIGUSR1): its pty closes and the device path vanishes."""
        if self.proc is None:
            raise RuntimeError("emulator process is not running")
        self.proc.send_signal(signal.SIGUSR1)
        self._read_until("PULLED", 10.0)

    def replug(self) -> str:
        """Plug a new port in (SIGUSR1 again); returns and stores the new device path."""
        if self.proc is None:
            raise RuntimeError("emulator process is not running")
        self.proc.send_signal(signal.SIGUSR1)
        self.device_path = self._read_until("DEVICE=", 10.0)[-1].removeprefix("DEVICE=")
        return self.device_path

    def stop(self) -> int | None:
        """Terminate the child; returns its exit code (None if it was not running)."""
        proc, self.proc = self.proc, None
        if proc is None:
            return None
        if proc.poll() is None:
            proc.terminate()
            try:
                proc.wait(timeout=self.stop_timeout_s)
            except subprocess.TimeoutExpired:
                proc.kill()
                proc.wait()
        if proc.stdout is not None:
            proc.stdout.close()
        return proc.returncode

    def __enter__(self) -> EmulatorProcess:
        return self.start()

    def __exit__(self, *exc: object) -> None:
        self.stop()
