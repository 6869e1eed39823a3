"""The gait and the bending planes: ``PUT``/``PATCH /api/gait`` and ``PUT /api/morphology``."""

from __future__ import annotations

from fastapi import APIRouter

from server.api.deps import Leased
from server.api.schemas import Accepted, GaitPatch, GaitRequest, MorphologyRequest

router = APIRouter()


@router.put("/gait", status_code=202, response_model=Accepted, summary="Set the whole gait")
async def put_gait(body: GaitRequest, commands: Leased) -> Accepted:
    return await commands.submit(body.to_command())


@router.patch("/gait", status_code=202, response_model=Accepted, summary="Change gait parameters live")
async def patch_gait(body: GaitPatch, commands: Leased) -> Accepted:
    return await commands.submit(body.to_command())


@router.put("/morphology", status_code=202, response_model=Accepted, summary="Move the bending planes")
async def put_morphology(body: MorphologyRequest, commands: Leased) -> Accepted:
    return await commands.submit(body.to_command())
