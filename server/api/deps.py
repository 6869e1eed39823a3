"""FastAPI dependencies: the controller, the lease header, the console session and command sending.

Routes declare what they need (``Leased`` for a motion command, ``Unleased`` for stop and e-stop,
``Session`` for the lease routes) instead of reading headers and cookies themselves.

Every dependency is ``async def``: FastAPI runs a plain ``def`` dependency in its thread pool, and a hop
there and back per dependency cost an e-stop milliseconds on a busy 2-core machine. None of them blocks.
"""

from __future__ import annotations

import re
from typing import Annotated

from fastapi import Depends, Header
from fastapi.concurrency import run_in_threadpool
from starlette.requests import HTTPConnection

from server.api.auth import SESSION_COOKIE, SESSION_SCOPE_KEY
from server.api.scene_link import is_scene
from server.api.schemas import Accepted, Done
from server.api.telemetry import TelemetryHub
from server.core.commands import Command, Reply
from server.core.controller import Controller


async def get_controller(conn: HTTPConnection) -> Controller:
    controller: Controller = conn.app.state.controller
    return controller


async def get_hub(conn: HTTPConnection) -> TelemetryHub:
    """The telemetry hub a ``/ws`` client reads: the scene's own (at its frame rate) for the console's
    3D scene process, else the one every client shares (``ws_rate_hz``)."""
    scene_hub: TelemetryHub | None = getattr(conn.app.state, "scene_hub", None)
    if scene_hub is not None and is_scene(conn):
        return scene_hub
    hub: TelemetryHub = conn.app.state.hub
    return hub


SOURCE_HEADER = "X-Milr-Source"
"""The viser client a command of the scene process came from (honoured only with the scene's secret)."""

_LEASE_DOC = "Lease id from POST /api/lease (the holder's secret)."


async def lease_header(
    x_lease: Annotated[str | None, Header(alias="X-Lease", description=_LEASE_DOC)] = None,
) -> str | None:
    return x_lease


async def console_session(conn: HTTPConnection) -> str:
    """The browser's console session id (set by ``SessionMiddleware``, else read from its cookie)."""
    session = conn.scope.get(SESSION_SCOPE_KEY) or conn.cookies.get(SESSION_COOKIE)
    if not session:
        # create_app always installs SessionMiddleware; an app without it has no sessions to offer.
        raise RuntimeError("no console session: the app was built without SessionMiddleware")
    return str(session)


_SCENE_SOURCE_RE = re.compile(r"viser:\d{1,9}")


async def request_source(conn: HTTPConnection) -> str:
    """Where a command came from, for the state's ``last_command.source``: ``api:<peer>``, or the viser
    client a command of the console's own scene process came from (``viser:<client>``)."""
    named = conn.headers.get(SOURCE_HEADER)
    if named is not None and _SCENE_SOURCE_RE.fullmatch(named) and is_scene(conn):
        return named
    client = conn.client
    return f"api:{client.host}:{client.port}" if client else "api"


ControllerDep = Annotated[Controller, Depends(get_controller)]
HubDep = Annotated[TelemetryHub, Depends(get_hub)]
LeaseId = Annotated[str | None, Depends(lease_header)]
Session = Annotated[str, Depends(console_session)]
Source = Annotated[str, Depends(request_source)]


class Commands:
    """Sends commands to the controller on behalf of one request (its source and lease)."""

    def __init__(self, controller: Controller, *, source: str, lease_id: str | None) -> None:
        self.controller = controller
        self.source = source
        self.lease_id = lease_id

    def _accepted(self, command_id: int) -> Accepted:
        return Accepted(command_id=command_id, mode=self.controller.snapshot().mode)

    async def submit(self, command: Command) -> Accepted:
        """Queue ``command``. Off the event loop: validation includes the motor-speed feasibility check
        (milliseconds of numpy), which would stall every WebSocket meanwhile."""
        return self._accepted(await run_in_threadpool(
            self.controller.submit, command, source=self.source, lease_id=self.lease_id
        ))

    def submit_now(self, command: Command) -> Accepted:
        """Queue ``command`` from the event loop itself: for stop and e-stop, which are cheap to check
        and must never wait for a free pool thread."""
        return self._accepted(self.controller.submit(command, source=self.source, lease_id=self.lease_id))

    async def execute(self, command: Reply) -> Done:
        """Queue a command that reports back (reset, reboot, reconnect) and wait for the gait thread."""

        def submit_and_wait() -> Done:
            command_id = self.controller.submit(command, source=self.source, lease_id=self.lease_id)
            return Done(command_id=command_id, mode=self.controller.wait_done(command))

        return await run_in_threadpool(submit_and_wait)


async def leased_commands(controller: ControllerDep, source: Source, lease_id: LeaseId) -> Commands:
    return Commands(controller, source=source, lease_id=lease_id)


async def unleased_commands(controller: ControllerDep, source: Source) -> Commands:
    return Commands(controller, source=source, lease_id=None)


Leased = Annotated[Commands, Depends(leased_commands)]
"""Commands sent with the request's ``X-Lease`` (everything that can start or change motion)."""
Unleased = Annotated[Commands, Depends(unleased_commands)]
"""Commands anyone may send, without a lease (stop, e-stop)."""
