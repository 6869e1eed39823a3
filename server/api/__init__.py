"""The FastAPI edge over the core: REST under ``/api``, the ``/ws`` stream, auth and the console page.

Handlers only turn requests into core commands (``server.core.commands``) and answers; every check of
a value is the core's (``Controller.submit``), so the API, the 3D panel and scripts refuse the same
input with the same message.
"""

from __future__ import annotations

import asyncio
import importlib.util
import os
from collections.abc import AsyncIterator, Sequence
from contextlib import asynccontextmanager
from pathlib import Path

from fastapi import APIRouter, FastAPI
from fastapi.staticfiles import StaticFiles
from fastapi_offline import FastAPIOffline

from server.api.auth import SessionMiddleware, TokenAuthMiddleware
from server.api.errors import install_error_handlers
from server.api.guard import EdgeGuard
from server.api.logs import install_redaction
from server.api.routes import api_router, ws_router
from server.api.telemetry import TelemetryHub
from server.core.controller import Controller

__all__ = ["create_app", "web_dir"]

_DESCRIPTION = """Morphing MILR console API. Units are in every field name: degrees (`_deg`), Hz
(`_hz`), millimetres (`_mm`), seconds (`_s`), milliseconds (`_ms`). Beta is the absolute
bending-plane angle in the head frame; the rolling bases are commanded relative
(beta_rel_i = beta_i - beta_(i-1)). Motion commands need the lease id in `X-Lease`;
stop and e-stop need none. See docs/api.md for the safety semantics."""


PAGE = "index.html"


def web_dir() -> Path:
    """The console page folder: ``$MILR_WEB_DIR``, else the installed ``web`` package (the checkout's
    ``web/`` in a clone or an editable install, the wheel's package data otherwise).

    Raises FileNotFoundError naming where it looked when there is no page there: a console without its
    page must not start and answer 404 at ``/``.
    """
    env = os.environ.get("MILR_WEB_DIR")
    if env:
        folder, where = Path(env), "$MILR_WEB_DIR"
    else:
        # find_spec, not import: nothing runs from web/, and no __pycache__ appears among the page's files.
        spec = importlib.util.find_spec("web")
        locations = list(spec.submodule_search_locations or ()) if spec is not None else []
        if not locations:
            raise FileNotFoundError("the console page is not installed: no 'web' package beside 'server' "
                                    "(reinstall morphing-milr, or set MILR_WEB_DIR to a folder with "
                                    f"{PAGE})")
        folder, where = Path(locations[0]), "the 'web' package"
    if not (folder / PAGE).is_file():
        raise FileNotFoundError(f"the console page is missing: no {PAGE} in {folder} ({where})")
    return folder


def create_app(
    controller: Controller,
    *,
    token: str | None,
    web_root: Path | None = None,
    routers: Sequence[APIRouter] = (),
    allowed_origins: Sequence[str] = (),
    scene_rate_hz: float | None = None,
) -> FastAPI:
    """The app over ``controller``. ``token`` None means no auth (loopback bind).

    ``allowed_origins`` are origins (``scheme://host[:port]``) besides the server's own that may send
    state-changing requests and open WebSockets (``server.api.guard``). ``scene_rate_hz``: the 3D
    scene's process gets its state stream at this rate (None: at ``ws_rate_hz`` like every client).

    ``routers`` (e.g. the viser proxy) are included after the API and before the console page,
    which is mounted at ``/`` last so that it only answers what no route matched.
    """
    hub = TelemetryHub(
        subscribe=controller.subscribe,
        loop_rate_hz=controller.config.rate_hz,
        ws_rate_hz=controller.config.ws_rate_hz,
    )
    # The 3D scene's process draws up to scene_rate_hz frames a second: its /ws stream (told apart by
    # the scene's secret, server.api.scene_link) comes from a hub of its own at that rate.
    scene_hub = None if scene_rate_hz is None else TelemetryHub(
        subscribe=controller.subscribe, loop_rate_hz=controller.config.rate_hz,
        ws_rate_hz=min(scene_rate_hz, controller.config.rate_hz),
    )
    hubs = [h for h in (hub, scene_hub) if h is not None]

    @asynccontextmanager
    async def lifespan(app: FastAPI) -> AsyncIterator[None]:
        install_redaction()  # at startup: after uvicorn has configured its loggers
        for h in hubs:
            h.attach(asyncio.get_running_loop())
        try:
            yield
        finally:
            for h in hubs:
                h.detach()

    # /docs and /redoc with Swagger UI and ReDoc served from the installed package: lab networks are
    # often offline, and a CDN would see every visit.
    app = FastAPIOffline(title="Morphing MILR console", version="0.1.0", description=_DESCRIPTION,
                         lifespan=lifespan, static_url="/docs-assets")
    app.state.controller = controller
    app.state.hub = hub
    app.state.scene_hub = scene_hub
    app.state.token = token
    install_error_handlers(app)
    app.include_router(api_router())
    app.include_router(ws_router())
    for router in routers:
        app.include_router(router)
    if web_root is not None:
        app.mount("/", StaticFiles(directory=web_root, html=True), name="web")
    # Starlette runs the last added middleware first: host, origin and body size are checked before
    # the token, and the token before a session is made.
    app.add_middleware(SessionMiddleware)
    if token is not None:
        app.add_middleware(TokenAuthMiddleware, token=token)
    app.add_middleware(EdgeGuard, allowed_origins=allowed_origins)
    return app
