"""The 3D panel's security: nobody commands through viser without the token (non-loopback), from a
foreign origin (loopback), or straight on viser's own loopback port; frames are bounded at the proxy;
malformed frames never break the proxy, viser or the console; user strings are shown as text.

Every effect is read back from ``controller.snapshot()``. A dropped message is waited for through the
gate's counter, never through a sleep.
"""

from __future__ import annotations

import contextlib
import logging
import random
from collections.abc import Iterator
from typing import Any

import msgspec
import pytest
import websockets
from viser import _messages
from websockets.exceptions import ConnectionClosed
from websockets.sync.client import connect

from server.api.viser_proxy import MAX_CLIENT_FRAME_BYTES, SECRET_HEADER
from server.core.bounds import PARAM_BOUNDS
from server.core.commands import EStop
from server.core.state import State
from server.scene import PROXY_SECRET_HEADER, SESSION_HEADER
from tests.conftest import wait_until
from tests.e2e.stack import (
    VISER_SUBPROTOCOL,
    Stack,
    ViserWireClient,
    encode,
    open_direct_client,
    open_wire_client,
    running_stack,
    take_in_panel,
)

pytestmark = pytest.mark.integration

SESSION_COOKIE = "milr_session"
LOAD_FAULTS = {"bus_watchdog", "motor_timeout", "comm_error"}
"""Faults that a stall of this process can cause on a loaded machine, whatever the frames held."""


@pytest.fixture
def stack() -> Iterator[Stack]:
    with running_stack() as s:
        yield s


def control(state: State) -> tuple[Any, ...]:
    """What a command could change: motion, safety, gait, morphology, lease holder, last command."""
    holder = None if state.lease is None else state.lease.holder
    last = None if state.last_command is None else state.last_command.id
    return state.motion, state.safety, state.gait, state.morphology, holder, last


def test_the_proxy_presents_the_header_the_scene_checks() -> None:
    assert SECRET_HEADER == PROXY_SECRET_HEADER


def test_a_client_straight_on_visers_port_commands_nothing(stack: Stack) -> None:
    panel, gate = stack.scene.panel, stack.scene.gate
    with stack.http() as page:
        # The page holds the lease; the intruder forges its session and a proxy secret of its own.
        r = page.post("/api/lease", json={"name": "console page"})
        assert r.status_code == 200, r.text
        session = page.cookies.get(SESSION_COOKIE)
        assert session
        intruder, cid = open_direct_client(stack, headers={SESSION_HEADER: session, SECRET_HEADER: "guess"})
        try:
            operator = panel.operators.get(cid)
            assert operator is not None and not operator.authorised and operator.session is None
            wait_until(lambda: intruder.saw("View only"), what="the view-only note on the intruder's panel")
            before = stack.controller.snapshot()
            slider = panel.sliders["G"]
            shown = slider.value
            cables = panel.layer_boxes["cables"].value
            dropped = gate.dropped
            intruder.click(operator.take)
            intruder.set_value(slider, PARAM_BOUNDS["G"].lo if shown != PARAM_BOUNDS["G"].lo else 0.5)
            intruder.set_value(panel.layer_boxes["cables"], not cables)
            intruder.click(panel.run)
            intruder.click(panel.gait_buttons["sidewinding"])
            intruder.click(panel.reset)
            intruder.click(panel.estop)
            wait_until(lambda: gate.dropped >= dropped + 7, what="the gate to drop the intruder's 7 messages")
            after = stack.controller.snapshot()
            assert control(after) == control(before)
            assert after.lease is not None and after.lease.holder == "console page"
            assert panel.operators.lease_id(cid) is None
            # Not even the shared widgets moved.
            assert slider.value == shown and panel.layer_boxes["cables"].value == cables
        finally:
            intruder.close()
        page.delete("/api/lease", headers={"X-Lease": r.json()["lease"]})


def test_the_same_actions_through_the_proxy_work(stack: Stack) -> None:
    panel = stack.scene.panel
    client, cid = open_wire_client(stack)
    try:
        operator = panel.operators.get(cid)
        assert operator is not None and operator.authorised
        take_in_panel(stack, client, cid)
        client.set_value(panel.sliders["G"], 0.5)
        wait_until(lambda: stack.controller.snapshot().gait.G == 0.5, what="the slider's patch")
        client.click(panel.run)
        wait_until(lambda: stack.controller.snapshot().motion == "running", what="the panel's Run")
        client.click(panel.estop)
        wait_until(lambda: stack.controller.snapshot().safety == "estop", what="the panel's E-STOP")
    finally:
        client.close()


def test_the_panel_refuses_commands_of_an_unknown_or_view_only_client(stack: Stack) -> None:
    # The second wall, behind the gate: the panel's own submit and lease calls.
    panel = stack.scene.panel
    intruder, cid = open_direct_client(stack)
    try:
        before = stack.controller.snapshot()
        for client_id in (cid, 10_000):
            assert not panel.operators.take(client_id)
        for maybe in (cid, None, 10_000):  # EStop needs no lease: only the panel stands in its way
            assert not panel.submit(EStop(), client_id=maybe, area="control", what="E-STOP")
        assert control(stack.controller.snapshot()) == control(before)
    finally:
        intruder.close()


def test_with_a_token_the_proxy_refuses_a_socket_without_it() -> None:
    with running_stack(token="s3cret-token") as stack:
        for headers in ({}, {"X-Token": "wrong"}, {"Cookie": "milr_token=wrong"}):
            with pytest.raises(websockets.InvalidStatus) as refused:
                connect(f"{stack.ws_url}/viser", subprotocols=[VISER_SUBPROTOCOL], open_timeout=10,
                        additional_headers=headers)
            assert refused.value.response.status_code in (401, 403)
        assert not stack.scene.server.get_clients()
        client, cid = open_wire_client(stack, headers={"X-Token": "s3cret-token"})
        try:
            take_in_panel(stack, client, cid)
            client.click(stack.scene.panel.run)
            wait_until(lambda: stack.controller.snapshot().motion == "running", what="the proxied Run")
        finally:
            client.close()


@pytest.mark.parametrize("origin", ["http://evil.example", "null", "http://127.0.0.1.evil.example"])
def test_the_proxy_refuses_a_foreign_origin(stack: Stack, origin: str) -> None:
    with pytest.raises(websockets.InvalidStatus) as refused:
        connect(f"{stack.ws_url}/viser", subprotocols=[VISER_SUBPROTOCOL], open_timeout=10,
                origin=websockets.Origin(origin))
    assert refused.value.response.status_code == 403
    assert not stack.scene.server.get_clients()


def estop_click(uuid: str, *, size: int) -> bytes:
    """A click on the E-STOP that viser would act on, padded to exactly ``size`` bytes.

    The padding is a first ``uuid`` entry: msgpack keeps the last of a repeated key, so the frame still
    decodes to a plain click."""
    e = msgspec.msgpack.encode
    head = b"\x84" + e("type") + e("GuiUpdateMessage") + e("uuid")
    tail = e("uuid") + e(uuid) + e("updates") + e({"value": True})
    n = size - len(head) - len(tail)
    for _ in range(4):  # the string's header grows with its length
        frame = head + e("x" * n) + tail
        n += size - len(frame)
    assert len(frame) == size
    return frame


def test_a_frame_over_the_bound_closes_with_1009_and_is_not_forwarded(stack: Stack) -> None:
    panel = stack.scene.panel
    over = estop_click(panel.estop._impl.uuid, size=MAX_CLIENT_FRAME_BYTES + 1)
    assert len(over) == MAX_CLIENT_FRAME_BYTES + 1
    client, _ = open_wire_client(stack)
    before = stack.controller.snapshot()
    client.ws.send(over)
    wait_until(lambda: client.ws.close_code is not None, what="the proxy to close the socket")
    assert client.ws.close_code == 1009
    client.close()
    assert control(stack.controller.snapshot()) == control(before)
    # The same click at the bound is forwarded and acted on: the bound, not the content, refused it.
    at = estop_click(panel.estop._impl.uuid, size=MAX_CLIENT_FRAME_BYTES)
    assert len(at) == MAX_CLIENT_FRAME_BYTES
    client, _ = open_wire_client(stack)
    try:
        client.ws.send(at)
        wait_until(lambda: stack.controller.snapshot().safety == "estop", what="the E-STOP at the bound")
    finally:
        client.close()


class _Errors(logging.Handler):
    """Collects every ERROR record (a traceback of the proxy, viser or uvicorn)."""

    def __init__(self) -> None:
        super().__init__(logging.ERROR)
        self.records: list[logging.LogRecord] = []

    def emit(self, record: logging.LogRecord) -> None:
        self.records.append(record)


def _random_frames(rng: random.Random, stack: Stack) -> Iterator[bytes | str]:
    panel = stack.scene.panel
    valid = [
        encode(_messages.GuiUpdateMessage(uuid=panel.layer_boxes["cables"]._impl.uuid,
                                          updates={"value": True})),
        encode(_messages.GuiUpdateMessage(uuid=panel.sliders["G"]._impl.uuid, updates={"value": 0.5})),
        encode(_messages.ViewerCameraMessage(
            wxyz=(1.0, 0.0, 0.0, 0.0), position=(0.0, -1.0, 0.5), fov=1.0, near=0.01, far=100.0,
            image_height=480, image_width=640, look_at=(0.0, 0.0, 0.0), up_direction=(0.0, 0.0, 1.0),
        )),
    ]
    types = sorted(_messages.Message._subclass_from_type_string())
    junk: list[Any] = [None, True, -1, 2**63 - 1, 1e308, float("nan"), "", "x" * 300, b"\x00" * 40, [], {}]
    for i in range(400):
        kind = i % 6
        if kind == 0:
            yield rng.randbytes(rng.randrange(0, 3000))
        elif kind == 1:  # a real message with bytes flipped, cut or inserted
            frame = bytearray(rng.choice(valid))
            for _ in range(rng.randrange(1, 4)):
                at = rng.randrange(len(frame))
                op = rng.randrange(3)
                if op == 0:
                    frame[at] = rng.randrange(256)
                elif op == 1:
                    del frame[at:at + rng.randrange(1, 8)]
                else:
                    frame[at:at] = rng.randbytes(rng.randrange(1, 8))
            yield bytes(frame)
        elif kind == 2:  # a known message type with fields of the wrong types
            fields = {rng.choice(["uuid", "updates", "wxyz", "position", "fov", "value", "props", "name"]):
                      rng.choice(junk) for _ in range(rng.randrange(0, 5))}
            yield msgspec.msgpack.encode({"type": rng.choice(types), **fields})
        elif kind == 3:  # a value of the wrong type for a real widget
            widget = rng.choice([panel.sliders["G"], panel.beta_inputs[0], panel.layer_boxes["cables"]])
            uuid = widget._impl.uuid
            yield msgspec.msgpack.encode({"type": "GuiUpdateMessage", "uuid": uuid,
                                          "updates": {"value": rng.choice(junk)}})
        elif kind == 4:  # deep nesting
            yield b"\x91" * rng.randrange(10, 60_000) + b"\xc0"
        else:
            yield "".join(chr(rng.randrange(1, 0x2FFF)) for _ in range(rng.randrange(0, 200)))


def test_random_frames_through_the_proxy_never_break_it(stack: Stack) -> None:
    errors = _Errors()
    watched = [logging.getLogger(), logging.getLogger("uvicorn"), logging.getLogger("uvicorn.error")]
    for logger in watched:
        logger.addHandler(errors)
    rng = random.Random(20240613)
    before = stack.state()["last_command"]
    client: ViserWireClient | None = None
    closes: list[int | None] = []
    try:
        for frame in _random_frames(rng, stack):
            if client is None:
                client = ViserWireClient(f"{stack.ws_url}/viser")
            with contextlib.suppress(ConnectionClosed):
                client.ws.send(frame)
            if isinstance(frame, str):  # the proxy closes the socket: wait for it, so no frame is lost
                wait_until(lambda c=client: c.ws.close_code is not None, what="the close after a text frame")
            if client.ws.close_code is not None:
                closes.append(client.ws.close_code)
                client.close()
                client = None
        if client is not None:
            client.close()
            client = None
        # The proxy and viser still serve: a new client through the proxy is seen and can drive.
        fresh, cid = open_wire_client(stack)
        try:
            take_in_panel(stack, fresh, cid)
        finally:
            fresh.close()
    finally:
        if client is not None:
            client.close()
        for logger in watched:
            logger.removeHandler(errors)
    assert closes.count(1003) == 400 // 6  # every text frame, and nothing else, closed its socket
    assert len(closes) == closes.count(1003), closes
    start = stack.controller.snapshot().tick
    state = stack.state()
    # No frame moved the robot or got a command applied. A loaded machine may stall this process (the
    # emulator, viser and the test share it) past the Bus Watchdog: that fault is the machine's, and it is
    # allowed; any other fault is not.
    assert state["motion"] == "idle" and state["last_command"] == before, (state["motion"],
                                                                           state["last_command"])
    assert state["safety"] in ("ok", "estop") or {f["code"] for f in state["faults"]} <= LOAD_FAULTS, \
        state["faults"]
    wait_until(lambda: stack.controller.snapshot().tick > start + 10, what="the gait loop to keep ticking")
    assert not errors.records, [r.getMessage() for r in errors.records]


def test_the_proxy_secret_never_reaches_the_log(stack: Stack, caplog: pytest.LogCaptureFixture) -> None:
    secret = stack.scene.proxy_secret
    assert secret not in repr(stack.scene.gate)
    caplog.set_level(logging.DEBUG)  # websockets logs every handshake header at debug level
    client, cid = open_wire_client(stack)
    try:
        assert stack.scene.panel.operators.authorised(cid)
    finally:
        client.close()
    assert "X-Milr-Proxy" in caplog.text  # the handshake was logged, the value redacted
    assert secret not in caplog.text


MARKUP = '<img src="http://127.0.0.1:9/x"> ![x](http://127.0.0.1:9/y)'
"""A holder name that would make every viewer fetch a URL if it were rendered as HTML or markdown."""


def html_contents(client: ViserWireClient) -> list[str]:
    with client._gui_lock:
        sent = list(client.gui_messages)
    contents = ((m.get("updates") or m.get("props") or {}).get("content") for m in sent)
    return [c for c in contents if isinstance(c, str)]


def test_user_strings_reach_every_viewer_as_text(stack: Stack) -> None:
    panel = stack.scene.panel
    with stack.http() as page:
        lease = page.post("/api/lease", json={"name": MARKUP}).json()["lease"]
        client, cid = open_wire_client(stack)
        bystander, _ = open_wire_client(stack)
        try:
            operator = panel.operators.get(cid)
            assert operator is not None
            client.click(panel.run)  # refused: the page holds the lease, and the refusal names it
            note = wait_until(lambda: panel.operators.note_text(cid, "control"), what="Run refused")
            assert MARKUP in note
            # The refusal line and the control line are escaped HTML (viser's HTML widget does not
            # render markdown, so "![x](...)" stays text).
            wait_until(lambda: any("&lt;img" in t for t in client.texts(operator.notes["control"])),
                       what="the escaped refusal on the wire")
            for viewer in (client, bystander):
                wait_until(lambda v=viewer: any("&lt;img" in c for c in html_contents(v)),
                           what="the escaped control line on the wire")
                assert not any("<img" in c for c in html_contents(viewer))
            # The notification carries the message as a plain string: viser's client shows a
            # notification's title and body as text (checked in Chromium: no request, text shown).
            shown = wait_until(lambda: client.notifications_sent(), what="the refusal notification")
            assert shown[-1]["title"] == "Run refused" and MARKUP in shown[-1]["body"]
            assert not bystander.notifications_sent()
        finally:
            client.close()
            bystander.close()
        page.delete("/api/lease", headers={"X-Lease": lease})


def test_a_holder_named_in_a_warning_is_escaped_in_the_status() -> None:
    with running_stack(deadman_s=0.3) as stack, stack.http() as page:
        client, _ = open_wire_client(stack)
        try:
            r = page.post("/api/lease", json={"name": MARKUP})  # and never a heartbeat
            assert r.status_code == 200, r.text
            wait_until(lambda: any(w.code == "deadman" for w in stack.controller.snapshot().warnings),
                       what="the deadman warning naming the holder")
            wait_until(lambda: "&lt;img" in stack.scene.panel.status.content, what="the escaped warning")
            assert "<img" not in stack.scene.panel.status.content
            wait_until(lambda: any("deadman" in c and "&lt;img" in c for c in html_contents(client)),
                       what="the escaped warning on the wire")
            assert not any("<img" in c for c in html_contents(client))
        finally:
            client.close()
