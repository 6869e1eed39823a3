"""Trials: start and stop a recording (lease), the paged list, one trial with its report, and the downloads.

The recorder and the store are ``server.trials``; these handlers only map them to HTTP. A trial id is
checked by the store before any path is built (422 when malformed, 404 when absent). A data directory
that cannot take a recording answers 507 (no space) or 500 with the path and the reason; the robot is
not affected either way.

No handler does bulk work in this process: the listing is a page read through the store's index, a
CSV is built by a child of the store's pool (503 when it has no place), and files are streamed in
64 KiB pieces from a descriptor opened without following links. The CSV, the one GET that makes work,
is refused (403) to a foreign page: an ``Origin`` that is neither this server's nor an allowed one, or
``Sec-Fetch-Site: cross-site``.
"""

from __future__ import annotations

import errno
import json
import os
from collections.abc import Iterator
from typing import Annotated, Any

from fastapi import APIRouter, Depends, HTTPException, Query, Response
from fastapi.concurrency import run_in_threadpool
from fastapi.responses import JSONResponse, StreamingResponse
from starlette.requests import HTTPConnection, Request

from server.api.deps import ControllerDep, LeaseId, Source
from server.api.guard import EdgeGuard, normalise_origin
from server.api.schemas import Rejected, TrialDetail, TrialInfo, TrialRequest
from server.core.errors import Rejected as CoreRejected
from server.trials.recorder import TrialRecorder
from server.trials.store import (
    CSV_NAME,
    HTML_NAME,
    MCAP_NAME,
    PAGE_DEFAULT,
    PAGE_MAX,
    ExportError,
    TrialStore,
)

router = APIRouter(tags=["trials"])

STORAGE_RESPONSES: dict[int | str, dict[str, Any]] = {
    500: {"model": Rejected, "description": "The data directory cannot be written (path and reason)."},
    507: {"model": Rejected, "description": "The disk holding the data directory is full."},
}
READ_RESPONSES: dict[int | str, dict[str, Any]] = {
    404: {"model": Rejected, "description": "No such trial, or it has no such file yet."},
}
CSV_RESPONSES: dict[int | str, dict[str, Any]] = {
    **READ_RESPONSES,
    403: {"model": Rejected, "description": "Asked for by another site's page (Origin, Sec-Fetch-Site)."},
    500: {"model": Rejected, "description": "The export failed (the reason)."},
    503: {"model": Rejected, "description": "The export pool is busy, or the server is stopping (which)."},
}
NEXT_HEADER = "X-Next-Before"
"""Response header of ``GET /api/trials``: the ``before`` of the next page, absent on the last one."""
STREAM_BYTES = 64 * 1024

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


@router.get("/trials", response_model=list[TrialInfo],
            summary="One page of trials, newest first (the next page's cursor in X-Next-Before)")
def list_trials(store: StoreDep, recorder: RecorderDep,
                limit: Annotated[int, Query(ge=1, le=PAGE_MAX,
                                            description="Trials in the page.")] = PAGE_DEFAULT,
                before: Annotated[str | None, Query(description="Only trials older than this id (the "
                                                    "X-Next-Before of the page before).")] = None) -> Any:
    page, cursor = store.page(limit=limit, before=before)
    current = recorder.current()
    infos = tuple(current if current is not None and i.id == current.id else i for i in page)
    headers = {} if cursor is None else {NEXT_HEADER: cursor}
    return Response(_page_json(limit, before, infos), media_type="application/json", headers=headers)


_PAGES: dict[tuple[int, str | None], tuple[tuple[Any, ...], bytes]] = {}
"""The last encoded answer of each (limit, before): a repeated listing (the page polls it; an attacker
floods it) costs the index lookups, not 50 entries through the encoder each time."""
_PAGES_MAX = 512


def _page_json(limit: int, before: str | None, infos: tuple[Any, ...]) -> bytes:
    """The JSON of a page of ``TrialInfo``, reused while it holds the very same (immutable) infos: the
    cache keeps them alive, so an identity that matches is the same entry, never a reused address."""
    key = (limit, before)
    cached = _PAGES.get(key)
    if cached is not None and len(cached[0]) == len(infos) and all(
            a is b for a, b in zip(cached[0], infos, strict=True)):
        return cached[1]
    body = json.dumps([i.to_dict() for i in infos], separators=(",", ":")).encode()
    if len(_PAGES) >= _PAGES_MAX:
        _PAGES.pop(next(iter(_PAGES)))
    _PAGES[key] = (infos, body)
    return body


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


def _allowed_origins(conn: HTTPConnection) -> frozenset[str]:
    for m in getattr(conn.app, "user_middleware", ()):
        if m.cls is EdgeGuard:
            given = m.kwargs.get("allowed_origins", ())
            return frozenset(o for o in (normalise_origin(x) for x in given) if o)
    return frozenset()


async def refuse_foreign_origin(request: Request) -> None:
    """403 unless the request comes from this server's own page (or an allowed origin), or from no page.

    The edge guard checks Origin on state-changing requests only; a GET that makes work (a CSV export)
    must not be something any web page can make the console do. A browser sends ``Sec-Fetch-Site`` on
    every request and ``Origin`` on cross-origin fetches; curl and scripts send neither, and pass."""
    origin = request.headers.get("origin")
    site = (request.headers.get("sec-fetch-site") or "").lower()
    if origin is None and site not in ("cross-site", "same-site"):
        return
    own = normalise_origin(f"{request.url.scheme}://{request.headers.get('host', '')}")
    shown = normalise_origin(origin) if origin is not None else None
    if shown is not None and (shown == own or shown in _allowed_origins(request)):
        return
    who = f"origin {origin[:100]!r}" if origin is not None else f"Sec-Fetch-Site {site}"
    raise HTTPException(status_code=403, detail=f"a CSV export is made only for this console's own page, "
                        f"not for {who}")


def _stream(fd: int, size: int, *, media_type: str, headers: dict[str, str]) -> StreamingResponse:
    """The open file ``fd`` in pieces of STREAM_BYTES (it is closed when the answer ends)."""

    def pieces() -> Iterator[bytes]:
        with os.fdopen(fd, "rb") as f:
            while block := f.read(STREAM_BYTES):
                yield block

    return StreamingResponse(pieces(), media_type=media_type,
                             headers={**headers, "Content-Length": str(size)})


@router.get("/trials/{trial_id}/mcap", response_class=StreamingResponse, responses=READ_RESPONSES,
            summary="The recording (MCAP; opens in Foxglove)")
def download_mcap(trial_id: str, store: StoreDep) -> StreamingResponse:
    _finished(store, trial_id)
    fd, size = store.open_file(trial_id, MCAP_NAME)
    return _stream(fd, size, media_type="application/octet-stream",
                   headers={"Content-Disposition": f'attachment; filename="{trial_id}.mcap"'})


@router.get("/trials/{trial_id}/csv", response_class=StreamingResponse, responses=CSV_RESPONSES,
            dependencies=[Depends(refuse_foreign_origin)],
            summary="One row per recorded tick (columns in docs/trials.md); built once, by a child process")
def download_csv(trial_id: str, store: StoreDep) -> Any:
    try:
        store.csv_path(trial_id)
    except ExportError as exc:
        return JSONResponse(status_code=503 if exc.busy else 500, content={"detail": str(exc)})
    fd, size = store.open_file(trial_id, CSV_NAME)
    return _stream(fd, size, media_type="text/csv; charset=utf-8",
                   headers={"Content-Disposition": f'attachment; filename="{trial_id}.csv"'})


@router.get("/trials/{trial_id}/report.html", response_class=StreamingResponse, responses=READ_RESPONSES,
            summary="The report page with its plots")
def report_page(trial_id: str, store: StoreDep) -> StreamingResponse:
    store.report_html_path(trial_id)  # 404 naming why there is none
    fd, size = store.open_file(trial_id, HTML_NAME)
    return _stream(fd, size, media_type="text/html; charset=utf-8",
                   headers={"Content-Security-Policy": REPORT_CSP, "X-Frame-Options": "DENY"})
