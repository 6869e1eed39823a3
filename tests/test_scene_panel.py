"""The viser panel as a thin client of the core: driven through its real WebSocket (via the proxy).

A malicious client can send any value regardless of the widgets' ranges: the core refuses it, nothing
changes, and that client is told why next to the widget. The page and the panel of one browser are one
operator: the panel of a socket carrying the page's session cookie acts under the page's lease.
"""

from __future__ import annotations

import asyncio
import html
import math
from collections.abc import Iterator
from types import SimpleNamespace
from typing import Any

import numpy as np
import pytest
import viser
from viser import _messages

from server.api.viser_proxy import SESSION_HEADER as PROXY_SESSION_HEADER
from server.core.bounds import BETA_BOUND, PARAM_BOUNDS
from server.core.commands import Command, PatchGait, SetMorphology
from server.core.errors import Rejected
from server.core.state import State
from server.scene import SESSION_HEADER
from server.scene.operators import Area
from server.scene.props import Shown
from server.scene.status import slider_label
from tests.conftest import wait_until
from tests.e2e.stack import Stack, ViserWireClient, encode, open_wire_client, running_stack, take_in_panel

pytestmark = pytest.mark.integration

SESSION_COOKIE = "milr_session"


@pytest.fixture
def stack() -> Iterator[Stack]:
    with running_stack() as s:
        yield s


def core_refusal(stack: Stack, command: Command, *, lease_id: str | None) -> Rejected:
    """What the core answers ``command`` directly (every front end must show the same message)."""
    with pytest.raises(Rejected) as refused:
        stack.controller.submit(command, source="test", lease_id=lease_id)
    return refused.value


def unchanged(before: State, after: State) -> None:
    assert after.gait == before.gait
    assert after.morphology == before.morphology
    assert after.mode == before.mode


def wait_note(stack: Stack, client: ViserWireClient, cid: int, area: Area, text: str) -> str:
    """Wait until ``client`` was sent a refusal line under ``area`` containing ``text``; return it."""
    operator = stack.scene.panel.operators.get(cid)
    assert operator is not None
    note = operator.notes[area]
    return wait_until(
        lambda: next((t for t in client.texts(note) if html.escape(text) in t), None),
        what=f"the {area} refusal {text!r} on the wire",
    )


@pytest.mark.parametrize(
    ("key", "value"), [("G", 1000.0), ("xi", -7.0), ("A_deg", math.nan), ("offset_deg", math.inf)]
)
def test_an_out_of_bound_slider_value_is_refused_by_the_core_and_shown_to_that_client(
    stack: Stack, key: str, value: float
) -> None:
    panel = stack.scene.panel
    bound = PARAM_BOUNDS[key]
    client, cid = open_wire_client(stack)
    bystander, other = open_wire_client(stack)
    try:
        take_in_panel(stack, client, cid)  # in control: the value, not the lease, is what is refused
        before = stack.controller.snapshot()
        shown_before = panel.sliders[key].value
        expected = core_refusal(stack, PatchGait(((bound.attr, bound.to_si(value)),)),
                                lease_id=panel.operators.lease_id(cid))
        assert expected.field == key

        client.set_value(panel.sliders[key], value)
        line = wait_note(stack, client, cid, "gait", expected.message)
        assert key in line
        unchanged(before, stack.controller.snapshot())
        wait_until(lambda: panel.sliders[key].value == shown_before, what="the slider to snap back")
        # Only the client that sent it is told.
        assert panel.operators.note_text(other, "gait") is None
        assert not bystander.saw(html.escape(expected.message))
    finally:
        client.close()
        bystander.close()


def test_an_out_of_bound_beta_entry_is_refused_and_the_editor_snaps_back(stack: Stack) -> None:
    panel = stack.scene.panel
    client, cid = open_wire_client(stack)
    try:
        take_in_panel(stack, client, cid)
        before = stack.controller.snapshot()
        client.set_value(panel.beta_inputs[2], 36000.0)
        wait_until(lambda: panel.beta_inputs[2].value == 36000.0, what="the typed beta to arrive")
        beta = tuple(BETA_BOUND.to_si(float(h.value)) for h in panel.beta_inputs)
        expected = core_refusal(stack, SetMorphology(name="custom", beta=beta),
                                lease_id=panel.operators.lease_id(cid))
        assert expected.field is not None and expected.field.startswith("beta_deg")

        client.click(panel.beta_apply)
        line = wait_note(stack, client, cid, "morphology", expected.message)
        assert "beta_deg" in line and "36000" in line
        unchanged(before, stack.controller.snapshot())
        wait_until(lambda: panel.beta_inputs[2].value == BETA_BOUND.from_si(before.morphology.beta[2]),
                   what="the beta editor to snap back to the state")
    finally:
        client.close()


def test_the_turning_offset_slider_follows_the_bounds_table(stack: Stack) -> None:
    panel = stack.scene.panel
    bound = PARAM_BOUNDS["offset_deg"]
    s = panel.sliders["offset_deg"]
    assert (s.min, s.max, s.step) == (bound.lo, bound.hi, bound.step)
    assert s.label == slider_label("offset_deg") == "turning offset (deg)"
    assert s.value == bound.from_si(stack.controller.snapshot().gait.offset)
    assert stack.controller.snapshot().gait.name in bound.gaits and s.visible
    client, cid = open_wire_client(stack)
    try:
        take_in_panel(stack, client, cid)
        client.set_value(s, 10.0)
        wait_until(lambda: math.isclose(stack.controller.snapshot().gait.offset, math.radians(10.0)),
                   what="the offset to reach the core's gait target")
        assert stack.state()["gait"]["offset_deg"] == pytest.approx(10.0)
        client.click(panel.gait_buttons["sidewinding"])
        wait_until(lambda: stack.controller.snapshot().gait.name == "sidewinding", what="the gait switch")
        wait_until(lambda: not s.visible, what="the offset slider to hide for sidewinding")
    finally:
        client.close()


def page_session(http: Any) -> str:
    """The console session the API gave this HTTP client (its cookie jar keeps it)."""
    session = http.cookies.get(SESSION_COOKIE)
    assert session, "the API set no session cookie"
    return str(session)


def test_the_panel_of_the_pages_browser_acts_under_the_pages_lease(stack: Stack) -> None:
    assert PROXY_SESSION_HEADER == SESSION_HEADER  # the proxy writes what the panel reads
    panel = stack.scene.panel
    with stack.http() as page:
        r = page.post("/api/lease", json={"name": "console page"})
        assert r.status_code == 200, r.text
        session = page_session(page)
        linked, lid = open_wire_client(stack, headers={"Cookie": f"{SESSION_COOKIE}={session}"})
        # A client cannot claim a session by sending the proxy's header itself: only the cookie counts.
        stranger, sid = open_wire_client(stack, headers={SESSION_HEADER: session})
        try:
            linked_op, stranger_op = panel.operators.get(lid), panel.operators.get(sid)
            assert linked_op is not None and stranger_op is not None
            assert linked_op.session == session
            assert stranger_op.session is None
            wait_until(lambda: "this console (console page)" in linked_op.lease_text.content,
                       what="the linked panel to show the page's lease as its own")
            assert not linked_op.take.visible and linked_op.release.visible
            wait_until(lambda: "console page" in stranger_op.lease_text.content,
                       what="the other panel's control line")
            assert "this console" not in stranger_op.lease_text.content

            # The other client cannot drive while the page holds the lease.
            stranger.click(panel.run)
            line = wait_until(lambda: panel.operators.note_text(sid, "control"), what="Run refused")
            assert "console page" in line
            assert stack.controller.snapshot().mode == "idle"
            stranger.click(stranger_op.take)
            wait_until(lambda: "Take control refused" in (panel.operators.note_text(sid, "control") or ""),
                       what="Take control refused")
            assert stack.state()["lease"]["holder"] == "console page"

            # The page's browser drives from the panel with the page's lease.
            linked.click(panel.run)
            wait_until(lambda: stack.controller.snapshot().mode == "running", what="the linked Run to run")
            last = stack.state()["last_command"]
            assert last["kind"] == "Run" and last["source"] == f"viser:{lid}"
            assert panel.operators.note_text(lid, "control") is None
            stranger.click(panel.home)
            wait_until(lambda: "Home refused" in (panel.operators.note_text(sid, "control") or ""),
                       what="the other client's Home refused")
            assert stack.controller.snapshot().mode == "running"
        finally:
            linked.close()
            stranger.close()
        # The linked panel did not take the lease itself: its socket closing leaves the page in control.
        wait_until(lambda: panel.operators.get(lid) is None, what="the panel to forget the closed client")
        assert stack.state()["lease"]["holder"] == "console page"
        assert page.get("/api/lease").json()["yours"] is True


def test_control_taken_in_the_panel_is_the_pages_too(stack: Stack) -> None:
    panel = stack.scene.panel
    with stack.http() as page:
        assert page.get("/api/lease").json()["yours"] is False
        session = page_session(page)
        linked, lid = open_wire_client(stack, headers={"Cookie": f"{SESSION_COOKIE}={session}"})
        try:
            operator = panel.operators.get(lid)
            assert operator is not None and operator.session == session
            linked.click(operator.take)
            wait_until(lambda: stack.state()["lease"] is not None, what="the panel to take control")
            status = page.get("/api/lease").json()
            assert status["yours"] is True and status["holder"] == f"viser client {lid}"
            # The page drives with that lease.
            r = page.patch("/api/gait", json={"G": 0.5}, headers={"X-Lease": status["lease"]})
            assert r.status_code == 202, r.text
            wait_until(lambda: stack.controller.snapshot().gait.G == 0.5, what="the page's patch")
        finally:
            linked.close()
        # The panel took it, so its client closing gives it back (the deadman hinges on the socket).
        wait_until(lambda: stack.state()["lease"] is None, what="the lease to be released on disconnect")
        assert page.get("/api/lease").json()["yours"] is False


def test_the_panel_heartbeats_its_lease_while_its_client_is_connected() -> None:
    with running_stack(deadman_s=0.3) as stack:
        panel = stack.scene.panel
        client, cid = open_wire_client(stack)
        try:
            take_in_panel(stack, client, cid)
            client.click(panel.run)
            wait_until(lambda: stack.controller.snapshot().mode == "running", what="the panel's Run")
            # Ten deadman periods of gait-loop ticks later, the panel's heartbeat still holds the lease.
            start = stack.controller.snapshot().tick
            wait_until(lambda: stack.controller.snapshot().tick > start + 10 * 0.3 * 100, what="300 ticks")
            state = stack.controller.snapshot()
            assert state.mode == "running" and state.lease is not None
            assert state.lease.holder == f"viser client {cid}"
        finally:
            client.close()
        wait_until(lambda: stack.controller.snapshot().lease is None, what="the lease to go with the socket")


def test_a_client_cannot_rewrite_a_shared_widget_through_the_proxy(stack: Stack) -> None:
    panel = stack.scene.panel
    client, _ = open_wire_client(stack)
    try:
        # viser would apply these to the shared widgets: no callback on the E-STOP, Run gone.
        for handle, updates in ((panel.estop, {"update_cb": []}), (panel.run, {"removed": True})):
            client.ws.send(encode(_messages.GuiUpdateMessage(uuid=handle._impl.uuid, updates=updates)))
        client.click(panel.estop)
        wait_until(lambda: stack.controller.snapshot().mode == "estop", what="the E-STOP to still work")
        assert panel.estop._impl.update_cb and not panel.run._impl.removed
    finally:
        client.close()


@pytest.mark.parametrize("mode", ["compliant", "home"])
def test_the_transition_dropdown_reaches_the_core(stack: Stack, mode: str) -> None:
    panel = stack.scene.panel
    client, cid = open_wire_client(stack)
    try:
        take_in_panel(stack, client, cid)
        client.set_value(panel.transition, mode)
        wait_until(lambda: panel.transition.value == mode, what="the dropdown to take the choice")
        assert panel.transition_mode() == mode
        client.click(panel.morph_buttons["sidewinding"])
        tr = wait_until(lambda: stack.controller.snapshot().transition, what="the transition to start")
        assert tr.mode == mode
        wait_until(lambda: f"transition <b>{mode}</b>" in panel.status.content, what="the mode in the status")
    finally:
        client.close()


def test_default_leaves_the_transition_mode_to_the_setting(stack: Stack) -> None:
    panel = stack.scene.panel
    assert panel.transition.value == "default" and panel.transition_mode() is None
    client, cid = open_wire_client(stack)
    try:
        take_in_panel(stack, client, cid)
        client.click(panel.morph_buttons["sidewinding"])
        tr = wait_until(lambda: stack.controller.snapshot().transition, what="the transition to start")
        assert tr.mode == stack.controller.config.transition_mode
    finally:
        client.close()


def test_the_per_joint_g_editor_sends_one_patch_with_a_value_per_joint(stack: Stack) -> None:
    panel = stack.scene.panel
    g = PARAM_BOUNDS["G"]
    assert all((h.min, h.max, h.step) == (g.lo, g.hi, g.step) for h in panel.g_inputs)
    assert len(panel.g_inputs) == panel.n
    client, cid = open_wire_client(stack)
    try:
        take_in_panel(stack, client, cid)
        wanted = [0.0, 0.5, 1.0, 1.5, 2.0][: panel.n]
        for h, v in zip(panel.g_inputs, wanted, strict=True):
            client.set_value(h, v)
        wait_until(lambda: [h.value for h in panel.g_inputs] == wanted, what="the editor to hold the values")
        client.click(panel.g_apply)
        c = stack.controller
        wait_until(lambda: isinstance(g := c.snapshot().gait.G, tuple) and np.allclose(g, wanted),
                   what="the per-joint G in the core")
        state = stack.state()
        assert state["gait"]["G"] == pytest.approx(wanted)
        assert state["last_command"]["kind"] == "PatchGait"
        # The one slider sets every joint again, and the editor follows.
        client.set_value(panel.sliders["G"], 0.75)
        wait_until(lambda: np.allclose(stack.controller.snapshot().gait.G, 0.75), what="one G for all")
        wait_until(lambda: all(h.value == pytest.approx(0.75) for h in panel.g_inputs),
                   what="the editor to follow the state")
    finally:
        client.close()


def test_a_client_value_is_not_lost_to_a_sync_before_its_callback(stack: Stack) -> None:
    """viser stores the value a client sends, then runs the widget's callback on its loop; the updater
    thread may sync the panel in between. The callback must still send the client's value. Only the
    interleaving is staged: the store is viser's own attribute, the callbacks are the panel's real ones."""
    panel = stack.scene.panel
    # The live updater syncs too; a value staged here waits longer than a callback ever does, so it must
    # not be taken back meanwhile on a loaded machine (the take-back is tested on its own below).
    panel._shown.pending_s = 60.0
    client, cid = open_wire_client(stack)
    try:
        take_in_panel(stack, client, cid)
        viewer = stack.scene.server.get_clients()[cid]
        slider = panel.sliders["A_deg"]
        target = float(slider.value) + 5.0
        slider._impl.value = target
        panel.sync(stack.controller.snapshot())  # the updater, between viser's store and the callback
        assert slider.value == target, "sync() overwrote a client's slider move"
        asyncio.run(panel._slider_moved("A_deg")(viser.GuiEvent(viewer, cid, slider)))
        wanted = math.radians(target)
        wait_until(lambda: math.isclose(stack.controller.snapshot().gait.A, wanted),
                   what=f"the core to take the slider's {target} deg")
        # A β entry, the same way, then applied.
        entry = panel.beta_inputs[1]
        typed = float(entry.value) + 10.0
        entry._impl.value = typed
        panel.sync(stack.controller.snapshot())
        assert entry.value == typed, "sync() overwrote a client's typed beta"
        asyncio.run(panel._beta_edited(1)(viser.GuiEvent(viewer, cid, entry)))
        client.click(panel.beta_apply)
        beta = BETA_BOUND.to_si(typed)
        wait_until(lambda: (m := stack.controller.snapshot().morphology).name == "custom"
                   and math.isclose(m.beta[1], beta), what=f"the core to take beta {typed}")
    finally:
        client.close()


def test_shown_leaves_a_clients_value_until_its_callback_settles_it() -> None:
    now = [0.0]
    shown = Shown(pending_s=2.0, clock=lambda: now[0])
    widget = SimpleNamespace(value=0.0)
    assert shown.show("w", widget, 1.0) and widget.value == 1.0
    widget.value = 7.0  # a client's value, its callback not run yet
    assert not shown.show("w", widget, 1.0) and widget.value == 7.0
    shown.take("w", 7.0)  # the callback read it
    assert shown.show("w", widget, 2.0) and widget.value == 2.0
    widget.value = 9.0  # a client's value that nothing settles (its callback never ran)...
    assert not shown.show("w", widget, 2.0)
    now[0] = 1.9
    assert not shown.show("w", widget, 2.0) and widget.value == 9.0
    now[0] = 2.0
    assert shown.show("w", widget, 2.0) and widget.value == 2.0  # ...is taken back after pending_s
    widget.value = 5.0
    shown.forget("w")  # e.g. a view-only client's move: sync puts its own value back at once
    assert shown.show("w", widget, 2.0) and widget.value == 2.0
    shown.put("w", widget, 3.0)  # a snap-back is known as shown
    assert widget.value == 3.0 and shown.show("w", widget, 4.0) and widget.value == 4.0


def test_assign_sets_a_prop_only_when_it_changes() -> None:
    from server.scene.props import assign

    class Handle:  # stands in for a viser handle: only the attribute protocol matters here
        def __init__(self) -> None:
            self.sets: list[tuple[str, object]] = []
            object.__setattr__(self, "visible", False)

        def __setattr__(self, name: str, value: object) -> None:
            if name != "sets":
                self.sets.append((name, value))
            object.__setattr__(self, name, value)

    h = Handle()
    assign(h, "visible", False)
    assert h.sets == []
    assign(h, "visible", True)
    assert h.sets == [("visible", True)] and h.visible is True
    object.__setattr__(h, "visible", math.nan)  # what a client may have sent: never equal, so put back
    assign(h, "visible", True)
    assert h.sets[-1] == ("visible", True)


def test_commands_run_off_visers_event_loop_in_order_and_the_estop_on_a_lane_of_its_own(
    stack: Stack, monkeypatch: pytest.MonkeyPatch
) -> None:
    """The REST call of a command never runs on viser's loop (it would hold every viewer's frames for a
    round trip), the updates of a drag reach the console in the order they were sent, and an E-STOP is
    delivered while another command still waits for the console."""
    import asyncio
    import threading

    panel = stack.scene.panel
    client, cid = open_wire_client(stack)
    try:
        take_in_panel(stack, client, cid)
        seen: list[tuple[str, str, bool]] = []
        sent_g: list[float] = []
        hold = threading.Event()
        real_submit = panel.controller.submit

        def submit(command: Command, **kwargs: Any) -> int:
            try:
                asyncio.get_running_loop()
                on_a_loop = True
            except RuntimeError:
                on_a_loop = False
            seen.append((type(command).__name__, threading.current_thread().name, on_a_loop))
            if isinstance(command, PatchGait):
                sent_g.append(dict(command.changes)["G"])
            if isinstance(command, SetMorphology):
                hold.wait(30.0)  # a console that takes its time answering this one
            return real_submit(command, **kwargs)

        monkeypatch.setattr(panel.controller, "submit", submit)
        values = [0.1, 0.2, 0.3, 0.4, 0.5, 0.6]
        for v in values:
            client.set_value(panel.sliders["G"], v)
        wait_until(lambda: len(sent_g) == len(values), what="every update of the drag sent")
        assert sent_g == pytest.approx([PARAM_BOUNDS["G"].to_si(v) for v in values])
        patches = [s for s in seen if s[0] == "PatchGait"]
        assert all(thread.startswith("scene-commands") and not loop for _, thread, loop in patches), patches

        client.click(panel.morph_buttons["sidewinding"])
        wait_until(lambda: any(s[0] == "SetMorphology" for s in seen), what="the morphology on its lane")
        client.click(panel.estop)
        wait_until(lambda: stack.controller.snapshot().mode == "estop",
                   what="the E-STOP while the morphology still waits")
        estop = next(s for s in seen if s[0] == "EStop")
        assert estop[1].startswith("scene-estop") and not estop[2]
        assert not hold.is_set()
    finally:
        hold.set()
        client.close()


def test_a_failing_panel_callback_is_logged_as_its_failure_not_as_a_malformed_message(
    stack: Stack, monkeypatch: pytest.MonkeyPatch, caplog: pytest.LogCaptureFixture
) -> None:
    panel = stack.scene.panel
    client, cid = open_wire_client(stack)
    try:
        take_in_panel(stack, client, cid)

        def broken(command: Command, **kwargs: Any) -> int:
            raise ValueError("a bug of the panel's own")

        monkeypatch.setattr(panel.controller, "submit", broken)
        with caplog.at_level("INFO"):
            client.click(panel.run)
            record = wait_until(lambda: next((r for r in caplog.records
                                              if "3D panel: Run failed" in r.getMessage()), None),
                                what="the Run callback's failure in the log")
        assert record.exc_info is not None and "a bug of the panel's own" in str(record.exc_info[1])
        assert not [r for r in caplog.records if "malformed" in r.getMessage()]
        # Nothing ran (motion, not mode: a machine starved past the Bus Watchdog faults the idle robot).
        assert stack.controller.snapshot().motion == "idle"
    finally:
        client.close()
