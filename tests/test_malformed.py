"""Malformed and oversize input against a real uvicorn: always a 4xx or a ``{"type": "error"}`` on a socket
that stays up, never a 500, and never a traceback in the log."""

from __future__ import annotations

import json
import logging
import socket
from collections.abc import Iterator
from typing import Any
from urllib.parse import urlsplit

import httpx
import pytest
import websockets.sync.client as ws_client
from websockets.exceptions import ConnectionClosed

from server.api.guard import BODY_TIMEOUT_S, MAX_BODY_BYTES
from tests.conftest import fake_controller, live_server, wait_until

pytestmark = pytest.mark.integration


class _Records(logging.Handler):
    def __init__(self) -> None:
        super().__init__(logging.DEBUG)
        self.records: list[logging.LogRecord] = []

    def emit(self, record: logging.LogRecord) -> None:
        self.records.append(record)


@pytest.fixture(scope="module")
def served() -> Iterator[tuple[Any, str, _Records]]:
    records = _Records()
    # uvicorn's loggers do not propagate to the root, so listen on them directly.
    loggers = [logging.getLogger(n) for n in ("uvicorn", "uvicorn.error", "server", "")]
    for lg in loggers:
        lg.addHandler(records)
    try:
        with fake_controller() as (controller, app), live_server(app) as base:
            yield controller, base, records
    finally:
        for lg in loggers:
            lg.removeHandler(records)
    tracebacks = [r.getMessage() for r in records.records
                  if r.exc_info or "Exception in ASGI" in r.getMessage()]
    assert not tracebacks, tracebacks


_LEASES: dict[str, str] = {}


def _lease(base: str) -> str:
    """The lease of this module's one operator (taken once per server)."""
    if base not in _LEASES:
        r = httpx.post(f"{base}/api/lease", json={"name": "fuzz"})
        assert r.status_code == 200, r.text
        _LEASES[base] = str(r.json()["lease"])
    return _LEASES[base]


def _raw(base: str, request: bytes, *, read_timeout_s: float = 30.0) -> tuple[int, bytes]:
    url = urlsplit(base)
    with socket.create_connection((url.hostname, url.port), timeout=read_timeout_s) as s:
        s.sendall(request)
        data = b""
        while b"\r\n\r\n" not in data:
            chunk = s.recv(65536)
            if not chunk:
                break
            data += chunk
    return int(data.split()[1]), data


BODIES: list[tuple[str, bytes]] = [
    ("invalid JSON", b'{"name": '),
    ("deep nesting", b"[" * 30000 + b"]" * 30000),
    ("deep object", b'{"a":' * 10000 + b"1" + b"}" * 10000),
    ("huge integer", b'{"beta_deg": [' + b"9" * 5000 + b"]}"),
    ("huge float", b'{"beta_deg": [1e999999]}'),
    ("not UTF-8", b'{"name": "\xff\xfe"}'),
    ("string for a number", b'{"beta_deg": ["90", 0, 0, 0, 0]}'),
    ("bool for a number", b'{"beta_deg": [true, 0, 0, 0, 0]}'),
    ("a list", b"[1, 2, 3]"),
    ("null", b"null"),
    ("NaN", b'{"beta_deg": [NaN, 0, 0, 0, 0]}'),
]


@pytest.mark.parametrize(("what", "body"), BODIES, ids=[b[0] for b in BODIES])
def test_malformed_bodies_are_4xx(served: tuple[Any, str, _Records], what: str, body: bytes) -> None:
    _, base, _ = served
    lease = _lease(base)
    for content_type in ("application/json", "text/plain", "application/json; charset=bogus", "", "a/b/c;;="):
        headers = {"X-Lease": lease, "Content-Type": content_type}
        r = httpx.put(f"{base}/api/morphology", content=body, headers=headers)
        assert 400 <= r.status_code < 500, (what, content_type, r.status_code, r.text[:200])
        assert len(r.content) < 4096, "an error echoes at most a short excerpt of the body"


HEADERS: list[tuple[str, bytes]] = [
    ("bad cookie", b"Cookie: a,b=c;;==; milr_session=\"unterminated\r\n"),
    ("non-UTF-8 cookie", b"Cookie: milr_session=" + bytes(range(0xf0, 0x100)) + b"\r\n"),
    ("non-UTF-8 lease", b"X-Lease: \xff\xfe\r\n"),
    ("bad content type", b"Content-Type: \xff/;;;\r\n"),
    ("bad authorization", b"Authorization: Bearer \xff\r\n"),
    ("bad origin", b"Origin: \xff://[::\r\n"),
    ("bad content length", b"Content-Length: 12abc\r\n"),
    ("two content lengths", b"Content-Length: 2\r\nContent-Length: 3\r\n"),
]


@pytest.mark.parametrize(("what", "header"), HEADERS, ids=[h[0] for h in HEADERS])
def test_malformed_headers_are_4xx(served: tuple[Any, str, _Records], what: str, header: bytes) -> None:
    _, base, _ = served
    host = urlsplit(base).netloc.encode()
    for method, path in ((b"POST", b"/api/stop"), (b"GET", b"/api/lease"), (b"PUT", b"/api/gait")):
        has_length = b"content-length" in header.lower()
        request = (method + b" " + path + b" HTTP/1.1\r\nHost: " + host + b"\r\n" + header
                   + (b"" if has_length else b"Content-Length: 2\r\n") + b"Connection: close\r\n\r\n{}")
        status, _ = _raw(base, request)
        assert status < 500, (what, method, path, status)


def test_an_oversize_body_is_413_before_it_is_sent(served: tuple[Any, str, _Records]) -> None:
    _, base, _ = served
    host = urlsplit(base).netloc.encode()
    # Only the headers go out: the answer comes without the server waiting for (or reading) 10 MB.
    status, head = _raw(base, b"PUT /api/morphology HTTP/1.1\r\nHost: " + host
                        + b"\r\nContent-Type: application/json\r\nContent-Length: 10000000\r\n\r\n")
    assert status == 413 and b"connection: close" in head.lower()


def test_an_oversize_chunked_body_is_413(served: tuple[Any, str, _Records]) -> None:
    _, base, _ = served
    chunks = (b"x" * 16384 for _ in range(MAX_BODY_BYTES // 16384 + 2))
    r = httpx.put(f"{base}/api/morphology", content=chunks, headers={"Content-Type": "application/json"})
    assert r.status_code == 413
    ok = httpx.put(f"{base}/api/morphology", content=(c for c in (b'{"name":', b' "planar"}')),
                   headers={"X-Lease": _lease(base), "Content-Type": "application/json"})
    assert ok.status_code in (202, 409), ok.text  # a chunked body within bounds reaches the route


def test_a_trickling_body_times_out_with_408(served: tuple[Any, str, _Records]) -> None:
    _, base, _ = served
    host = urlsplit(base).netloc.encode()
    # Headers promise 100 bytes; 10 arrive and then nothing: the deadline, not the client, ends it.
    status, _ = _raw(base, b"PUT /api/morphology HTTP/1.1\r\nHost: " + host
                     + b"\r\nContent-Length: 100\r\n\r\n" + b"{" * 10, read_timeout_s=BODY_TIMEOUT_S + 30)
    assert status == 408


FRAMES: list[tuple[str, str | bytes]] = [
    ("binary", b"\x00\x01\x02"),
    ("invalid JSON", "{"),
    ("deep nesting", "[" * 30000 + "]" * 30000),
    ("huge number", '{"type": "heartbeat", "lease": ' + "9" * 5000 + "}"),
    ("lease a number", '{"type": "heartbeat", "lease": 12}'),
    ("lease a list", '{"type": "heartbeat", "lease": ["x"]}'),
    ("lease an object", '{"type": "heartbeat", "lease": {"a": 1}}'),
    ("wrong lease", '{"type": "heartbeat", "lease": "nope"}'),
    ("type a list", '{"type": ["heartbeat"]}'),
    ("not an object", "[1, 2]"),
    ("not UTF-8 as bytes", b'{"type": "\xff"}'),
]


def test_malformed_ws_frames_get_an_error_and_the_socket_stays_up(served: tuple[Any, str, _Records]) -> None:
    _, base, _ = served
    lease = _lease(base)
    with ws_client.connect(base.replace("http://", "ws://") + "/ws", open_timeout=5) as ws:
        for what, frame in FRAMES:
            ws.send(frame)

            def error_reply() -> dict[str, Any] | None:
                msg = json.loads(ws.recv(timeout=5))
                return msg if msg.get("type") == "error" else None

            reply = wait_until(error_reply, what=f"an error reply to {what}")
            assert reply["detail"], what
        ws.send(json.dumps({"type": "heartbeat", "lease": lease}))  # still up, still serving
        assert "mode" in json.loads(ws.recv(timeout=5))


def test_an_oversize_ws_frame_closes_with_1009(served: tuple[Any, str, _Records]) -> None:
    _, base, _ = served
    with ws_client.connect(base.replace("http://", "ws://") + "/ws", open_timeout=5, max_size=None) as ws:
        ws.send("x" * (MAX_BODY_BYTES + 1))
        with pytest.raises(ConnectionClosed) as e:
            while True:
                ws.recv(timeout=10)
    assert e.value.rcvd is not None and e.value.rcvd.code == 1009
