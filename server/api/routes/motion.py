"""Motion and safety: run, stop, e-stop, home, reset, reconnect.

Stop and e-stop need no lease and are submitted from the event loop directly, so a busy thread
pool never delays them. Reset and reconnect wait for the gait thread's answer.
"""

from __future__ import annotations

from typing import Any

from fastapi import APIRouter

from server.api.deps import Leased, Unleased
from server.api.schemas import Accepted, Done, MotionRequest, Rejected
from server.core.commands import EStop, Home, Reconnect, Reset, Run, Stop

router = APIRouter()

REPLY_RESPONSES: dict[int | str, dict[str, Any]] = {
    504: {"model": Rejected, "description": "The gait thread did not start it in time; withdrawn."},
}


@router.post("/run", status_code=202, response_model=Accepted, summary="Start or resume the gait")
async def run(commands: Leased, body: MotionRequest | None = None) -> Accepted:
    return await commands.submit(Run(transition=body.transition if body else None))


@router.post("/stop", status_code=202, response_model=Accepted, summary="Controlled stop (no lease needed)")
async def stop(commands: Unleased) -> Accepted:
    return commands.submit_now(Stop())


@router.post("/estop", status_code=202, response_model=Accepted,
             summary="E-stop: cable torque off at once, latched (no lease needed)")
async def estop(commands: Unleased) -> Accepted:
    return commands.submit_now(EStop())


@router.post("/home", status_code=202, response_model=Accepted, summary="Straight joints, aligned planes")
async def home(commands: Leased, body: MotionRequest | None = None) -> Accepted:
    return await commands.submit(Home(transition=body.transition if body else None))


@router.post("/reset", response_model=Done, responses=REPLY_RESPONSES,
             summary="Leave estop/fault: torque on, hold the measured pose")
async def reset(commands: Leased) -> Done:
    return await commands.execute(Reset())


@router.post("/reconnect", response_model=Done, responses=REPLY_RESPONSES,
             summary="Close and reopen the port")
async def reconnect(commands: Leased) -> Done:
    return await commands.execute(Reconnect())
