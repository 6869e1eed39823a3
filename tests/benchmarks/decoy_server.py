"""A decoy for ``bench_server.py``'s oversize bursts: uvicorn with the console's limits and no robot.

It refuses what the console refuses, the same way (a body over 64 KiB: 413 from the headers; a WebSocket
frame over 64 KiB: close 1009 from the frame header), in a process of its own. Bursts sent to it load the
machine exactly as bursts sent to the console do, but none of the handling shares the console's GIL:
the console's lost ticks during them are the machine's share of the cost.

Run: ``python tests/benchmarks/decoy_server.py PORT`` (bench_server starts it).
"""

from __future__ import annotations

import sys
from pathlib import Path
from typing import Any

import uvicorn

sys.path.insert(0, str(Path(__file__).resolve().parents[2]))
from server.api.guard import MAX_BODY_BYTES
from server.api.http_limits import uvicorn_limits


async def app(scope: dict[str, Any], receive: Any, send: Any) -> None:
    if scope["type"] == "lifespan":
        while (await receive())["type"] != "lifespan.shutdown":
            await send({"type": "lifespan.startup.complete"})
        await send({"type": "lifespan.shutdown.complete"})
    elif scope["type"] == "http":
        length = int(dict(scope["headers"]).get(b"content-length", b"0") or 0)
        status = 413 if length > MAX_BODY_BYTES else 200
        await send({"type": "http.response.start", "status": status, "headers": [(b"content-length", b"0")]})
        await send({"type": "http.response.body", "body": b""})
    elif scope["type"] == "websocket":
        await receive()  # websocket.connect
        await send({"type": "websocket.accept"})
        while (await receive())["type"] != "websocket.disconnect":
            pass


if __name__ == "__main__":
    uvicorn.run(app, host="127.0.0.1", port=int(sys.argv[1]), log_level="warning", **uvicorn_limits())
