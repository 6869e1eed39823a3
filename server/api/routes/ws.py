"""``/ws``: the state stream, and heartbeats from the lease holder.

The server sends the state JSON (the same as ``GET /api/state``), latest wins: a slow client loses
old snapshots, never slows the others. The client may send text frames
``{"type": "heartbeat", "lease": "<id>"}``; anything else, or a refused heartbeat, is answered with
``{"type": "error", "detail": "..."}`` and the socket stays open.
"""

from __future__ import annotations

import asyncio
import json
import logging
from typing import Any

from fastapi import APIRouter, WebSocket, WebSocketDisconnect

from server.api.deps import ControllerDep, HubDep
from server.api.telemetry import encode_state
from server.core.controller import Controller
from server.core.errors import Rejected

log = logging.getLogger(__name__)

router = APIRouter()

_UNKNOWN = 'unknown message; expected {"type": "heartbeat", "lease": "<id>"}'


def _error(detail: str) -> str:
    return json.dumps({"type": "error", "detail": detail})


def handle_message(controller: Controller, message: dict[str, Any]) -> str | None:
    """The reply to one client frame (an ASGI ``websocket.receive`` message), or None."""
    text = message.get("text")
    if text is None:
        return _error("expected a text frame with a JSON object")
    try:
        msg = json.loads(text)
    except json.JSONDecodeError:
        return _error("not JSON")
    if not isinstance(msg, dict) or msg.get("type") != "heartbeat":
        return _error(_UNKNOWN)
    lease_id = msg.get("lease")
    if not isinstance(lease_id, str):
        return _error("a heartbeat needs the lease id as a string in \"lease\"")
    try:
        controller.heartbeat(lease_id)
    except Rejected as exc:
        return _error(exc.message)
    return None


@router.websocket("/ws")
async def ws(websocket: WebSocket, controller: ControllerDep, hub: HubDep) -> None:
    """Streams the state JSON; accepts ``{"type": "heartbeat", "lease": "<id>"}``."""
    await websocket.accept()
    queue = hub.add_client()

    async def sender() -> None:
        await websocket.send_text(encode_state(controller.snapshot()))
        while True:
            await websocket.send_text(await queue.get())

    task = asyncio.create_task(sender())
    try:
        while True:
            message = await websocket.receive()
            if message["type"] == "websocket.disconnect":
                break
            reply = handle_message(controller, message)
            if reply is not None:
                await websocket.send_text(reply)
    except WebSocketDisconnect:
        pass
    finally:
        hub.remove_client(queue)
        task.cancel()
        try:
            await task
        except asyncio.CancelledError:
            pass
        except Exception as exc:  # the client went away mid-send; nothing to do but note it
            log.debug("websocket sender ended: %r", exc)
