"""Per-motor commands: ``POST /api/motors/{motor_id}/reboot``."""

from __future__ import annotations

from typing import Annotated

from fastapi import APIRouter, Path

from server.api.deps import Leased
from server.api.routes.motion import REPLY_RESPONSES
from server.api.schemas import Done, Rejected
from server.core.commands import RebootMotor

router = APIRouter()


@router.post("/motors/{motor_id}/reboot", response_model=Done,
             responses={**REPLY_RESPONSES, 404: {"model": Rejected, "description": "No such motor."}},
             summary="Reboot one motor")
async def reboot(
    motor_id: Annotated[int, Path(description="Dynamixel ID of the motor (1..15 by default).")],
    commands: Leased,
) -> Done:
    return await commands.execute(RebootMotor(motor_id=motor_id))
