"""The checking front of the live Foxglove stream: a small WebSocket proxy, run as its own process.

It sits at the top of the layers, beside ``server/trials/live.py`` that starts it, because it is a
WebSocket server (``websockets``), which ``server/trials`` never imports; ``live.py`` only names it
(``python -m server.live_front``) and talks to it over the child's stdin and stdout.

``python -m server.live_front`` reads one JSON line of options on stdin (:class:`FrontOptions`),
listens on the live stream's public host and port, prints ``LISTENING <port>`` (or ``ERROR <why>``), and
relays each accepted client to the Foxglove SDK's server, which listens with TLS on a loopback port
(``server.trials.live`` explains why). It stops when its stdin ends (the console stopped it, or died)
and, on Linux, when its parent dies.

A handshake passes only when, in this order:

1. the connection limit has room (:data:`MAX_CLIENTS`; 503 otherwise);
2. it carries at most one ``Origin``, and that is absent (the desktop app, scripts), one of the allowed
   origins (the console's own, ``allowed_origins``) or the Foxglove web app's, ``https://app.foxglove.dev``;
   ``Origin: null`` (a sandboxed page, a local file) is refused like any foreign page (403);
3. the console's token, when it has one, is the ``token`` query parameter (401 otherwise);
4. it offers the SDK's subprotocol, ``foxglove.sdk.v1`` (400 otherwise).

A client's frames are bounded (``max_frame_bytes``, 64 KiB: a read-only server needs only subscribe and
unsubscribe messages); a larger one closes that client (1009). Every refusal and every such close is one
log line, at most :data:`LOG_BURST` a :data:`LOG_WINDOW_S`, then one line counting the rest.
"""

from __future__ import annotations

import asyncio
import contextlib
import hmac
import json
import logging
import ssl
import sys
import time
from dataclasses import dataclass
from typing import Any
from urllib.parse import parse_qs, urlsplit

from websockets.asyncio.client import connect
from websockets.asyncio.server import Server, ServerConnection, serve
from websockets.exceptions import ConnectionClosed, PayloadTooBig
from websockets.http11 import Request, Response
from websockets.typing import Subprotocol

from server.trials.live_origins import FOXGLOVE_APP_ORIGIN, normalise_origin

log = logging.getLogger("server.live_front")

SUBPROTOCOL = Subprotocol("foxglove.sdk.v1")  # websockets' NewType of str: the same string
"""The only subprotocol the installed Foxglove SDK's server speaks (its handshake refuses the older
``foxglove.websocket.v1``); the Foxglove app offers it."""
MAX_FRAME_BYTES = 64 * 1024
"""Largest frame a client may send, bytes: a read-only server needs only small control messages
(subscribe, unsubscribe), a few hundred bytes each."""
UPSTREAM_MAX_BYTES = 16 * 1024 * 1024
"""Largest message relayed from the SDK to a client, bytes: the channels' messages are a few KiB."""
MAX_CLIENTS = 8
"""Clients relayed at once; more is 503. Each costs the front a TLS connection and the SDK a backlog."""
OPEN_TIMEOUT_S = 5.0
"""A handshake (the client's, then the SDK's) must complete within this, s."""
CLOSE_TIMEOUT_S = 1.0
"""A closing handshake waits at most this, s (so a stop is never held up by a silent peer)."""
LOG_WINDOW_S = 10.0
LOG_BURST = 5
"""At most LOG_BURST refusal lines every LOG_WINDOW_S; the rest are counted in one line."""


@dataclass(frozen=True, kw_only=True)
class FrontOptions:
    """What the console hands the front on its stdin (one JSON line; never on the command line)."""

    host: str
    """Where clients connect (the live stream's host)."""
    port: int
    """... and port; 0 lets the system choose (tests)."""
    upstream_port: int
    """The SDK's TLS port on 127.0.0.1."""
    upstream_cert_pem: str
    """The SDK's self-signed certificate: the only one the front trusts upstream."""
    allowed_origins: tuple[str, ...] = ()
    """Normalised origins allowed besides no Origin and :data:`FOXGLOVE_APP_ORIGIN`."""
    token: str | None = None
    """The console's token; when set, a handshake must carry it as ``?token=``."""
    max_frame_bytes: int = MAX_FRAME_BYTES
    max_clients: int = MAX_CLIENTS


class _Refusals:
    """Rate-limited log lines for refused or closed clients."""

    def __init__(self) -> None:
        self._window_start = time.monotonic()
        self._lines = 0
        self._dropped = 0

    def flush(self) -> None:
        """Start a new window once the current one is over, first counting what it did not log."""
        now = time.monotonic()
        if now - self._window_start < LOG_WINDOW_S:
            return
        if self._dropped:
            log.warning("live foxglove: %d more refused or closed clients in the last %.0f s (not logged)",
                        self._dropped, now - self._window_start)
        self._window_start, self._lines, self._dropped = now, 0, 0

    def note(self, text: str) -> None:
        self.flush()
        if self._lines < LOG_BURST:
            self._lines += 1
            log.warning("live foxglove: %s", text)
        else:
            self._dropped += 1


class Front:
    """The checking proxy (see the module docstring); :meth:`run` serves until ``stop`` is set."""

    def __init__(self, options: FrontOptions) -> None:
        self.options = options
        self.allowed = frozenset({FOXGLOVE_APP_ORIGIN, *options.allowed_origins})
        self.refusals = _Refusals()
        self.clients = 0
        self._upstream_ssl = ssl.create_default_context(cadata=options.upstream_cert_pem)
        self._upstream = f"wss://127.0.0.1:{options.upstream_port}"

    def refusal(self, request: Request) -> tuple[int, str] | None:
        """(status, why) when the handshake must be refused, else None."""
        if self.clients >= self.options.max_clients:
            return 503, f"{self.options.max_clients} clients are connected already"
        origins = request.headers.get_all("Origin")
        if len(origins) > 1:
            return 403, "more than one Origin header"
        if origins and normalise_origin(origins[0]) not in self.allowed:
            return 403, f"Origin {origins[0][:100]!r} may not read the live stream"
        token = self.options.token
        if token is not None:
            given = parse_qs(urlsplit(request.path).query).get("token", [""])[0]
            if not hmac.compare_digest(given.encode(), token.encode()):
                return 401, "no valid token (?token=, as printed at start)"
        offered = {p.strip() for h in request.headers.get_all("Sec-WebSocket-Protocol") for p in h.split(",")}
        if SUBPROTOCOL not in offered:
            return 400, f"the subprotocol {SUBPROTOCOL} was not offered"
        return None

    def _check(self, connection: ServerConnection, request: Request) -> Response | None:
        refused = self.refusal(request)
        if refused is None:
            return None
        status, why = refused
        self.refusals.note(f"refused {_peer(connection)}: {why} ({status})")
        return connection.respond(status, f"{why}\n")

    async def _relay(self, client: ServerConnection) -> None:
        self.clients += 1
        try:
            async with connect(self._upstream, ssl=self._upstream_ssl, subprotocols=[SUBPROTOCOL],
                               compression=None, max_size=UPSTREAM_MAX_BYTES, open_timeout=OPEN_TIMEOUT_S,
                               close_timeout=CLOSE_TIMEOUT_S, ping_interval=None) as upstream:
                down = asyncio.create_task(_pump(upstream, client))
                up = asyncio.create_task(_pump(client, upstream))
                done, pending = await asyncio.wait({down, up}, return_when=asyncio.FIRST_COMPLETED)
                for task in pending:
                    task.cancel()
                for task in done:
                    exc = task.exception()
                    too_big = isinstance(exc, ConnectionClosed) and any(
                        frame is not None and frame.code == 1009 for frame in (exc.sent, exc.rcvd))
                    if isinstance(exc, PayloadTooBig) or too_big:
                        self.refusals.note(f"closed {_peer(client)}: a frame over "
                                           f"{self.options.max_frame_bytes} bytes")
                    elif exc is not None and not isinstance(exc, ConnectionClosed):
                        log.warning("live foxglove: relay of %s ended: %r", _peer(client), exc)
                await client.close()
        except (OSError, TimeoutError, ssl.SSLError) as exc:
            log.warning("live foxglove: the SDK's server did not take %s: %r", _peer(client), exc)
            await client.close(1011, "the live stream is not available")
        finally:
            self.clients -= 1

    async def run(self, stop: asyncio.Event, *, ready: Any) -> None:
        o = self.options
        server: Server
        async with serve(self._relay, o.host, o.port, process_request=self._check,
                         subprotocols=[SUBPROTOCOL], compression=None,
                         max_size=o.max_frame_bytes, max_queue=4, open_timeout=OPEN_TIMEOUT_S,
                         close_timeout=CLOSE_TIMEOUT_S, ping_interval=20, ping_timeout=20) as server:
            ready(server.sockets[0].getsockname()[1])
            while not stop.is_set():
                with contextlib.suppress(TimeoutError):
                    await asyncio.wait_for(stop.wait(), LOG_WINDOW_S)
                self.refusals.flush()  # a burst's count is logged even when nothing follows it


async def _pump(source: Any, sink: Any) -> None:
    async for message in source:
        await sink.send(message)


def _peer(connection: ServerConnection) -> str:
    address = connection.remote_address
    return f"{address[0]}:{address[1]}" if address else "a client"


async def _main() -> int:
    loop = asyncio.get_running_loop()
    line = await loop.run_in_executor(None, sys.stdin.readline)
    try:
        raw = json.loads(line)
        options = FrontOptions(**{**raw, "allowed_origins": tuple(raw.get("allowed_origins", ()))})
    except (ValueError, TypeError) as exc:
        print(f"ERROR bad options: {exc}", flush=True)
        return 2
    stop = asyncio.Event()

    def watch_stdin() -> None:  # on a thread: EOF means the console stopped us or died
        while sys.stdin.readline():
            pass
        loop.call_soon_threadsafe(stop.set)

    def ready(port: int) -> None:
        print(f"LISTENING {port}", flush=True)
        loop.run_in_executor(None, watch_stdin)

    try:
        await Front(options).run(stop, ready=ready)
    except OSError as exc:
        print(f"ERROR cannot listen on {options.host}:{options.port}: {exc.strerror or exc}", flush=True)
        return 1
    return 0


def main() -> int:
    from hardware.emulator.process import die_with_parent
    from hardware.os_thread import lower_priority

    die_with_parent()
    lower_priority(0)  # the normal priority: not the console's raised one, which it would inherit
    logging.basicConfig(level=logging.INFO, stream=sys.stdout, format="%(levelname)s %(message)s")
    logging.getLogger("websockets").setLevel(logging.WARNING)  # not a line per connection opened
    with contextlib.suppress(KeyboardInterrupt):
        return asyncio.run(_main())
    return 0


if __name__ == "__main__":
    sys.exit(main())
