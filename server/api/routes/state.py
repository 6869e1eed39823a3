"""Read-only routes: health, the state snapshot, the bounds table and the named morphologies."""

from __future__ import annotations

import math
from typing import Any

from fastapi import APIRouter
from fastapi.responses import Response

import kinematics as kin
from server.api.deps import ControllerDep
from server.api.schemas import Health, Morphologies, RobotInfo, StateModel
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


@router.get("/robot", response_model=RobotInfo,
            summary="The robot's geometry (millimetres, degrees) and its motor ID plan")
async def robot(controller: ControllerDep) -> dict[str, Any]:
    g = controller.geometry
    ids = controller.motor_ids
    return {
        "geometry": {
            "n_joints": g.n_joints, "module_length_mm": g.module_length_m * 1e3,
            "diameter_mm": g.diameter_m * 1e3,
            "cable_offset_mm": g.cable_offset_m * 1e3, "joint_offset_mm": g.joint_offset_m * 1e3,
            "pulley_radius_mm": g.pulley_radius_m * 1e3, "slack_mm_per_rad": g.slack_m_per_rad * 1e3,
            "bend_limit_deg": math.degrees(g.bend_limit_rad), "roll_gear_ratio": g.roll_gear_ratio,
        },
        "backend": controller.backend,
        "motor_ids": None if ids is None else {"cable_left": list(ids.cable_left),
                                               "cable_right": list(ids.cable_right), "roll": list(ids.roll)},
    }


@router.get("/limits", summary="Parameter bounds in API units (for sliders)")
async def limits(controller: ControllerDep) -> dict[str, Any]:
    return limits_dict(controller.n_joints)


@router.get("/morphologies", response_model=Morphologies,
            summary="Named morphologies, beta in degrees (absolute, head frame)")
async def morphologies(controller: ControllerDep) -> Morphologies:
    n = controller.n_joints
    return {k: [math.degrees(b) for b in kin.morphology_beta(k, n)] for k in kin.MORPHOLOGIES}
