"""``milr serve`` as a real subprocess, the one way tests, browser tests and benchmarks start it.

The server's output is pumped into ``ServeProcess.output`` (one entry per line, newline stripped)
by a reader thread, so the pipe never fills and callers can wait for a line without blocking.
"""

from __future__ import annotations

import contextlib
import os
import re
import signal
import socket
import subprocess
import sys
import threading
import time
from collections.abc import Iterator, Sequence
from contextlib import contextmanager
from dataclasses import dataclass, field
from pathlib import Path

import httpx

ROOT = Path(__file__).resolve().parent.parent

_URL = re.compile(r"milr: open (http://\S+)")


def free_port(host: str = "127.0.0.1") -> int:
    """A TCP port free on ``host`` right now (the OS picks it)."""
    with socket.socket(socket.AF_INET, socket.SOCK_STREAM) as s:
        s.bind((host, 0))
        return int(s.getsockname()[1])


@dataclass
class ServeProcess:
    """A running ``python -m server.cli serve`` and its output so far."""

    proc: subprocess.Popen[str]
    """The server process (stdout and stderr merged into ``output``)."""
    output: list[str] = field(default_factory=list)
    """Lines printed so far, without the newline; appended by the reader thread."""
    reader: threading.Thread | None = None
    """The thread pumping the pipe into ``output``; ends when the process closes it."""

    def printed_url(self) -> str | None:
        """The ``milr: open <url>`` URL once the server printed it, else None (never blocks)."""
        return next((m.group(1) for line in list(self.output) if (m := _URL.search(line))), None)

    def printed_token(self) -> str | None:
        """The ``?token=`` of the printed URL (None before it is printed or on a loopback bind)."""
        url = self.printed_url()
        m = re.search(r"\?token=([\w-]+)", url or "")
        return m.group(1) if m else None

    def stop(self, *, sig: int = signal.SIGINT, timeout_s: float = 15.0) -> int:
        """Send ``sig`` (SIGINT: a clean shutdown), kill if it has not exited within ``timeout_s``;
        wait for the reader. Returns the exit code; a no-op wait if the process already ended."""
        if self.proc.poll() is None:
            self.proc.send_signal(sig)
            try:
                self.proc.wait(timeout=timeout_s)
            except subprocess.TimeoutExpired:
                self.proc.kill()
                self.proc.wait(timeout=5.0)
        if self.reader is not None:
            self.reader.join(timeout=5.0)
        return int(self.proc.returncode)


def start_milr_serve(args: Sequence[str], *, config: Path | None, new_session: bool = False,
                     milr: Sequence[str] = (sys.executable, "-m", "server.cli"), cwd: Path = ROOT,
                     env: dict[str, str] | None = None) -> ServeProcess:
    """Start ``milr serve <args> --config <config>`` (no ``--config`` when None) from ``cwd`` (the repo
    root), output unbuffered; ``milr`` is the command (this interpreter's ``server.cli``, or an installed
    ``milr``), ``env`` the environment (this one's); with ``new_session`` it leads its own process group,
    as a command started from a terminal does."""
    config_args = [] if config is None else ["--config", str(config)]
    proc = subprocess.Popen(
        [*milr, "serve", *args, *config_args],
        cwd=cwd, stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True,
        env={**(os.environ if env is None else env), "PYTHONUNBUFFERED": "1"}, start_new_session=new_session,
    )
    served = ServeProcess(proc=proc)

    def pump() -> None:
        assert proc.stdout is not None
        for line in proc.stdout:
            served.output.append(line.rstrip("\n"))

    served.reader = threading.Thread(target=pump, name=f"milr-serve-{proc.pid}-output", daemon=True)
    served.reader.start()
    return served


@contextmanager
def milr_serve(args: Sequence[str], *, config: Path, kill: bool = False,
               new_session: bool = False) -> Iterator[ServeProcess]:
    """``start_milr_serve`` with cleanup: on exit a server still running is stopped with SIGINT
    (or killed at once with ``kill=True``, for tests that signal it themselves)."""
    served = start_milr_serve(args, config=config, new_session=new_session)
    try:
        yield served
    finally:
        served.stop(sig=signal.SIGKILL if kill else signal.SIGINT)


def wait_served(served: ServeProcess, port: int, timeout_s: float = 60.0) -> str:
    """Wait until ``milr serve`` printed its URL and answers ``/api/health``; its base URL.

    Raises RuntimeError with the server's last lines if it exits or does not come up in ``timeout_s``."""
    deadline = time.monotonic() + timeout_s
    base = f"http://127.0.0.1:{port}"
    while time.monotonic() < deadline:
        if served.proc.poll() is not None:
            raise RuntimeError("milr serve exited:\n" + "\n".join(served.output[-40:]))
        if served.printed_url():
            with contextlib.suppress(httpx.HTTPError):
                if httpx.get(f"{base}/api/health", timeout=5).status_code == 200:
                    return base
        time.sleep(0.2)
    raise RuntimeError("milr serve did not come up:\n" + "\n".join(served.output[-40:]))
