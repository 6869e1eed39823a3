"""Which browser origins may read the live Foxglove stream: plain values shared by ``server.trials.live``
(in the console's process) and its front, ``server.live_front`` (a child process). No I/O."""

from __future__ import annotations

from urllib.parse import urlsplit

FOXGLOVE_APP_ORIGIN = "https://app.foxglove.dev"
"""The Foxglove web app's origin: a browser tab of the app opens the stream from there."""

_DEFAULT_PORT = {"http": 80, "https": 443}


def normalise_origin(origin: str) -> str | None:
    """``scheme://host[:port]`` lower-cased, default port dropped; None when it is not an http(s) origin
    (``null``, ``file://``, a path or a query: nothing a page may be let in with)."""
    try:
        parts = urlsplit(origin.strip())
        port = parts.port
    except ValueError:
        return None
    scheme, host = parts.scheme.lower(), parts.hostname
    default = _DEFAULT_PORT.get(scheme)
    if default is None or not host or parts.path not in ("", "/") or parts.query or parts.fragment \
            or parts.username is not None:
        return None
    shown = f"[{host}]" if ":" in host else host
    return f"{scheme}://{shown}" + (f":{port}" if port not in (None, default) else "")


def console_origins(host: str, port: int) -> tuple[str, ...]:
    """The origins of the console's own page served on ``host``:``port`` (every loopback name for a
    loopback bind), for ``LiveServer(allowed_origins=...)``."""
    names = {host.strip("[]")}
    if names & {"127.0.0.1", "localhost", "::1"}:
        names |= {"127.0.0.1", "localhost", "::1"}
    return tuple(f"http://[{n}]:{port}" if ":" in n else f"http://{n}:{port}" for n in sorted(names))
