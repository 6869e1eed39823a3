"""Browser origins as plain strings: one normal form, shared by every door that checks an ``Origin``
header (the API's edge guard, the live Foxglove front). No web library, no I/O."""

from __future__ import annotations

from urllib.parse import urlsplit

_DEFAULT_PORT = {"http": 80, "https": 443}


def normalise_origin(origin: str) -> str | None:
    """``scheme://host[:port]`` lower-cased, default port dropped; None when it is not an http(s) origin
    (``null``, ``file://``, a path, a query or a user: nothing a page may be let in with)."""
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
