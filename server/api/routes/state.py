"""Read-only routes: health, the state snapshot, the bounds table and the named morphologies."""

from __future__ import annotations

import math
from typing import Any

from fastapi import APIRouter
from fastapi.responses import Response

import kinematics as kin
from server.api.deps import ControllerDep
from server.api.schemas import Health, Morphologies, StateModel
from server.api.telemetry import encode_state
from server.core.bounds import limits_dict

router = APIRouter()


@router.get("/health", response_model=Health, summary="Liveness and backend")
async def health(controller: ControllerDep) -> Health:
    return Health(status="ok", backend=controller.backend)


@router.get("/state", summary="Latest state snapshot (same JSON as the WebSocket)",
            responses={200: {"model": StateModel, "description": "The state snapshot, user units"}})
async def state(controller: ControllerDep) -> Response:
    # Encoded once by the same function as the WebSocket's messages, not re-validated on the way out.
    return Response(content=encode_state(controller.snapshot()), media_type="application/json")


@router.get("/limits", summary="Parameter bounds in API units (for sliders)")
async def limits(controller: ControllerDep) -> dict[str, Any]:
    return limits_dict(controller.n_joints)


@router.get("/morphologies", response_model=Morphologies,
            summary="Named morphologies, beta in degrees (absolute, head frame)")
async def morphologies(controller: ControllerDep) -> Morphologies:
    n = controller.n_joints
    return {k: [math.degrees(b) for b in kin.morphology_beta(k, n)] for k in kin.MORPHOLOGIES}
