"""Which browser origins may read the live Foxglove stream: plain values shared by ``server.trials.live``
(in the console's process) and its front, ``server.live_front`` (a child process). No I/O."""

from __future__ import annotations

from server.core.origins import normalise_origin

__all__ = ["FOXGLOVE_APP_ORIGIN", "console_origins", "normalise_origin"]

FOXGLOVE_APP_ORIGIN = "https://app.foxglove.dev"
"""The Foxglove web app's origin: a browser tab of the app opens the stream from there."""

def console_origins(host: str, port: int) -> tuple[str, ...]:
    """The origins of the console's own page served on ``host``:``port`` (every loopback name for a
    loopback bind), for ``LiveServer(allowed_origins=...)``."""
    names = {host.strip("[]")}
    if names & {"127.0.0.1", "localhost", "::1"}:
        names |= {"127.0.0.1", "localhost", "::1"}
    return tuple(f"http://[{n}]:{port}" if ":" in n else f"http://{n}:{port}" for n in sorted(names))
