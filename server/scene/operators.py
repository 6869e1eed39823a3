"""Who drives from the 3D panel: one operator per viser client, joined to the page by the console session.

The panel's widgets are shared by every viser client; what differs per client lives here, as
client-scoped widgets placed inside the shared panel: the control line ("this console" or who else
holds the lease), the Take/Release buttons, and the lines that say why a command was refused.

The page and the 3D panel of one browser are one operator. The FastAPI proxy passes the browser's
console session id (the ``milr_session`` cookie of the iframe's socket) to viser in the
``X-Milr-Session`` header of its upstream handshake; :func:`handshake_session` reads it back from
viser's record of that connection. A client with a session acts under ``controller.lease_for(session)``,
so control taken on the page is this panel's too, and control taken here is taken with
``owner=session``, so the page has it as well. A proxied client without one takes a lease of its own,
with ``owner=None``.

A client that did not come through the proxy (straight on viser's port: its handshake lacks the
proxy's secret, see :mod:`server.scene.access`) is view only: it gets no lease and no command, its
session header is ignored, and its panel says where to open the console instead.

While its client is connected, the panel heartbeats the operator's lease; a lease the panel took
itself is released when the last viser client of that operator disconnects.
"""

from __future__ import annotations

import contextlib
import html
import logging
import re
import threading
from collections.abc import Iterator, Mapping
from dataclasses import dataclass, field
from typing import Any, Literal

import viser

from server.core.errors import Rejected
from server.core.state import State
from server.scene.access import ProxyGate, handshake_header
from server.scene.callbacks import Lane
from server.scene.props import assign

log = logging.getLogger(__name__)

SESSION_HEADER = "X-Milr-Session"
"""Header of viser's handshake carrying the console session (set by ``server.api.viser_proxy``)."""

_SESSION_RE = re.compile(r"[A-Za-z0-9_-]{16,128}")

Area = Literal["control", "gait", "morphology"]
"""Where a refusal is shown: under the control buttons, the gait sliders or the beta editor."""
AREAS: tuple[Area, ...] = ("control", "gait", "morphology")


def plain_html(text: str, *, style: str = "") -> str:
    """HTML showing exactly ``text``: for anything that may hold user-provided strings (lease holders).

    viser renders markdown with raw HTML, so names must never go through markdown.
    """
    body = html.escape(text).replace("\n", "<br>")
    return f'<div style="font-size: 0.875rem; {style}">{body}</div>'


def handshake_session(
    server: viser.ViserServer, client_id: int, *, header: str = SESSION_HEADER
) -> str | None:
    """The console session the proxy put in viser client ``client_id``'s handshake, or None.

    Trust it only for a client the :class:`ProxyGate` authorised: anyone can send this header to viser.
    """
    value = handshake_header(server, client_id, header)
    return value if value is not None and _SESSION_RE.fullmatch(value) else None


def view_only_text(console_url: str | None) -> str:
    """What a client that did not come through the console sees in place of the control line."""
    where = f"at {console_url}" if console_url else "at the address milr serve printed"
    return ("View only: this 3D view was not opened through the console, so nothing in this panel "
            f"controls the robot, E-STOP included. Open the console {where} to control it.")


@contextlib.contextmanager
def _gone_quietly(client_id: int | None) -> Iterator[None]:
    """Skip the rest of an update to a client's widgets that viser removed: the client just left.

    viser removes a leaving client's widgets on its own loop, before our disconnect callback forgets the
    operator, so the updater or a callback can still hold them for a moment.
    """
    try:
        yield
    except RuntimeError as exc:
        if "removed" not in str(exc):
            raise
        log.debug("viser client %s left during an update: %s", client_id, exc)


@dataclass(frozen=True)
class Placement:
    """Where client-scoped widgets go in the shared panel: a server-scoped container and a sort order."""

    container: Any
    """A server-scoped folder or tab (used as a ``with`` context)."""
    order: float
    """viser's sort key; widgets of one placement take ``order``, ``order + 0.01``, ..."""


@dataclass(eq=False)
class Operator:
    """One viser client: its session and its own widgets (mutable, owned by :class:`Operators`)."""

    client: viser.ClientHandle
    authorised: bool
    """Whether the client came through the console's proxy (its handshake carried the secret)."""
    session: str | None
    """Console session of the browser, from the proxy; None when the client came on its own."""
    lease_text: viser.GuiHtmlHandle
    take: viser.GuiButtonHandle
    release: viser.GuiButtonHandle
    notes: dict[Area, viser.GuiHtmlHandle]
    took: str | None = None
    """Id of a lease this client acquired itself (released when the operator goes)."""
    shown: dict[str, str] = field(default_factory=dict)
    """Note texts on screen per area (for tests and tools)."""

    @property
    def client_id(self) -> int:
        return int(self.client.client_id)

    @property
    def name(self) -> str:
        """The holder name this client takes the lease under."""
        return f"viser client {self.client_id}"


class Operators:
    """The operators of the connected viser clients, their leases and their client-scoped widgets."""

    def __init__(
        self,
        server: viser.ViserServer,
        controller: Any,
        *,
        gate: ProxyGate,
        lease_at: Placement,
        notes_at: Mapping[Area, Placement],
        session_header: str = SESSION_HEADER,
        console_url: str | None = None,
        lane: Lane,
    ) -> None:
        self.server = server
        self.controller = controller
        self._lane = lane
        """Where Take and Release run: the panel's command lane (they call the console, in click order)."""
        self.gate = gate
        self._view_only = plain_html(view_only_text(console_url), style="color: #c92a2a;")
        self._lease_at = lease_at
        self._notes_at = dict(notes_at)
        self._session_header = session_header
        # Guards _operators and each Operator's lease fields: viser's event loop (connects, clicks),
        # its thread pool and the scene's updater thread (heartbeat, sync) all use them.
        self._operators_lock = threading.RLock()
        self._operators: dict[int, Operator] = {}
        server.on_client_connect(self._on_connect)
        server.on_client_disconnect(self._on_disconnect)

    # ----------------------------------------------------------------- clients

    async def _on_connect(self, client: viser.ClientHandle) -> None:
        # On viser's event loop, before any GUI message of this client is dispatched.
        self.connect(client)

    async def _on_disconnect(self, client: viser.ClientHandle) -> None:
        self.disconnect(int(client.client_id))

    def connect(self, client: viser.ClientHandle) -> Operator:
        """The operator of ``client``, creating it and its widgets on first sight."""
        cid = int(client.client_id)
        with self._operators_lock:
            op = self._operators.get(cid)
            if op is not None:
                return op
            authorised = self.gate.authorised(cid)
            session = handshake_session(self.server, cid, header=self._session_header) if authorised else None
            gui = client.gui
            at = self._lease_at
            with at.container:
                lease_text = gui.add_html(plain_html("Control: free") if authorised else self._view_only,
                                          order=at.order)
                take = gui.add_button("Take control", icon=viser.Icon.STEERING_WHEEL, order=at.order + 0.01,
                                      visible=authorised, disabled=not authorised)
                release = gui.add_button("Release control", visible=False, disabled=not authorised,
                                         order=at.order + 0.02)
            notes: dict[Area, viser.GuiHtmlHandle] = {}
            for area, place in self._notes_at.items():
                with place.container:
                    notes[area] = gui.add_html("", visible=False, order=place.order)
            op = Operator(client=client, authorised=authorised, session=session, lease_text=lease_text,
                          take=take, release=release, notes=notes)
            take.on_click(self._lane.callback(lambda _e: self.take(cid), what="Take control"))
            release.on_click(self._lane.callback(lambda _e: self.release(cid), what="Release control"))
            self._operators[cid] = op
            if not authorised:
                log.warning("viser client %d connected without the console's proxy: view only", cid)
            else:
                log.info("viser client %d connected (%s)", cid, "console session" if session is not None
                         else "no console session: its own operator")
            return op

    def get(self, client_id: int | None) -> Operator | None:
        if client_id is None:
            return None
        with self._operators_lock:
            return self._operators.get(client_id)

    def disconnect(self, client_id: int) -> None:
        """Forget a client; release the lease it took unless its operator is still connected elsewhere."""
        with self._operators_lock:
            op = self._operators.pop(client_id, None)
            if op is None or op.took is None:
                return
            heir = next((o for o in self._operators.values()
                         if op.session is not None and o.session == op.session), None)
            if heir is not None:
                heir.took = heir.took or op.took  # the same browser is still here: it keeps control
                return
            if op.session is not None and self._grant_locked(op) != op.took:
                return  # that lease is gone or was replaced: nothing of ours to release
            log.info("viser client %d disconnected while holding the lease; releasing it", client_id)
            self._release_locked(op.took)

    # ----------------------------------------------------------------- leases

    def _grant_locked(self, op: Operator) -> str | None:
        if op.session is not None:
            grant = self.controller.lease_for(op.session)
            return None if grant is None else grant.lease_id
        return op.took

    def authorised(self, client_id: int | None) -> bool:
        """Whether client ``client_id`` may command: it is connected and came through the proxy."""
        op = self.get(client_id)
        return op is not None and op.authorised and self.gate.authorised(client_id)

    def lease_id(self, client_id: int | None) -> str | None:
        """The lease id client ``client_id`` acts under (its operator's), or None."""
        with self._operators_lock:
            op = self._operators.get(client_id) if client_id is not None else None
            return None if op is None else self._grant_locked(op)

    def take(self, client_id: int) -> bool:
        """Take control for the client's operator; True when it holds the lease afterwards."""
        with self._operators_lock:
            op = self._operators.get(client_id)
            if op is None or not self.authorised(client_id):
                return False  # view only: the gate already dropped its clicks; this is the second wall
            if self._grant_locked(op) is not None:
                return True
            try:
                grant = self.controller.acquire_lease(op.name, owner=op.session)
            except Rejected as exc:
                self.refuse(client_id, "control", "Take control", exc)
                return False
            # With a session, a grant under another name is the page's, taken meanwhile: not ours to release.
            if grant.holder == op.name:
                op.took = grant.lease_id
            self.clear_note(client_id, "control")
            return True

    def release(self, client_id: int) -> None:
        """Give the operator's lease back (the page's too: one operator, one lease)."""
        with self._operators_lock:
            op = self._operators.get(client_id)
            lease_id = None if op is None or not self.authorised(client_id) else self._grant_locked(op)
            if lease_id is not None:
                self._release_locked(lease_id)

    def _release_locked(self, lease_id: str) -> None:
        for o in self._operators.values():
            if o.took == lease_id:
                o.took = None
        try:
            self.controller.release_lease(lease_id)
        except Rejected as exc:
            log.info("viser lease already gone: %s", exc.message)

    def keep_alive(self) -> None:
        """Heartbeat the lease of every connected operator; forget clients that went away.

        The deadman then hinges on the operator's sockets: when the last one closes, the heartbeats
        stop (and a lease the panel took is released), so a moving robot makes a controlled stop.
        """
        with self._operators_lock:
            # Read under the lock: an operator is made (under it) only after viser lists its client, so
            # one missing here really went away.
            connected = self.server.get_clients()
            for cid in [c for c in self._operators if c not in connected]:
                self.disconnect(cid)
            beats: dict[str, list[Operator]] = {}
            for op in self._operators.values():
                lease_id = self._grant_locked(op)
                if lease_id is not None:
                    beats.setdefault(lease_id, []).append(op)
            for lease_id, ops in beats.items():
                try:
                    self.controller.heartbeat(lease_id)
                except Rejected as exc:
                    log.info("viser lease lost: %s", exc.message)
                    for op in ops:
                        if op.took == lease_id:
                            op.took = None
                            self.refuse(op.client_id, "control", "Control lost", exc)

    def release_all(self) -> None:
        """Release every lease the panel took (at shutdown)."""
        with self._operators_lock:
            for lease_id in {o.took for o in self._operators.values() if o.took is not None}:
                self._release_locked(lease_id)

    # ----------------------------------------------------------------- feedback

    def refuse(self, client_id: int | None, area: Area, what: str, exc: Rejected) -> None:
        """Tell the client why ``what`` was refused: a line next to the widget and a notification."""
        op = self.get(client_id)
        if op is None:
            return
        text = f"{what} refused: {exc.message}"
        with self._operators_lock, _gone_quietly(client_id):
            op.shown[area] = text
            note = op.notes.get(area)
            if note is not None:
                note.content = plain_html(text, style="color: #c92a2a;")
                note.visible = True
            op.client.add_notification(f"{what} refused", exc.message, auto_close_seconds=6.0, color="red")

    def clear_note(self, client_id: int | None, area: Area) -> None:
        op = self.get(client_id)
        if op is None:
            return
        with self._operators_lock, _gone_quietly(client_id):
            if op.shown.pop(area, None) is not None:
                note = op.notes.get(area)
                if note is not None:
                    note.visible = False

    def note_text(self, client_id: int, area: Area) -> str | None:
        """The refusal shown to ``client_id`` under ``area``, if any."""
        op = self.get(client_id)
        return None if op is None else op.shown.get(area)

    # ----------------------------------------------------------------- following the State

    @staticmethod
    def lease_line(holder: str | None, *, mine: bool) -> str:
        """The control line a client sees (plain text): who holds the lease, and whether that is it."""
        if holder is None:
            return "Control: free. Take control to drive the robot from this panel."
        if mine:
            return f"Control: this console ({holder})"
        return f"Control: {holder}"

    def sync(self, state: State) -> None:
        """Every client's control line and Take/Release buttons (from the scene's updater thread)."""
        holder = None if state.lease is None else state.lease.holder
        with self._operators_lock:
            for op in self._operators.values():
                if not op.authorised:
                    continue  # keeps its view-only note; no Take or Release
                mine = holder is not None and self._grant_locked(op) is not None
                with _gone_quietly(op.client_id):
                    assign(op.lease_text, "content", plain_html(self.lease_line(holder, mine=mine)))
                    assign(op.take, "visible", not mine)
                    assign(op.take, "disabled", holder is not None)
                    assign(op.release, "visible", mine)
