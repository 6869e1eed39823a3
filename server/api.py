"""REST routes (``/api``) and the WebSocket (``/ws``). Handlers only validate and submit.

Every command that can start or change motion carries the lease holder's id in ``X-Lease``;
``/api/stop`` and ``/api/estop`` need none. Commands are applied at the next tick boundary:
they answer 202 with the command's sequence number (see ``last_command`` in the state),
except reset, reboot and reconnect, which wait for the gait thread's result.
"""

from __future__ import annotations

import asyncio
import json
import logging
import math
from typing import Annotated, Any

from fastapi import APIRouter, Header, Path, Request, WebSocket, WebSocketDisconnect
from fastapi.concurrency import run_in_threadpool
from fastapi.responses import Response
from pydantic import BaseModel, Field

import kinematics as kin
from server.commands import (
    EStop,
    GaitPatch,
    GaitRequest,
    Home,
    LeaseRequest,
    MorphologyRequest,
    RebootMotor,
    Reconnect,
    Reset,
    Run,
    SetMorphology,
    Stop,
)
from server.controller import Controller
from server.errors import CommandRejected
from server.limits import limits_dict
from server.state import State
from server.telemetry import TelemetryHub, encode_state

log = logging.getLogger(__name__)

LeaseHeader = Annotated[
    str | None, Header(alias="X-Lease", description="Lease id from POST /api/lease (the holder's secret).")
]


class Accepted(BaseModel):
    """A command queued for the next tick."""

    command_id: int = Field(
        description="Sequence number; the state's last_command.id reaches it when applied."
    )
    mode: str = Field(description="Mode when the command was accepted.")


class Done(BaseModel):
    """A command the gait thread has executed."""

    command_id: int = Field(description="Sequence number of the command (as in the state's last_command.id).")
    mode: str = Field(description="Mode after the command ran.")


class LeaseGranted(BaseModel):
    lease: str = Field(description="Secret lease id: send it as X-Lease with every motion command.")
    holder: str = Field(description="Operator name, shown to everyone.")
    deadman_s: float = Field(
        description="Send POST /api/lease/heartbeat at least this often, s (0: no deadman)."
    )


class Health(BaseModel):
    status: str = Field(description="Always ok while the server answers.", examples=["ok"])
    backend: str = Field(description="Robot backend: emulator or dynamixel.", examples=["emulator"])


class Rejected(BaseModel):
    """A command refused (409: conflict with the mode or the lease; 404, 504); nothing changed."""

    detail: str = Field(description="Why, naming the mode, the lease holder or the motor.")
    holder: str | None = Field(default=None, description="Current lease holder, on lease conflicts.")


class FieldProblem(BaseModel):
    """One invalid field of a 422."""

    field: str = Field(description="The offending field, e.g. A_deg or beta_deg[4].")
    message: str = Field(description="The field, the bound (with its reason) and the value sent.")


class Invalid(BaseModel):
    """A request refused as invalid (422); nothing changed."""

    detail: str = Field(description="Every problem joined with '; ': field, bound and value.")
    errors: list[FieldProblem] = Field(
        default_factory=list, description="One entry per invalid field (absent for state-dependent checks)."
    )


def _source(request: Request) -> str:
    client = request.client
    return f"api:{client.host}:{client.port}" if client else "api"


def build_router(controller: Controller, hub: TelemetryHub) -> APIRouter:
    # The error bodies our handlers really send (server/app.py), in place of FastAPI's default 422.
    api = APIRouter(prefix="/api", responses={409: {"model": Rejected}, 422: {"model": Invalid}})
    ws_router = APIRouter()

    def accepted(seq: int) -> Accepted:
        return Accepted(command_id=seq, mode=controller.snapshot().mode)

    async def submit(command: Any, request: Request, lease_id: str | None) -> int:
        # Off the event loop: submit takes the submit lock and runs the motor-speed feasibility
        # check (milliseconds of numpy), which would stall every WebSocket meanwhile. Stop and
        # e-stop are lock-free and are submitted directly, so a busy thread pool never delays them.
        return await run_in_threadpool(controller.submit, command, source=_source(request), lease_id=lease_id)

    async def submit_and_wait(command: Any, request: Request, lease_id: str | None) -> Done:
        """Submit a command that reports back (reset, reboot, reconnect) and wait for its answer."""
        seq = await submit(command, request, lease_id)
        done = command.done
        result = asyncio.wrap_future(done)
        timeout_s = controller.config.command_timeout_s
        try:
            mode = await asyncio.wait_for(asyncio.shield(result), timeout_s)
        except TimeoutError as exc:
            # Still queued: withdraw it, so it cannot run after we answered that it did not. If the
            # gait thread has already started it, its answer is moments away: wait for that.
            if done.cancel():
                raise CommandRejected(
                    504, f"the gait thread did not start the command within {timeout_s:g} s; withdrawn"
                ) from exc
            mode = await result
        return Done(command_id=seq, mode=mode)

    @api.get("/health", response_model=Health, summary="Liveness and backend")
    async def health() -> Health:
        return Health(status="ok", backend=controller.backend)

    @api.get("/state", summary="Latest state snapshot (same JSON as the WebSocket)",
             responses={200: {"model": State, "description": "The State snapshot"}})
    async def state() -> Response:
        return Response(content=encode_state(controller.snapshot()), media_type="application/json")

    @api.get("/limits", summary="Parameter bounds in API units (for sliders)")
    async def limits() -> dict[str, Any]:
        return limits_dict()

    @api.get("/morphologies", summary="Named morphologies, beta in degrees (absolute, head frame)")
    async def morphologies() -> dict[str, list[float]]:
        n = controller.n_joints
        return {k: [math.degrees(b) for b in kin.morphology_beta(k, n)] for k in kin.MORPHOLOGIES}

    @api.put("/gait", status_code=202, response_model=Accepted, summary="Set the whole gait")
    async def put_gait(body: GaitRequest, request: Request, x_lease: LeaseHeader = None) -> Accepted:
        return accepted(await submit(body.to_command(), request, x_lease))

    @api.patch("/gait", status_code=202, response_model=Accepted, summary="Change gait parameters live")
    async def patch_gait(body: GaitPatch, request: Request, x_lease: LeaseHeader = None) -> Accepted:
        return accepted(await submit(body.to_command(), request, x_lease))

    @api.put("/morphology", status_code=202, response_model=Accepted, summary="Move the bending planes")
    async def put_morphology(
        body: MorphologyRequest, request: Request, x_lease: LeaseHeader = None
    ) -> Accepted:
        if body.name is not None:
            if body.name not in kin.MORPHOLOGIES:
                raise CommandRejected(
                    422, f"name must be one of {', '.join(kin.MORPHOLOGIES)}, got {body.name!r}"
                )
            beta = tuple(float(b) for b in kin.morphology_beta(body.name, controller.n_joints))
            cmd = SetMorphology(name=body.name, beta=beta)
        else:
            assert body.beta_deg is not None
            cmd = SetMorphology(name="custom", beta=tuple(math.radians(b) for b in body.beta_deg))
        return accepted(await submit(cmd, request, x_lease))

    @api.post("/run", status_code=202, response_model=Accepted, summary="Start or resume the gait")
    async def run(request: Request, x_lease: LeaseHeader = None) -> Accepted:
        return accepted(await submit(Run(), request, x_lease))

    @api.post("/stop", status_code=202, response_model=Accepted, summary="Controlled stop (no lease needed)")
    async def stop(request: Request) -> Accepted:
        return accepted(controller.submit(Stop(), source=_source(request)))

    @api.post("/estop", status_code=202, response_model=Accepted,
              summary="E-stop: cable torque off at once, latched (no lease needed)")
    async def estop(request: Request) -> Accepted:
        return accepted(controller.submit(EStop(), source=_source(request)))

    @api.post("/home", status_code=202, response_model=Accepted, summary="Straight joints, aligned planes")
    async def home(request: Request, x_lease: LeaseHeader = None) -> Accepted:
        return accepted(await submit(Home(), request, x_lease))

    @api.post("/reset", response_model=Done, summary="Leave estop/fault: torque on, hold the measured pose")
    async def reset(request: Request, x_lease: LeaseHeader = None) -> Done:
        return await submit_and_wait(Reset(), request, x_lease)

    @api.post("/motors/{motor_id}/reboot", response_model=Done, summary="Reboot one motor")
    async def reboot(
        motor_id: Annotated[int, Path(description="Dynamixel ID of the motor (1..15 by default).")],
        request: Request, x_lease: LeaseHeader = None,
    ) -> Done:
        return await submit_and_wait(RebootMotor(motor_id=motor_id), request, x_lease)

    @api.post("/reconnect", response_model=Done, summary="Close and reopen the port")
    async def reconnect(request: Request, x_lease: LeaseHeader = None) -> Done:
        return await submit_and_wait(Reconnect(), request, x_lease)

    @api.post("/lease", response_model=LeaseGranted, summary="Take the control lease (409 naming the holder)")
    async def take_lease(body: LeaseRequest) -> LeaseGranted:
        grant = controller.acquire_lease(body.name)
        return LeaseGranted(lease=grant.lease_id, holder=grant.holder, deadman_s=controller.config.deadman_s)

    @api.post("/lease/heartbeat", summary="Keep the lease alive (deadman)")
    async def lease_heartbeat(x_lease: LeaseHeader = None) -> dict[str, str | None]:
        controller.heartbeat(x_lease)
        return {"holder": controller.lease_holder()}

    @api.delete("/lease", summary="Give the lease back")
    async def drop_lease(x_lease: LeaseHeader = None) -> dict[str, str]:
        return {"released": controller.release_lease(x_lease)}

    @ws_router.websocket("/ws")
    async def ws(websocket: WebSocket) -> None:
        """Streams the state JSON; accepts ``{"type": "heartbeat", "lease": "<id>"}``."""
        await websocket.accept()
        q = hub.add_client()
        lease_q = websocket.query_params.get("lease")

        async def sender() -> None:
            await websocket.send_text(encode_state(controller.snapshot()))
            while True:
                await websocket.send_text(await q.get())

        task = asyncio.create_task(sender())
        try:
            while True:
                text = await websocket.receive_text()
                try:
                    msg = json.loads(text)
                except json.JSONDecodeError:
                    await websocket.send_text(json.dumps({"type": "error", "detail": "not JSON"}))
                    continue
                if isinstance(msg, dict) and msg.get("type") == "heartbeat":
                    try:
                        controller.heartbeat(msg.get("lease") or lease_q)
                    except CommandRejected as exc:
                        await websocket.send_text(json.dumps({"type": "error", "detail": exc.message}))
                else:
                    await websocket.send_text(
                        json.dumps({"type": "error", "detail": "unknown message; expected type=heartbeat"})
                    )
        except WebSocketDisconnect:
            pass
        finally:
            hub.remove_client(q)
            task.cancel()
            try:
                await task
            except asyncio.CancelledError:
                pass
            except Exception as exc:  # the client went away mid-send; nothing to do but note it
                log.debug("websocket sender ended: %r", exc)

    return _combine(api, ws_router)


def _combine(api: APIRouter, ws_router: APIRouter) -> APIRouter:
    root = APIRouter()
    root.include_router(api)
    root.include_router(ws_router)
    return root
