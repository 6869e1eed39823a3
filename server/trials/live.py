"""The optional live Foxglove stream (``milr serve --foxglove-port P``): the recorder's channels over the
Foxglove SDK's WebSocket server, published every tick while it runs, recording or not.

Read-only: no capability is offered (no client publishing, no parameters, no services, no assets), so a
Foxglove client can only watch.

**Who may read it.** The SDK's server (foxglove-sdk 0.30, Rust) has no Origin hook and no frame bound
of its own: any web page could open ``ws://127.0.0.1:P`` and read the live telemetry, and send frames of
any size. So the public port is a small checking proxy, ``server.live_front``, that refuses foreign
Origins (it allows no Origin, the console's own origin and ``allowed_origins``, and the Foxglove web
app's ``https://app.foxglove.dev``), requires the console's token when it has one, bounds each client
frame (64 KiB) and logs each refusal (rate-limited); it relays what it accepts to the SDK's server.

**The SDK's own port is no back door.** It listens on 127.0.0.1, on a port the system picks, with TLS
(``tls_cert``/``tls_key`` of ``start_server``) on a certificate made at each start and never written
anywhere but a private temporary folder for the instant ``openssl`` takes to make it. No browser page can
open it: ``ws://`` meets a TLS server and fails, and ``wss://`` meets a self-signed certificate, which a
browser refuses for a WebSocket without asking anyone. Only the front trusts it (it is handed the
certificate). Options weighed: binding the SDK on an address "no page can reach" does not exist for
loopback (a page reaches every 127.x address; Private Network Access is not enforced on WebSockets
everywhere), and a Unix socket is not something the SDK offers; a local program could always connect
to the front as well, so TLS against pages is the boundary that matters.

**Cost.** The front relays every message in Python, so it runs in a child process that
:class:`LiveServer` spawns and :meth:`LiveServer.stop` stops, and that dies with its parent (its stdin
ends; on Linux also ``PR_SET_PDEATHSIG``). The console's process keeps only the SDK's server (Rust
threads that do not hold the interpreter lock) and one thread that forwards the child's log lines.
"""

from __future__ import annotations

import contextlib
import json
import logging
import os
import queue
import shutil
import subprocess
import sys
import tempfile
import threading
from collections.abc import Iterable
from pathlib import Path
from typing import Any

import foxglove

from server.trials.live_origins import console_origins, normalise_origin
from server.trials.recorder import TrialRecorder

__all__ = ["LiveServer", "console_origins", "live_host", "self_signed_certificate"]

log = logging.getLogger(__name__)

START_TIMEOUT_S = 15.0
"""How long the front may take to listen, s (a Python start-up on a loaded machine)."""
STOP_TIMEOUT_S = 5.0
"""How long the front may take to stop once its stdin is closed, s; then SIGTERM, then SIGKILL."""
MAX_FRAME_BYTES = 64 * 1024
"""Largest frame a client may send, bytes (see ``server.live_front.MAX_FRAME_BYTES``)."""


def self_signed_certificate() -> tuple[bytes, bytes]:
    """A fresh EC P-256 certificate for 127.0.0.1 and its PKCS#8 key (PEM), valid two days.

    Made by ``openssl`` in a private temporary folder (mode 0700) that is removed at once; OSError when
    openssl is missing or fails (the live stream does not start then)."""
    openssl = shutil.which("openssl")
    if openssl is None:
        raise OSError("the live Foxglove stream needs the openssl command (it makes the SDK server's "
                      "private certificate): apt-get install openssl")
    folder = tempfile.mkdtemp(prefix="milr-live-")
    try:
        key, cert = Path(folder, "key.pem"), Path(folder, "cert.pem")
        done = subprocess.run(
            [openssl, "req", "-x509", "-newkey", "ec", "-pkeyopt", "ec_paramgen_curve:prime256v1", "-nodes",
             "-keyout", str(key), "-out", str(cert), "-subj", "/CN=127.0.0.1",
             "-addext", "subjectAltName=IP:127.0.0.1", "-days", "2"],
            capture_output=True, text=True, timeout=30, check=False)
        if done.returncode != 0:
            why = done.stderr.strip()[:300]
            raise OSError(f"openssl could not make the live stream's certificate: {why}")
        return cert.read_bytes(), key.read_bytes()
    finally:
        shutil.rmtree(folder, ignore_errors=True)


class LiveServer:
    """The live stream on a recorder's channels: the SDK's TLS server and its checking front (a child
    process on ``host``:``port``); :meth:`stop` stops both.

    ``allowed_origins``: browser origins besides the Foxglove web app's that may read it (the console's
    own, and the ``allowed_origins`` setting). ``token``: the console's token, required as ``?token=``
    when given. OSError when the port cannot be had (it names the host and the port).
    """

    def __init__(self, recorder: TrialRecorder, *, host: str, port: int,
                 allowed_origins: Iterable[str] = (), token: str | None = None,
                 max_frame_bytes: int = MAX_FRAME_BYTES) -> None:
        self.recorder = recorder
        self.host = host
        origins = tuple(allowed_origins)
        normalised = tuple(normalise_origin(o) for o in origins)
        if None in normalised:
            raise ValueError(f"allowed_origins: each must be scheme://host[:port], got {list(origins)}")
        cert, key = self_signed_certificate()
        try:
            self._server: Any = foxglove.start_server(
                name="Morphing MILR console", host="127.0.0.1", port=0, capabilities=[],
                context=recorder.channels.context, tls_cert=cert, tls_key=key,
            )
        except RuntimeError as exc:  # the SDK's FoxgloveError
            raise OSError(f"foxglove: the SDK's server cannot listen on 127.0.0.1: {exc}") from exc
        self.upstream_port: int = int(self._server.port)
        """The SDK's own TLS port on 127.0.0.1 (only the front connects to it)."""
        options = {"host": host, "port": port, "upstream_port": self.upstream_port,
                   "upstream_cert_pem": cert.decode(), "allowed_origins": [o for o in normalised if o],
                   "token": token, "max_frame_bytes": max_frame_bytes}
        try:
            self._front, self.port = _start_front(options, host=host, port=port)
        except BaseException:
            self._server.stop()
            raise
        recorder.attach_live()
        log.info("foxglove: live stream on ws://%s:%d (read-only; front pid %d)", host, self.port,
                 self._front.pid)

    @property
    def front_pid(self) -> int | None:
        """The front's process id while it runs."""
        front = getattr(self, "_front", None)
        return None if front is None else front.pid

    def stop(self) -> None:
        """Detach from the recorder, stop the front (stdin closed, then SIGTERM, then SIGKILL) and the SDK."""
        if self._server is None:
            return
        self.recorder.detach_live()
        _stop_front(self._front)
        self._server.stop()
        self._server = None


def _start_front(options: dict[str, Any], *, host: str, port: int) -> tuple[subprocess.Popen[str], int]:
    from hardware.emulator.process import PARENT_ENV

    env = {**os.environ, PARENT_ENV: str(os.getpid()), "PYTHONUNBUFFERED": "1"}
    proc = subprocess.Popen([sys.executable, "-m", "server.live_front"], stdin=subprocess.PIPE,
                            stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True, env=env,
                            cwd=str(Path(__file__).resolve().parents[2]))
    assert proc.stdin is not None and proc.stdout is not None
    try:
        proc.stdin.write(json.dumps(options) + "\n")  # the token goes here, never on the command line
        proc.stdin.flush()
    except OSError as exc:
        _stop_front(proc)
        raise OSError(f"foxglove port {port} on {host}: the live stream's front did not start: "
                      f"{exc}") from exc
    first: queue.Queue[str | None] = queue.Queue()
    threading.Thread(target=_forward, args=(proc, first), name="milr-live-log", daemon=True).start()
    try:
        line = first.get(timeout=START_TIMEOUT_S)
    except queue.Empty:
        line = None
    if line is None or not line.startswith("LISTENING "):
        _stop_front(proc)
        why = (line or "no answer").removeprefix("ERROR ")
        raise OSError(f"foxglove port {port} on {host}: cannot listen: {why}")
    return proc, int(line.split()[1])


def _forward(proc: subprocess.Popen[str], first: queue.Queue[str | None]) -> None:
    """The child's output: its first status line to ``first``, every other line to this log."""
    assert proc.stdout is not None
    told = False
    for raw in proc.stdout:
        line = raw.rstrip("\n")
        if not told and (line.startswith("LISTENING ") or line.startswith("ERROR ")):
            first.put(line)
            told = True
            continue
        level, _, text = line.partition(" ")
        log.log(logging.WARNING if level in ("WARNING", "ERROR", "CRITICAL") else logging.INFO,
                "%s", text or line)
    if not told:
        first.put(None)


def _stop_front(proc: subprocess.Popen[str]) -> None:
    if proc.stdin is not None:
        with contextlib.suppress(OSError):
            proc.stdin.close()  # the front stops by itself at the end of its stdin
    try:
        proc.wait(timeout=STOP_TIMEOUT_S)
    except subprocess.TimeoutExpired:
        log.warning("foxglove: the live stream's front (pid %d) did not stop in %g s; terminating it",
                    proc.pid, STOP_TIMEOUT_S)
        proc.terminate()
        try:
            proc.wait(timeout=STOP_TIMEOUT_S)
        except subprocess.TimeoutExpired:
            proc.kill()
            proc.wait()


def live_host(console_host: str, *, token: bool) -> str:
    """Where the live stream listens: the console's host when its token is on, else loopback."""
    return console_host if token else "127.0.0.1"
