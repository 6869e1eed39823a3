"""``/ws``: the state stream, and heartbeats from the lease holder.

The server sends the state JSON (the same as ``GET /api/state``), latest wins: a slow client loses
old snapshots, never slows the others. The client may send text frames
``{"type": "heartbeat", "lease": "<id>"}``; anything else, or a refused heartbeat, is answered with
``{"type": "error", "detail": "..."}`` and the socket stays open (a lease that is not valid Unicode, such
as a lone surrogate, is ``lease must be valid Unicode text, got ...``). A frame over ``MAX_MESSAGE_BYTES``
closes the socket with 1009 (message too big); uvicorn refuses anything over its own ceiling
(``server.api.http_limits``) before reading it. Malformed frames (binary, not JSON, nested too deep,
integers too long to convert) are answered, never raised: one log line at most, no traceback.
"""

from __future__ import annotations

import asyncio
import json
import logging
from collections.abc import Mapping
from typing import Any

from fastapi import APIRouter, WebSocket, WebSocketDisconnect

from server.api.deps import ControllerDep, HubDep
from server.api.schemas import unicode_problem
from server.api.telemetry import encode_state
from server.core.controller import Controller
from server.core.errors import Rejected

log = logging.getLogger(__name__)

router = APIRouter()

MAX_MESSAGE_BYTES = 64 * 1024
"""Largest client frame on ``/ws``, bytes (a heartbeat is under 100)."""
_TOO_BIG = 1009

_UNKNOWN = 'unknown message; expected {"type": "heartbeat", "lease": "<id>"}'


def _error(detail: str) -> str:
    return json.dumps({"type": "error", "detail": detail})


def handle_message(controller: Controller, message: Mapping[str, Any]) -> str | None:
    """The reply to one client frame (an ASGI ``websocket.receive`` message), or None."""
    text = message.get("text")
    if text is None:
        return _error("expected a text frame with a JSON object")
    try:
        msg = json.loads(text)
    except (ValueError, RecursionError) as exc:  # JSONDecodeError, a 5000-digit integer, deep nesting
        return _error("not JSON" if isinstance(exc, json.JSONDecodeError) else f"unusable JSON: {exc}"[:200])
    if not isinstance(msg, dict) or msg.get("type") != "heartbeat":
        return _error(_UNKNOWN)
    lease_id = msg.get("lease")
    if not isinstance(lease_id, str):
        return _error("a heartbeat needs the lease id as a string in \"lease\"")
    problem = unicode_problem(lease_id)
    if problem is not None:  # JSON's "\ud800" escapes: no lease id holds one, and none can be encoded
        return _error(f"lease must be valid Unicode text, got {problem}")
    try:
        controller.heartbeat(lease_id)
    except Rejected as exc:
        return _error(exc.message)
    return None


def _size(message: Mapping[str, Any]) -> int:
    text, data = message.get("text"), message.get("bytes")
    if text is not None:
        # A str is at most 4 bytes per character in UTF-8: encode only when the length leaves doubt.
        return len(text) if 4 * len(text) <= MAX_MESSAGE_BYTES else len(text.encode("utf-8", "replace"))
    return len(data or b"")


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
            if _size(message) > MAX_MESSAGE_BYTES:
                log.warning("/ws: closed a socket that sent a %d-byte frame (bound %d)", _size(message),
                            MAX_MESSAGE_BYTES)
                await websocket.close(code=_TOO_BIG, reason=f"frame over {MAX_MESSAGE_BYTES} bytes")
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
