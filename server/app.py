"""The FastAPI application: /api and /ws routes, error shapes, token auth, the web/ folder at /."""

from __future__ import annotations

import asyncio
import os
from collections.abc import AsyncIterator
from contextlib import asynccontextmanager
from pathlib import Path
from typing import Any

from fastapi import FastAPI, Request
from fastapi.exceptions import RequestValidationError
from fastapi.responses import JSONResponse
from fastapi.staticfiles import StaticFiles

from server.api import build_router
from server.auth import TokenAuthMiddleware
from server.controller import Controller
from server.errors import CommandRejected
from server.limits import BETA_BOUND, PARAM_BOUNDS
from server.telemetry import TelemetryHub


def web_dir() -> Path:
    """The console page folder: $MILR_WEB_DIR, else the repo's web/, else ./web (installed wheels)."""
    env = os.environ.get("MILR_WEB_DIR")
    if env:
        return Path(env)
    repo = Path(__file__).resolve().parent.parent / "web"
    return repo if repo.is_dir() else Path.cwd() / "web"

_DESCRIPTION = """Morphing MILR console API. Units are in every field name: degrees (`_deg`), Hz
(`_hz`), millimetres (`_mm`), seconds (`_s`), milliseconds (`_ms`). Beta is the absolute
bending-plane angle in the head frame; the rolling bases are commanded relative
(beta_rel_i = beta_i - beta_(i-1)). Motion commands need the lease id in `X-Lease`;
stop and e-stop need none. See docs/api.md for the safety semantics."""


def _field_name(loc: tuple[Any, ...]) -> str:
    parts = [str(p) for p in loc if p not in ("body", "query", "path", "header")]
    if not parts:
        return "body"
    name = parts[0]
    for p in parts[1:]:
        name += f"[{p}]" if p.isdigit() else f".{p}"
    return name


def validation_message(err: dict[str, Any]) -> str:
    """One pydantic error as "field must be <= bound (why), got value"."""
    loc = tuple(err.get("loc", ()))
    field = _field_name(loc)
    base = next((str(p) for p in loc if p not in ("body",)), field)
    bound = PARAM_BOUNDS.get(base) or (BETA_BOUND if base == "beta_deg" else None)
    ctx = err.get("ctx") or {}
    typ = err.get("type", "")
    value = err.get("input")
    if typ in ("less_than_equal", "less_than") and bound is not None:
        return f"{field} must be <= {ctx.get('le', ctx.get('lt'))} ({bound.why_hi}), got {value}"
    if typ in ("greater_than_equal", "greater_than") and bound is not None:
        return f"{field} must be >= {ctx.get('ge', ctx.get('gt'))} ({bound.why_lo}), got {value}"
    if typ == "finite_number":
        return f"{field} must be a finite number, got {value}"
    if typ == "missing":
        return f"{field} is required"
    if typ == "extra_forbidden":
        return f"{field} is not a known field"
    msg = str(err.get("msg", "invalid"))
    if msg.startswith("Value error, "):
        return msg[len("Value error, "):]
    if field == "body" and typ == "model_attributes_type":
        return f"body must be a JSON object, got {value!r}"
    return f"{field}: {msg}, got {value!r}"


def create_app(controller: Controller, *, token: str | None, web_root: Path | None = None) -> FastAPI:
    """The app over ``controller``. ``token`` None means no auth (loopback bind)."""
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

    @app.exception_handler(CommandRejected)
    async def rejected(_: Request, exc: CommandRejected) -> JSONResponse:
        body: dict[str, Any] = {"detail": exc.message}
        if exc.holder is not None:
            body["holder"] = exc.holder
        return JSONResponse(status_code=exc.status_code, content=body)

    @app.exception_handler(RequestValidationError)
    async def invalid(_: Request, exc: RequestValidationError) -> JSONResponse:
        errors = [
            {"field": _field_name(tuple(e.get("loc", ()))), "message": validation_message(e)}
            for e in exc.errors()
        ]
        return JSONResponse(
            status_code=422, content={"detail": "; ".join(e["message"] for e in errors), "errors": errors}
        )

    app.include_router(build_router(controller, hub))
    # Last: the console page. SCN's viser proxy routes are installed later under /viser;
    # a mount at "/" only answers what no route above matched.
    web = web_root or web_dir()
    if web.is_dir():
        app.mount("/", StaticFiles(directory=web, html=True), name="web")
    if token is not None:
        app.add_middleware(TokenAuthMiddleware, token=token)
    return app
