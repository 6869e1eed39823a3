"""Who may act in the 3D panel: only viser clients that came through the console's authenticated proxy.

viser listens on a loopback port that any local user can find (``ss -ltn``) and open directly, with no
token and no Origin check. So the scene makes a random secret at every start and hands it to the
proxy (``server.api.viser_proxy``), which presents it in the :data:`PROXY_SECRET_HEADER` of its own
upstream handshake, after it has checked the browser's token and Origin. A client whose handshake did
not carry the secret (compared in constant time) is view only: :class:`ProxyGate` drops every message
it sends except its camera (no button, slider, number or checkbox, no lease, and no E-STOP either), and
the panel shows it where to open the console instead.

The gate sits in front of viser's own dispatch, before viser applies a value to a shared widget, so
a view-only client cannot even move a slider that everyone else sees. Some viser requests are dropped
for every client: the console never opens a share tunnel and takes no file uploads.
"""

from __future__ import annotations

import hmac
import logging
import secrets
from typing import Any

import viser
from viser import infra

from server import compat_viser
from server.compat_viser import Dispatch, handshake_header

log = logging.getLogger(__name__)

PROXY_SECRET_HEADER = "X-Milr-Proxy"
"""Header of viser's handshake carrying the per-start secret (set by ``server.api.viser_proxy``)."""

VIEW_ONLY_MESSAGES: frozenset[type[compat_viser.Message]] = frozenset({compat_viser.CAMERA_MESSAGE})
"""What a client without the secret may send: its own camera (viser counts a client as connected after
its first camera message)."""

NEVER_MESSAGES: frozenset[type[compat_viser.Message]] = frozenset({
    *compat_viser.SHARE_MESSAGES,  # would expose the scene on a public tunnel
    *compat_viser.UPLOAD_MESSAGES,  # the panel has no upload widget
})
"""Dropped for every client."""

_REDACTED_HEADERS = frozenset({PROXY_SECRET_HEADER.lower(), "x-milr-session"})

def new_secret() -> str:
    """A fresh secret for one start of the scene (256 random bits)."""
    return secrets.token_urlsafe(32)


def proxy_handshake(headers: Any, secret: str, header: str = PROXY_SECRET_HEADER) -> bool:
    """Whether handshake ``headers`` carry the proxy's ``secret`` (compared in constant time)."""
    values = headers.get_all(header) if hasattr(headers, "get_all") else [headers.get(header)]
    return len(values) == 1 and values[0] is not None and hmac.compare_digest(values[0].encode(),
                                                                             secret.encode())


class _RedactHandshake(logging.Filter):
    """Blanks the secret and session headers in websockets' debug log of each handshake."""

    def filter(self, record: logging.LogRecord) -> bool:
        args = record.args
        if (isinstance(args, tuple) and len(args) == 2 and isinstance(args[0], str)
                and args[0].lower() in _REDACTED_HEADERS):
            record.args = (args[0], "[redacted]")
        return True


def _redact_handshake_logs() -> None:
    # viser's websockets server logs every request header at debug level ("< name: value"), to the
    # default "websockets.server" logger: with debug logging on, the secret would land in the log.
    logger = logging.getLogger("websockets.server")
    if not any(isinstance(f, _RedactHandshake) for f in logger.filters):
        logger.addFilter(_RedactHandshake())


class ProxyGate:
    """Drops what viser clients without the proxy's secret send, before viser dispatches it.

    ``dropped`` counts the messages it dropped (for tests and tools).
    """

    def __init__(self, server: viser.ViserServer, secret: str, *, header: str = PROXY_SECRET_HEADER) -> None:
        if not secret:
            raise ValueError("the proxy secret must not be empty")
        self.server = server
        self._secret = secret.encode()
        self.header = header
        self.dropped = 0
        _redact_handshake_logs()
        # In front of viser's own dispatch, both paths (raises at start, never open, on a viser without it).
        compat_viser.gate_dispatch(server, self._gated)

    def __repr__(self) -> str:  # never show the secret
        return f"ProxyGate(header={self.header!r}, dropped={self.dropped})"

    def authorised(self, client_id: int | None) -> bool:
        """Whether client ``client_id`` is connected and its handshake carried the secret."""
        if client_id is None:
            return False
        value = handshake_header(self.server, client_id, self.header)
        return value is not None and hmac.compare_digest(value.encode(), self._secret)

    def _gated(self, dispatch: Dispatch) -> Dispatch:
        async def gated(client_id: infra.ClientId, message: infra.Message) -> None:
            kind = type(message)
            if kind in NEVER_MESSAGES or (kind not in VIEW_ONLY_MESSAGES and not self.authorised(client_id)):
                self.dropped += 1  # only viser's event loop runs this
                log.debug("viser client %d: dropped a %s", client_id, kind.__name__)
                return
            try:
                await dispatch(client_id, message)
            except (ValueError, TypeError, AssertionError, KeyError) as exc:
                # viser casts and checks a client's value before our callbacks run (float("x") raises):
                # a malformed message is one log line, not a traceback on viser's loop. Our callbacks'
                # own failures never get here: server.scene.callbacks logs each by the callback's name.
                log.warning("viser client %d: ignored a malformed %s: %.200r", client_id, kind.__name__, exc)
            except Exception:
                log.exception("viser client %d: handling a %s failed", client_id, kind.__name__)

        return gated
