"""The REST routes under ``/api`` (one module per concern) and the ``/ws`` stream."""

from __future__ import annotations

from typing import Any

from fastapi import APIRouter

from server.api import scene_link
from server.api.routes import arena, gait, lease, motion, motors, state, trials, ws
from server.api.schemas import Invalid, Rejected

ERROR_RESPONSES: dict[int | str, dict[str, Any]] = {
    409: {"model": Rejected, "description": "Conflict with the mode or the lease; nothing changed."},
    422: {"model": Invalid, "description": "Invalid input; nothing changed."},
}
"""The error bodies the app's handlers really send (``server.api.errors``), documented on every route."""


def api_router() -> APIRouter:
    """Every REST route, under ``/api``."""
    api = APIRouter(prefix="/api", responses=ERROR_RESPONSES)
    for module in (state, gait, motion, motors, lease, trials, arena, scene_link):
        api.include_router(module.router)
    return api


def ws_router() -> APIRouter:
    return ws.router
