"""The optional live Foxglove stream (``milr serve --foxglove-port P``): the recorder's channels over the
Foxglove SDK's WebSocket server, published every tick while it runs, recording or not.

Read-only: no capability is offered (no client publishing, no parameters, no services, no assets), so a
Foxglove client can only watch. The socket has no token of its own, so it listens on loopback unless the
console itself is served with its token (a non-loopback bind), where it takes the console's host.
"""

from __future__ import annotations

import logging
from typing import Any

import foxglove

from server.trials.recorder import TrialRecorder

log = logging.getLogger(__name__)


class LiveServer:
    """The Foxglove WebSocket server on a recorder's channels; :meth:`stop` detaches it."""

    def __init__(self, recorder: TrialRecorder, *, host: str, port: int) -> None:
        self.recorder = recorder
        self.host = host
        try:
            self._server: Any = foxglove.start_server(
                name="Morphing MILR console", host=host, port=port, capabilities=[],
                context=recorder.channels.context,
            )
        except RuntimeError as exc:  # the SDK's FoxgloveError: the port is taken, the host is not ours
            raise OSError(f"foxglove port {port} on {host}: cannot listen: {exc}") from exc
        self.port: int = int(self._server.port)
        recorder.attach_live()
        log.info("foxglove: live stream on ws://%s:%d (read-only)", host, self.port)

    def stop(self) -> None:
        if self._server is None:
            return
        self.recorder.detach_live()
        self._server.stop()
        self._server = None


def live_host(console_host: str, *, token: bool) -> str:
    """Where the live stream listens: the console's host when its token is on, else loopback."""
    return console_host if token else "127.0.0.1"
