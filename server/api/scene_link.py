"""The backend's side of the 3D scene process: where its viser listens, whether it runs, who it is.

``milr serve`` runs the viser scene in a child process (``server.scene.process``), a client of this API
like the page, so that viser's port, its drawing and its per-viewer serialisation never share the
gait loop's interpreter. The API needs three things from whatever runs that process (the supervisor,
``server.scene_supervisor``), and this protocol is all it knows of it:

- ``endpoint()``: viser's loopback port and the per-start secret the ``/viser`` proxy presents to it,
  or None while no scene process is ready;
- ``status()``: what the page shows (``GET /api/scene``): running, starting, restarting or off, and why;
- ``secret``: what the scene process sends in ``X-Milr-Scene``, so that its commands are recorded with
  their viser source (``viser:<client>``) and not as ``api:<peer>``.
"""

from __future__ import annotations

import hmac
from typing import Literal, Protocol

from fastapi import APIRouter
from pydantic import BaseModel, Field
from starlette.requests import HTTPConnection

SCENE_SECRET_HEADER = "X-Milr-Scene"
"""Header the scene process sends its secret in (``server.scene.backend.SCENE_SECRET_HEADER``)."""

SceneState = Literal["off", "starting", "running", "not_responding", "restarting", "failed"]


class SceneStatus(BaseModel):
    """``GET /api/scene``: the 3D scene process, as the page shows it."""

    state: SceneState = Field(description="off (headless), starting, running, not_responding (frozen or "
                              "starved; killed and started again if it stays so), restarting (it stopped "
                              "and is started again), failed (it will not be started again).")
    detail: str = Field(description="What happened, in plain words (empty while it runs).")
    pid: int | None = Field(default=None, description="Process id of the scene process, if one runs.")
    restarts: int = Field(default=0, description="How many times it was started again since the console "
                          "started.")


class SceneLink(Protocol):
    """What runs the scene process, as the API sees it."""

    secret: str

    def endpoint(self) -> tuple[int, str] | None:
        """(viser's loopback port, the proxy's secret), or None while no scene process is ready."""
        ...

    def status(self) -> SceneStatus:
        ...


def is_scene(conn: HTTPConnection) -> bool:
    """Whether a request came from the console's own scene process (it carries the secret)."""
    link: SceneLink | None = getattr(conn.app.state, "scene_link", None)
    given = conn.headers.get(SCENE_SECRET_HEADER)
    if link is None or not given:
        return False
    return hmac.compare_digest(given.encode(), link.secret.encode())


router = APIRouter()


@router.get("/scene", response_model=SceneStatus, summary="The 3D scene process: running, restarting or off")
async def scene_status(conn: HTTPConnection) -> SceneStatus:
    link: SceneLink | None = getattr(conn.app.state, "scene_link", None)
    if link is None:
        return SceneStatus(state="off", detail="no 3D scene (headless)")
    return link.status()
