"""The physics twin's arena: read it, and rebuild the world with another one (idle, with the lease)."""

from __future__ import annotations

from typing import Any

from fastapi import APIRouter

from server.api.deps import ControllerDep, Leased
from server.api.routes.motion import REPLY_RESPONSES
from server.api.schemas import ArenaRequest, Done
from server.core import Rejected, user_dict

router = APIRouter()


@router.get("/arena", summary="The physics twin's arena (ground, posts); 409 on the other backends")
async def arena(controller: ControllerDep) -> dict[str, Any]:
    current = controller.snapshot().arena
    if current is None:
        raise Rejected("conflict", f"arena: only the physics twin has one (milr serve --backend sim); "
                                   f"this console drives the {controller.backend} backend")
    return {**user_dict(current), "posts_xy_m": [list(p) for p in current.posts_xy()],
            "lattice_end_m": current.lattice_end_m}


@router.put("/arena", response_model=Done, responses=REPLY_RESPONSES,
            summary="Rebuild the twin's world with this arena (idle only; the body starts again)")
async def set_arena(commands: Leased, body: ArenaRequest) -> Done:
    return await commands.execute(body.to_command())
