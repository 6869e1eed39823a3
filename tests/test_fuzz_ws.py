"""Random frames on ``/ws`` against a real uvicorn: random JSON values, deep nesting, strings up to and
past the frame bound, wrong types for ``type`` and ``lease``, invalid UTF-8 and binary frames.

Each frame is answered with ``{"type": "error", ...}`` on a socket that stays open, or the socket is
closed with a 1xxx code (1009 for a frame over the bound, 1007 for text that is not UTF-8); the server
logs no traceback, and the console keeps serving (a new client is sent a state with a later tick).
Nobody holds the lease, so no random frame can be a heartbeat the server accepts.
"""

from __future__ import annotations

import json
import logging
from collections.abc import Iterator
from dataclasses import dataclass

import pytest
from hypothesis import HealthCheck, example, given, settings
from hypothesis import strategies as st
from websockets.exceptions import ConnectionClosed
from websockets.sync.client import ClientConnection, connect

from server.api.routes.ws import MAX_MESSAGE_BYTES
from tests.conftest import fake_controller, live_server

pytestmark = pytest.mark.integration

REPLY_TIMEOUT_S = 20.0
"""A frame not answered in this long is a hang (an answer takes milliseconds)."""

MESSAGE_TOO_BIG = 1009
INVALID_PAYLOAD = 1007


@dataclass(frozen=True)
class Frame:
    """One client frame: its payload, and whether it goes as a text frame."""

    payload: bytes
    text: bool

    def __repr__(self) -> str:
        kind = "text" if self.text else "binary"
        head = self.payload[:60]
        return f"Frame({kind}, {len(self.payload)} bytes, {head!r}{'...' if len(self.payload) > 60 else ''})"

    @property
    def expected_close(self) -> int | None:
        """The close code this frame must get, or None if it must be answered with an error."""
        if len(self.payload) > MAX_MESSAGE_BYTES:
            return MESSAGE_TOO_BIG
        if self.text:
            try:
                self.payload.decode("utf-8")
            except UnicodeDecodeError:
                return INVALID_PAYLOAD
        return None


class Records(logging.Handler):
    """Every log record, from the server's loggers and uvicorn's (which do not propagate to the root)."""

    LOGGERS = ("", "uvicorn", "uvicorn.error", "uvicorn.access", "server", "asyncio")

    def __init__(self) -> None:
        super().__init__(logging.DEBUG)
        self.records: list[logging.LogRecord] = []

    def emit(self, record: logging.LogRecord) -> None:
        self.records.append(record)

    def tracebacks(self) -> list[str]:
        return [f"{r.name}: {r.getMessage()}" for r in self.records
                if r.exc_info or "Traceback" in r.getMessage() or "Exception in ASGI" in r.getMessage()]


@dataclass
class Served:
    url: str
    records: Records
    last_tick: int = -1


@pytest.fixture(scope="module")
def served() -> Iterator[Served]:
    records = Records()
    loggers = [logging.getLogger(name) for name in Records.LOGGERS]
    with fake_controller() as (_controller, app), live_server(app) as base:
        # Only now: uvicorn's start-up (dictConfig) replaces the handlers of its own loggers.
        for logger in loggers:
            logger.addHandler(records)
        try:
            yield Served(url=base.replace("http://", "ws://") + "/ws", records=records)
        finally:
            for logger in loggers:
                logger.removeHandler(records)


# --- frames -----------------------------------------------------------------------------------------

json_values = st.recursive(
    st.none() | st.booleans() | st.integers() | st.floats(allow_nan=False) | st.text(max_size=40),
    lambda inner: st.lists(inner, max_size=5) | st.dictionaries(st.text(max_size=10), inner, max_size=5),
    max_leaves=30,
)

odd_numbers = st.sampled_from(["NaN", "Infinity", "-Infinity", "1e999999", "9" * 5000, "-0", "1" + "0" * 430])


def _text(value: str) -> Frame:
    return Frame(value.encode("utf-8"), text=True)


def _nested(depth: int, kind: str) -> str:
    if kind == "list":
        return "[" * depth + "]" * depth
    if kind == "object":
        return '{"a":' * depth + "1" + "}" * depth
    return '{"type":' * depth + '"heartbeat"' + "}" * depth


def _sized(n_bytes: int, kind: str) -> Frame:
    """A frame of exactly ``n_bytes``: a heartbeat with a huge lease, a huge string, or a binary blob."""
    if kind == "binary":
        return Frame(b"\x00" * n_bytes, text=False)
    head, tail = ('{"type": "heartbeat", "lease": "', '"}') if kind == "lease" else ('"', '"')
    fill = n_bytes - len(head) - len(tail)
    if kind == "multibyte":
        # Three bytes per character: the size the server checks is bytes, not characters.
        return _text(head + "€" * (fill // 3) + "x" * (fill % 3) + tail)
    return _text(head + "x" * fill + tail)


frames = st.one_of(
    json_values.map(lambda v: _text(json.dumps(v))),
    st.fixed_dictionaries({"type": json_values, "lease": json_values}).map(lambda v: _text(json.dumps(v))),
    st.fixed_dictionaries({"type": st.just("heartbeat")}, optional={"lease": json_values})
    .map(lambda v: _text(json.dumps(v))),
    st.builds(lambda n: _text(f'{{"type": "heartbeat", "lease": {n}}}'), odd_numbers),
    st.text(max_size=200).map(_text),
    st.builds(_nested, st.integers(1, 30_000), st.sampled_from(["list", "object", "type"])).map(_text),
    st.builds(_sized, st.one_of(st.sampled_from([MAX_MESSAGE_BYTES, MAX_MESSAGE_BYTES + 1]),
                                st.integers(MAX_MESSAGE_BYTES - 16, MAX_MESSAGE_BYTES + 16),
                                st.integers(2, 2 * MAX_MESSAGE_BYTES)),
              st.sampled_from(["lease", "string", "multibyte", "binary"])),
    st.binary(max_size=300).map(lambda b: Frame(b, text=False)),
)

not_utf8 = st.binary(min_size=1, max_size=100).map(lambda b: Frame(b"\xff" + b, text=True))


# --- the exchange -----------------------------------------------------------------------------------


def answer(ws: ClientConnection) -> str | int:
    """The server's answer to the frame just sent: ``"error"``, or the close code it sent."""
    while True:
        try:
            message = ws.recv(timeout=REPLY_TIMEOUT_S)
        except ConnectionClosed as exc:
            assert exc.rcvd is not None, f"the server dropped the socket without a close frame: {exc!r}"
            return exc.rcvd.code
        except TimeoutError:
            raise AssertionError(f"no answer within {REPLY_TIMEOUT_S} s") from None
        assert isinstance(message, str), f"the server sent a binary frame: {message[:80]!r}"
        body = json.loads(message)
        if body.get("type") == "error":
            assert isinstance(body.get("detail"), str) and body["detail"], body
            return "error"
        assert "tick" in body, f"neither a state nor an error: {message[:200]}"


def tick_after(url: str, last: int) -> int:
    """The first tick past ``last`` that a new client is sent (the console still serves, and ticks)."""
    with connect(url, open_timeout=10, max_size=None) as ws:
        while True:
            try:
                tick = int(json.loads(ws.recv(timeout=REPLY_TIMEOUT_S))["tick"])
            except TimeoutError:
                raise AssertionError(f"no state past tick {last} within {REPLY_TIMEOUT_S} s") from None
            if tick > last:
                return tick


@settings(max_examples=60, deadline=None, database=None,
          suppress_health_check=[HealthCheck.too_slow, HealthCheck.data_too_large])
@given(sent=st.lists(frames, min_size=1, max_size=4))
# The edges, every run: at the bound (answered) and one byte past it (closed), text and binary.
@example(sent=[_sized(MAX_MESSAGE_BYTES, "lease"), _sized(MAX_MESSAGE_BYTES + 1, "multibyte")])
@example(sent=[_sized(MAX_MESSAGE_BYTES, "binary"), _sized(MAX_MESSAGE_BYTES + 1, "binary")])
@example(sent=[_text(_nested(30_000, "list")), _text(_nested(10_000, "type")),
               _sized(2 * MAX_MESSAGE_BYTES, "string")])
def test_random_frames_get_an_error_or_a_1xxx_close(served: Served, sent: list[Frame]) -> None:
    exchange(served, sent)


@settings(max_examples=5, deadline=None, database=None)
@given(sent=st.lists(not_utf8, min_size=1, max_size=2))
def test_text_frames_that_are_not_utf8_are_closed_1007_without_a_traceback(served: Served,
                                                                           sent: list[Frame]) -> None:
    # uvicorn logs the decoding traceback; the console's log filter makes it one line (server.api.logs).
    exchange(served, sent)


def exchange(served: Served, sent: list[Frame]) -> None:
    """Send ``sent`` on one socket; check each answer, the log and that the console still ticks."""
    with connect(served.url, open_timeout=10, max_size=None, close_timeout=5) as ws:
        for frame in sent:
            try:
                ws.send(frame.payload, text=frame.text)
            except ConnectionClosed as exc:
                raise AssertionError(f"the socket closed before {frame!r} was sent: {exc!r}") from None
            got = answer(ws)
            expected = frame.expected_close
            if expected is None:
                assert got == "error", f"{frame!r}: expected an error message, got close {got}"
            else:
                assert got == expected, f"{frame!r}: expected close {expected}, got {got!r}"
                assert 1000 <= expected < 2000
                break
    assert not served.records.tracebacks(), served.records.tracebacks()
    served.last_tick = tick_after(served.url, served.last_tick)


def test_frame_bound_is_the_documented_one() -> None:
    """The fuzzed sizes straddle the bound the API documents (64 KiB)."""
    assert MAX_MESSAGE_BYTES == 64 * 1024
    assert len(_sized(MAX_MESSAGE_BYTES, "multibyte").payload) == MAX_MESSAGE_BYTES
    assert len(_sized(MAX_MESSAGE_BYTES + 1, "lease").payload) == MAX_MESSAGE_BYTES + 1
