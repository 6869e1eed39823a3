"""The console as the 3D scene sees it from its own process: the REST API and the state stream.

The scene is a client of the backend like the page (``milr serve`` runs it in a child process, so that
viser, its port and its drawing never share the gait loop's interpreter). :class:`BackendClient` offers
the part of :class:`server.core.Controller` the scene uses (``snapshot``, ``subscribe``, ``submit``,
``wait_done``, the lease calls and ``geometry``), over HTTP and the ``/ws`` stream:

- **States** arrive on ``/ws`` as the JSON every client gets and are turned back into the core's SI
  :class:`State` (``server.core.state.from_user_dict``), so the drawing code is the same either way.
- **Commands** become the REST calls the page makes, in user units (``PUT /api/gait`` ...), so they meet
  the same validation; a refusal comes back as the core's :class:`Rejected`, with its message.
- **One operator, one lease**: a viser client that came with the page's console session acts with that
  session's cookie, so the backend sees the page's operator; one without a session takes a lease of
  its own.
- The commands' source (``viser:<client>``) is sent in :data:`SOURCE_HEADER`, which the backend takes
  only with the secret it gave this process (:data:`SCENE_SECRET_HEADER`); anyone else is ``api:<peer>``.

Nothing here blocks the backend: a request is the same work as the page's, and the stream is one more
``/ws`` client (latest wins).
"""

from __future__ import annotations

import json
import logging
import threading
import time
from collections.abc import Callable
from concurrent.futures import Future
from typing import Any
from urllib.parse import urlsplit

import httpx
from websockets.exceptions import ConnectionClosed, InvalidHandshake
from websockets.sync.client import connect as ws_connect

import kinematics as kin
from hardware.arenas import Arena
from server.core.bounds import BETA_BOUND, GAIT_OPTIONS, PARAM_BOUNDS, gait_to_user
from server.core.commands import (
    Command,
    EStop,
    Home,
    PatchGait,
    RebootMotor,
    Reconnect,
    Reply,
    Reset,
    Run,
    SetArena,
    SetGait,
    SetMorphology,
    Stop,
    command_kind,
)
from server.core.errors import Rejected, RejectKind
from server.core.safety import LeaseGrant
from server.core.state import State, from_user_dict

log = logging.getLogger(__name__)

SCENE_SECRET_HEADER = "X-Milr-Scene"
"""Header carrying the secret the backend gave the scene process (never logged)."""
SOURCE_HEADER = "X-Milr-Source"
"""Header naming a command's source (``viser:<client>``), honoured only beside the scene's secret."""
SESSION_COOKIE = "milr_session"
"""The console session cookie (``server.api.auth.SESSION_COOKIE``; the scene may not import the API)."""
LEASE_HEADER = "X-Lease"
TOKEN_HEADER = "X-Token"

KINDS: dict[int, RejectKind] = {422: "invalid", 409: "conflict", 404: "not_found", 504: "timeout"}
"""``Rejected.kind`` of each API status (the inverse of ``server.api.errors.STATUS``)."""

LEASE_CACHE_S = 0.25
"""How long a session's lease, once asked for, is taken as known (the panel asks at 10 to 15 Hz per
viewer; the backend checks every command's lease anyway, so a stale answer can only show late)."""
RECONNECT_S = 0.5
"""Pause before the state stream is opened again after it dropped, s."""
MAX_STATE_BYTES = 4 * 1024 * 1024
"""Largest state message read from ``/ws`` (a State is about 10 KB)."""


class BackendUnavailableError(RuntimeError):
    """The console's server did not answer (at start-up: not yet listening, or gone)."""


def geometry_from_user(data: dict[str, Any]) -> kin.RobotGeometry:
    """The robot geometry of ``GET /api/robot`` (millimetres and degrees) in SI."""
    g = data["geometry"]
    mm = 1e-3
    return kin.RobotGeometry(
        n_joints=int(g["n_joints"]),
        module_length_m=g["module_length_mm"] * mm,
        diameter_m=g["diameter_mm"] * mm,
        cable_offset_m=g["cable_offset_mm"] * mm,
        joint_offset_m=g["joint_offset_mm"] * mm,
        pulley_radius_m=g["pulley_radius_mm"] * mm,
        slack_m_per_rad=g["slack_mm_per_rad"] * mm,
        bend_limit_rad=float(g["bend_limit_deg"]) * kin.DEG,
        roll_gear_ratio=float(g["roll_gear_ratio"]),
    )


def _patch_body(command: PatchGait) -> dict[str, Any]:
    by_attr = {b.attr: b for b in PARAM_BOUNDS.values()}
    body: dict[str, Any] = {}
    for attr, value in command.changes:
        bound = by_attr.get(attr)
        if bound is not None:
            body[bound.field] = bound.from_si(value)
        elif attr in GAIT_OPTIONS:
            body[attr] = bool(value)
        else:  # not a gait field: sent as it is, for the backend to refuse by name
            body[attr] = value
    return body


def request_of(command: Command) -> tuple[str, str, dict[str, Any] | None]:
    """The REST call (method, path, JSON body) that sends ``command``, in the API's units."""

    def transition(t: str | None) -> dict[str, Any] | None:
        return None if t is None else {"transition": t}

    if isinstance(command, EStop):
        return "POST", "/api/estop", None
    if isinstance(command, Stop):
        return "POST", "/api/stop", None
    if isinstance(command, Run):
        return "POST", "/api/run", transition(command.transition)
    if isinstance(command, Home):
        return "POST", "/api/home", transition(command.transition)
    if isinstance(command, SetGait):
        body = gait_to_user(command.gait)
        if command.transition is not None:
            body["transition"] = command.transition
        return "PUT", "/api/gait", body
    if isinstance(command, PatchGait):
        return "PATCH", "/api/gait", _patch_body(command)
    if isinstance(command, SetMorphology):
        body = {"name": command.name} if command.name != "custom" or command.beta is None else {
            "beta_deg": BETA_BOUND.from_si(command.beta)}
        if command.transition is not None:
            body["transition"] = command.transition
        return "PUT", "/api/morphology", body
    if isinstance(command, Reset):
        return "POST", "/api/reset", None
    if isinstance(command, RebootMotor):
        return "POST", f"/api/motors/{int(command.motor_id)}/reboot", None
    if isinstance(command, Reconnect):
        return "POST", "/api/reconnect", None
    if isinstance(command, SetArena):
        arena: Arena = command.arena
        return "PUT", "/api/arena", {k: getattr(arena, k) for k in arena.__dataclass_fields__}
    raise TypeError(f"no API call sends a {command_kind(command)}")


def rejection(response: httpx.Response, *, what: str) -> Rejected:
    """The core's refusal carried by an API error answer (its message, field and holder)."""
    try:
        body = response.json()
    except ValueError:
        body = {}
    if not isinstance(body, dict):
        body = {}
    detail = str(body.get("detail") or response.reason_phrase or "refused")
    kind = KINDS.get(response.status_code)
    if kind is None:
        return Rejected("conflict", f"{what}: the console answered HTTP {response.status_code}: {detail}")
    field = None
    errors = body.get("errors")
    if kind == "invalid" and isinstance(errors, list) and errors and isinstance(errors[0], dict):
        field = errors[0].get("field")
        detail = str(errors[0].get("message") or detail)
    holder = body.get("holder")
    return Rejected(kind, detail, field=field if isinstance(field, str) else None,
                    holder=holder if isinstance(holder, str) else None)


class BackendClient:
    """The controller surface the scene uses, over the console's REST API and ``/ws``."""

    def __init__(self, url: str, *, token: str | None = None, scene_secret: str | None = None,
                 timeout_s: float = 10.0) -> None:
        parts = urlsplit(url)
        if parts.scheme not in ("http", "https") or not parts.netloc:
            raise ValueError(f"console url must be http://host:port, got {url!r}")
        self.url = f"{parts.scheme}://{parts.netloc}"
        self._ws_url = ("wss" if parts.scheme == "https" else "ws") + f"://{parts.netloc}/ws"
        self._headers: dict[str, str] = {}
        if token is not None:
            self._headers[TOKEN_HEADER] = token
        if scene_secret is not None:
            self._headers[SCENE_SECRET_HEADER] = scene_secret
        self._timeout_s = timeout_s
        self._local = threading.local()  # one HTTP connection per calling thread
        # Guards _latest and the subscriber list: the stream thread writes, viser's threads read.
        self._state_lock = threading.Lock()
        self._latest: State | None = None
        self._subscribers: list[Callable[[State], None]] = []
        # Guards _lease_cache: the panel's callbacks (viser's loop and pool) and the updater thread.
        self._lease_lock = threading.Lock()
        self._lease_cache: dict[str, tuple[float, LeaseGrant | None]] = {}
        self._stop = threading.Event()
        self._stream: threading.Thread | None = None
        self.stream_connected = threading.Event()
        """Set while the state stream is open."""
        self.states_received = 0
        self.geometry: kin.RobotGeometry = kin.RobotGeometry()
        """The robot's geometry (``GET /api/robot``), read by :meth:`connect`."""

    # ----------------------------------------------------------------- lifecycle

    def connect(self, *, timeout_s: float = 60.0) -> None:
        """Wait for the backend (it may still be starting), read the geometry and the first State, and
        open the state stream. Raises :class:`BackendUnavailableError` after ``timeout_s``."""
        deadline = time.monotonic() + timeout_s
        last: Exception | None = None
        while time.monotonic() < deadline and not self._stop.is_set():
            try:
                self.geometry = geometry_from_user(self._get("/api/robot"))
                self._set_latest(from_user_dict(State, self._get("/api/state")))
                break
            except (httpx.TransportError, BackendUnavailableError) as exc:
                last = exc
                time.sleep(0.1)
        else:
            raise BackendUnavailableError(f"the console at {self.url} did not answer within {timeout_s:g} s: "
                                          f"{last}")
        self._stream = threading.Thread(target=self._read_stream, name="scene-stream", daemon=True)
        self._stream.start()

    def close(self) -> None:
        self._stop.set()
        if self._stream is not None:
            self._stream.join(timeout=5.0)

    # ----------------------------------------------------------------- states

    def snapshot(self) -> State:
        """The latest State streamed (SI)."""
        state = self._latest
        if state is None:
            raise BackendUnavailableError("no state yet: connect() first")
        return state

    def subscribe(self, callback: Callable[[State], None]) -> Callable[[], None]:
        """Call ``callback(state)`` on the stream thread for every State received; returns the unsubscribe."""
        with self._state_lock:
            self._subscribers.append(callback)

        def unsubscribe() -> None:
            with self._state_lock:
                if callback in self._subscribers:
                    self._subscribers.remove(callback)

        return unsubscribe

    def _set_latest(self, state: State) -> None:
        with self._state_lock:
            self._latest = state
            self.states_received += 1
            subs = list(self._subscribers)
            held = state.lease
        if held is None:
            with self._lease_lock:
                self._lease_cache.clear()  # nobody holds it: no session does
        for cb in subs:
            try:
                cb(state)
            except Exception:
                log.exception("scene: a state subscriber failed")

    def _read_stream(self) -> None:
        while not self._stop.is_set():
            try:
                with ws_connect(self._ws_url, additional_headers=self._headers, max_size=MAX_STATE_BYTES,
                                open_timeout=self._timeout_s, close_timeout=1.0, compression=None) as ws:
                    self.stream_connected.set()
                    while not self._stop.is_set():
                        try:
                            text = ws.recv(timeout=0.5)
                        except TimeoutError:
                            continue
                        try:
                            self._set_latest(from_user_dict(State, json.loads(text)))
                        except (ValueError, TypeError) as exc:
                            log.error("scene: a state from the console could not be read: %s", exc)
            except (OSError, ConnectionClosed, InvalidHandshake, TimeoutError) as exc:
                if not self._stop.is_set():
                    log.warning("scene: the console's state stream dropped (%s); reopening", exc)
            finally:
                self.stream_connected.clear()
            self._stop.wait(RECONNECT_S)

    # ----------------------------------------------------------------- commands

    def submit(self, command: Command, *, source: str, lease_id: str | None = None) -> int:
        """Send ``command`` as the page would; returns its command id, or raises :class:`Rejected`.

        A command that reports back (reset, reboot, reconnect) waits for the gait thread's answer here
        and resolves its ``done`` future, so :meth:`wait_done` returns at once.
        """
        method, path, body = request_of(command)
        headers = {SOURCE_HEADER: source}
        if lease_id is not None:
            headers[LEASE_HEADER] = lease_id
        what = command_kind(command)
        done: Future[str] | None = command.done if isinstance(command, Reply) else None
        try:
            response = self._request(method, path, body=body, headers=headers)
        except BackendUnavailableError as exc:
            refused = Rejected("conflict", f"{what}: {exc}")
            if done is not None and done.set_running_or_notify_cancel():
                done.set_exception(refused)
            raise refused from None
        if response.status_code >= 400:
            refused = rejection(response, what=what)
            if done is not None and done.set_running_or_notify_cancel():
                done.set_exception(refused)
            raise refused
        answer = response.json()
        if done is not None and done.set_running_or_notify_cancel():
            done.set_result(str(answer.get("mode")))
        return int(answer.get("command_id", 0))

    def wait_done(self, command: Reply, *, timeout_s: float | None = None) -> str:
        """The mode a reply command left (its ``done`` future, resolved by :meth:`submit`)."""
        return command.done.result(timeout=timeout_s or self._timeout_s)

    # ----------------------------------------------------------------- the lease

    def acquire_lease(self, name: str, *, owner: str | None = None, takeover: bool = False) -> LeaseGrant:
        """Take the control lease under the console session ``owner`` (None: a session of its own)."""
        response = self._request("POST", "/api/lease", body={"name": name, "takeover": takeover},
                                 session=owner)
        if response.status_code >= 400:
            raise rejection(response, what="Take control")
        body = response.json()
        grant = LeaseGrant(str(body["lease"]), str(body["holder"]))
        if owner is not None:
            with self._lease_lock:
                self._lease_cache[owner] = (time.monotonic(), grant)
        return grant

    def lease_for(self, owner: str | None) -> LeaseGrant | None:
        """The lease of console session ``owner``, if it holds it (asked at most every LEASE_CACHE_S)."""
        if owner is None:
            return None
        state = self._latest
        if state is not None and state.lease is None:
            return None  # nobody holds it
        now = time.monotonic()
        with self._lease_lock:
            cached = self._lease_cache.get(owner)
        if cached is not None and now - cached[0] < LEASE_CACHE_S:
            return cached[1]
        try:
            response = self._request("GET", "/api/lease", session=owner)
        except BackendUnavailableError as exc:
            log.warning("scene: cannot ask the console for the lease: %s", exc)
            return None if cached is None else cached[1]
        grant = None
        if response.status_code < 400:
            body = response.json()
            if body.get("yours") and body.get("lease"):
                grant = LeaseGrant(str(body["lease"]), str(body["holder"]))
        with self._lease_lock:
            self._lease_cache[owner] = (now, grant)
        return grant

    def heartbeat(self, lease_id: str | None) -> None:
        response = self._request("POST", "/api/lease/heartbeat", headers=self._lease(lease_id))
        if response.status_code >= 400:
            raise rejection(response, what="heartbeat")

    def release_lease(self, lease_id: str | None) -> str:
        response = self._request("DELETE", "/api/lease", headers=self._lease(lease_id))
        with self._lease_lock:
            self._lease_cache.clear()
        if response.status_code >= 400:
            raise rejection(response, what="Release control")
        return str(response.json().get("released"))

    # ----------------------------------------------------------------- HTTP

    @staticmethod
    def _lease(lease_id: str | None) -> dict[str, str]:
        return {} if lease_id is None else {LEASE_HEADER: lease_id}

    def _client(self) -> httpx.Client:
        client: httpx.Client | None = getattr(self._local, "client", None)
        if client is None:
            client = self._local.client = httpx.Client(base_url=self.url, headers=self._headers,
                                                       timeout=self._timeout_s, trust_env=False)
        return client

    def _request(self, method: str, path: str, *, body: Any = None, headers: dict[str, str] | None = None,
                 session: str | None = None) -> httpx.Response:
        headers = dict(headers or {})
        if session is not None:
            headers["Cookie"] = f"{SESSION_COOKIE}={session}"
        content = None
        if body is not None:
            # A NaN or an infinity a viewer typed goes as it is (Python's JSON, which the API reads), so the
            # core refuses it by name as it would from any client, instead of this process failing to send.
            content = json.dumps(body).encode()
            headers["Content-Type"] = "application/json"
        try:
            client = self._client()
            # The jar would keep the backend's Set-Cookie between calls: each call names its own session.
            client.cookies.clear()
            return client.request(method, path, content=content, headers=headers)
        except httpx.TransportError as exc:
            raise BackendUnavailableError(f"the console at {self.url} is not reachable: {exc}") from exc

    def _get(self, path: str) -> Any:
        response = self._request("GET", path)
        if response.status_code >= 400:
            raise BackendUnavailableError(f"GET {path}: HTTP {response.status_code}: {response.text[:200]}")
        return response.json()
