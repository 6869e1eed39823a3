"""The FastAPI edge over the core: REST under ``/api``, the ``/ws`` stream, auth and the console page.

Handlers only turn requests into core commands (``server.core.commands``) and answers; every check of
a value is the core's (``Controller.submit``), so the API, the 3D panel and scripts refuse the same
input with the same message.
"""

from __future__ import annotations

import asyncio
import os
from collections.abc import AsyncIterator, Sequence
from contextlib import asynccontextmanager
from pathlib import Path

from fastapi import APIRouter, FastAPI
from fastapi.staticfiles import StaticFiles

from server.api.auth import SessionMiddleware, TokenAuthMiddleware
from server.api.errors import install_error_handlers
from server.api.routes import api_router, ws_router
from server.api.telemetry import TelemetryHub
from server.core.controller import Controller

__all__ = ["create_app", "web_dir"]

_DESCRIPTION = """Morphing MILR console API. Units are in every field name: degrees (`_deg`), Hz
(`_hz`), millimetres (`_mm`), seconds (`_s`), milliseconds (`_ms`). Beta is the absolute
bending-plane angle in the head frame; the rolling bases are commanded relative
(beta_rel_i = beta_i - beta_(i-1)). Motion commands need the lease id in `X-Lease`;
stop and e-stop need none. See docs/api.md for the safety semantics."""


def web_dir() -> Path:
    """The console page folder: $MILR_WEB_DIR, else the repo's web/, else ./web (installed wheels)."""
    env = os.environ.get("MILR_WEB_DIR")
    if env:
        return Path(env)
    repo = Path(__file__).resolve().parents[2] / "web"
    return repo if repo.is_dir() else Path.cwd() / "web"


def create_app(
    controller: Controller,
    *,
    token: str | None,
    web_root: Path | None = None,
    routers: Sequence[APIRouter] = (),
) -> FastAPI:
    """The app over ``controller``. ``token`` None means no auth (loopback bind).

    ``routers`` (e.g. the viser proxy) are included after the API and before the console page,
    which is mounted at ``/`` last so that it only answers what no route matched.
    """
    hub = TelemetryHub(
        subscribe=controller.subscribe,
        loop_rate_hz=controller.config.rate_hz,
        ws_rate_hz=controller.config.ws_rate_hz,
    )

    @asynccontextmanager
    async def lifespan(app: FastAPI) -> AsyncIterator[None]:
        hub.attach(asyncio.get_running_loop())
        try:
            yield
        finally:
            hub.detach()

    app = FastAPI(title="Morphing MILR console", version="0.1.0", description=_DESCRIPTION, lifespan=lifespan)
    app.state.controller = controller
    app.state.hub = hub
    app.state.token = token
    install_error_handlers(app)
    app.include_router(api_router())
    app.include_router(ws_router())
    for router in routers:
        app.include_router(router)
    web = web_root or web_dir()
    if web.is_dir():
        app.mount("/", StaticFiles(directory=web, html=True), name="web")
    # Starlette runs the last added middleware first: the token is checked before a session is made.
    app.add_middleware(SessionMiddleware)
    if token is not None:
        app.add_middleware(TokenAuthMiddleware, token=token)
    return app
