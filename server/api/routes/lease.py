"""The control lease: take it, see who has it, keep it alive, give it back.

A lease taken from a browser belongs to its console session, so the page and the embedded 3D
panel of that browser act as one operator: ``GET /api/lease`` tells that session its lease id.
"""

from __future__ import annotations

from fastapi import APIRouter

from server.api.deps import ControllerDep, LeaseId, Session
from server.api.schemas import HeartbeatAck, LeaseGranted, LeaseRequest, LeaseStatus, Released

router = APIRouter()


@router.post("/lease", response_model=LeaseGranted,
             summary="Take the control lease (409 naming the holder), or take it over from a silent holder")
async def take_lease(body: LeaseRequest, controller: ControllerDep, session: Session) -> LeaseGranted:
    grant = controller.acquire_lease(body.name, owner=session, takeover=body.takeover)
    return LeaseGranted(lease=grant.lease_id, holder=grant.holder, deadman_s=controller.config.deadman_s)


@router.get("/lease", response_model=LeaseStatus, summary="Who holds the lease; its id if this session does")
async def lease_status(controller: ControllerDep, session: Session) -> LeaseStatus:
    grant = controller.lease_for(session)
    return LeaseStatus(
        holder=controller.lease_holder(), yours=grant is not None,
        lease=grant.lease_id if grant is not None else None, deadman_s=controller.config.deadman_s,
    )


@router.post("/lease/heartbeat", response_model=HeartbeatAck, summary="Keep the lease alive (deadman)")
async def lease_heartbeat(controller: ControllerDep, lease_id: LeaseId) -> HeartbeatAck:
    controller.heartbeat(lease_id)
    return HeartbeatAck(holder=controller.lease_holder())


@router.delete("/lease", response_model=Released, summary="Give the lease back")
async def drop_lease(controller: ControllerDep, lease_id: LeaseId) -> Released:
    return Released(released=controller.release_lease(lease_id))
