"""Trials: start and stop a recording (lease), the list, one trial with its report, and the downloads.

The recorder and the store are ``server.trials``; these handlers only map them to HTTP. A trial id is
checked by the store before any path is built (422 when malformed, 404 when absent). A data directory
that cannot take a recording answers 507 (no space) or 500 with the path and the reason; the robot is
not affected either way.
"""

from __future__ import annotations

import errno
from typing import Annotated, Any

from fastapi import APIRouter, Depends
from fastapi.concurrency import run_in_threadpool
from fastapi.responses import FileResponse, JSONResponse
from starlette.requests import HTTPConnection

from server.api.deps import ControllerDep, LeaseId, Source
from server.api.schemas import Rejected, TrialDetail, TrialInfo, TrialRequest
from server.core.errors import Rejected as CoreRejected
from server.trials.recorder import TrialRecorder
from server.trials.store import TrialStore

router = APIRouter(tags=["trials"])

STORAGE_RESPONSES: dict[int | str, dict[str, Any]] = {
    500: {"model": Rejected, "description": "The data directory cannot be written (path and reason)."},
    507: {"model": Rejected, "description": "The disk holding the data directory is full."},
}
READ_RESPONSES: dict[int | str, dict[str, Any]] = {
    404: {"model": Rejected, "description": "No such trial, or it has no such file yet."},
}

REPORT_CSP = "default-src 'none'; style-src 'unsafe-inline'; img-src data:; frame-ancestors 'none'; sandbox"
"""The report page is data: no script, no request, no framing (it is served from the console's origin)."""


async def get_recorder(conn: HTTPConnection) -> TrialRecorder:
    recorder: TrialRecorder | None = getattr(conn.app.state, "trial_recorder", None)
    if recorder is None:
        raise CoreRejected("not_found", "this console records no trials (built without a trial store)")
    return recorder


async def get_store(conn: HTTPConnection) -> TrialStore:
    store: TrialStore | None = getattr(conn.app.state, "trial_store", None)
    if store is None:
        raise CoreRejected("not_found", "this console records no trials (built without a trial store)")
    return store


RecorderDep = Annotated[TrialRecorder, Depends(get_recorder)]
StoreDep = Annotated[TrialStore, Depends(get_store)]


def storage_error(exc: OSError) -> JSONResponse:
    """507 for a full disk, else 500, with the recorder's message (path and reason)."""
    full = exc.errno in (errno.ENOSPC, errno.EDQUOT, errno.EFBIG)
    detail = exc.strerror if exc.strerror and exc.errno is not None else str(exc)
    return JSONResponse(status_code=507 if full else 500, content={"detail": detail})


@router.post("/trials", status_code=201, response_model=TrialInfo, responses=STORAGE_RESPONSES,
             summary="Start recording a trial (409 while one records)")
async def start_trial(body: TrialRequest, controller: ControllerDep, recorder: RecorderDep, lease_id: LeaseId,
                      source: Source) -> Any:
    controller.check_lease(lease_id, action="starting a trial recording")
    try:
        info = await run_in_threadpool(recorder.start, body.name, body.notes, source=source)
    except OSError as exc:
        return storage_error(exc)
    return info.to_dict()


@router.post("/trials/current/stop", response_model=TrialInfo, responses=STORAGE_RESPONSES,
             summary="Stop the recording: the file is finished and the report computed")
async def stop_trial(controller: ControllerDep, recorder: RecorderDep, lease_id: LeaseId) -> Any:
    controller.check_lease(lease_id, action="stopping a trial recording")
    try:
        info = await run_in_threadpool(recorder.stop)
    except OSError as exc:
        return storage_error(exc)
    return info.to_dict()


@router.get("/trials", response_model=list[TrialInfo], summary="Every trial, newest first")
def list_trials(store: StoreDep, recorder: RecorderDep) -> Any:
    current = recorder.current()
    return [(current if current is not None and i.id == current.id else i).to_dict() for i in store.list()]


@router.get("/trials/{trial_id}", response_model=TrialDetail, responses=READ_RESPONSES,
            summary="One trial: its metadata and its report")
def get_trial(trial_id: str, store: StoreDep, recorder: RecorderDep) -> Any:
    info = store.get(trial_id)
    current = recorder.current()
    if current is not None and current.id == info.id:
        info = current
    return {**info.to_dict(), "report": store.report(trial_id)}


def _finished(store: TrialStore, trial_id: str) -> None:
    if store.get(trial_id).status == "recording":
        raise CoreRejected("conflict", f"trial {trial_id} is still recording; stop it first")


@router.get("/trials/{trial_id}/mcap", response_class=FileResponse, responses=READ_RESPONSES,
            summary="The recording (MCAP; opens in Foxglove)")
def download_mcap(trial_id: str, store: StoreDep) -> FileResponse:
    _finished(store, trial_id)
    path = store.mcap_path(trial_id)
    if not path.is_file():
        raise CoreRejected("not_found", f"trial {trial_id} has no recording ({store.get(trial_id).error})")
    return FileResponse(path, media_type="application/octet-stream", filename=f"{trial_id}.mcap")


@router.get("/trials/{trial_id}/csv", response_class=FileResponse, responses=READ_RESPONSES,
            summary="One row per recorded tick (columns in docs/trials.md)")
def download_csv(trial_id: str, store: StoreDep) -> FileResponse:
    return FileResponse(store.csv_path(trial_id), media_type="text/csv; charset=utf-8",
                        filename=f"{trial_id}.csv")


@router.get("/trials/{trial_id}/report.html", response_class=FileResponse, responses=READ_RESPONSES,
            summary="The report page with its plots")
def report_page(trial_id: str, store: StoreDep) -> FileResponse:
    return FileResponse(store.report_html_path(trial_id), media_type="text/html; charset=utf-8",
                        headers={"Content-Security-Policy": REPORT_CSP, "X-Frame-Options": "DENY"})
