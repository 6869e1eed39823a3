"""Error answers, in one place: the core's ``Rejected`` and pydantic's structure errors as JSON.

``Rejected.kind`` maps to the status: invalid 422, conflict 409, not_found 404, timeout 504. A 422
always has the shape ``{"detail", "errors": [{"field", "message"}]}``, whether the core refused a
value or the body was malformed; a 409 carries the lease ``holder`` when one is to blame.
"""

from __future__ import annotations

from typing import Any

from fastapi import FastAPI, Request
from fastapi.exceptions import RequestValidationError
from fastapi.responses import JSONResponse

from server.core.errors import Rejected

STATUS: dict[str, int] = {"invalid": 422, "conflict": 409, "not_found": 404, "timeout": 504}
"""HTTP status of each ``Rejected.kind``."""

ECHO_CHARS = 80
"""How much of a refused value an error message quotes (a body may be 64 KiB)."""


def _shown(value: Any) -> str:
    text = repr(value)
    return text if len(text) <= ECHO_CHARS else f"{text[:ECHO_CHARS]}... ({len(text)} characters)"


def field_name(loc: tuple[Any, ...]) -> str:
    """An error location as the field a user sent: ``("body", "beta_deg", 4)`` -> ``beta_deg[4]``."""
    parts = [str(p) for p in loc if p not in ("body", "query", "path", "header")]
    if not parts:
        return "body"
    name = parts[0]
    for p in parts[1:]:
        name += f"[{p}]" if p.isdigit() else f".{p}"
    return name


def validation_message(err: dict[str, Any]) -> str:
    """One pydantic error in plain words: which field, what was wrong, what was sent."""
    loc = tuple(err.get("loc", ()))
    field = field_name(loc)
    typ = err.get("type", "")
    value = err.get("input")
    if typ == "missing":
        return f"{field} is required"
    if typ == "extra_forbidden":
        return f"{field} is not a known field"
    if typ == "json_invalid":
        return f"body is not valid JSON: {(err.get('ctx') or {}).get('error', 'decode error')}"
    msg = str(err.get("msg", "invalid"))
    if msg.startswith("Value error, "):
        return msg[len("Value error, "):]
    if field == "body" and typ in ("model_attributes_type", "model_type", "dict_type"):
        return f"body must be a JSON object, got {_shown(value)}"
    return f"{field}: {msg}, got {_shown(value)}"


def field_problem(err: dict[str, Any]) -> dict[str, str]:
    """One pydantic error as ``{"field", "message"}``."""
    # A JSON syntax error's location is a character offset, not a field.
    field = "body" if err.get("type") == "json_invalid" else field_name(tuple(err.get("loc", ())))
    return {"field": field, "message": validation_message(err)}


def invalid_body(errors: list[dict[str, str]]) -> dict[str, Any]:
    return {"detail": "; ".join(e["message"] for e in errors), "errors": errors}


def rejected_response(exc: Rejected) -> JSONResponse:
    """The answer to a command the core refused."""
    if exc.kind == "invalid":
        body = invalid_body([{"field": exc.field or "body", "message": exc.message}])
    else:
        body = {"detail": exc.message}
        if exc.holder is not None:
            body["holder"] = exc.holder
    return JSONResponse(status_code=STATUS[exc.kind], content=body)


def install_error_handlers(app: FastAPI) -> None:
    @app.exception_handler(Rejected)
    async def rejected(_: Request, exc: Rejected) -> JSONResponse:
        return rejected_response(exc)

    @app.exception_handler(RequestValidationError)
    async def invalid(_: Request, exc: RequestValidationError) -> JSONResponse:
        return JSONResponse(status_code=422, content=invalid_body([field_problem(e) for e in exc.errors()]))
