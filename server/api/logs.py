"""Secrets never reach a log: ``token=`` and ``lease=`` query values are redacted in uvicorn's lines.

The page sheds ``?token=`` with a redirect on its first load (``server.api.auth``) and lease ids travel
only in headers and message bodies, so a well-behaved client never puts a secret in a URL; this filter
covers the rest (a script's ``?token=``, an old bookmark). uvicorn logs the path with its query in the
access log (``uvicorn.access``) and WebSocket handshakes in ``uvicorn.error``.
"""

from __future__ import annotations

import logging
import re
from typing import Any

from server.api.compat_uvicorn import (
    ACCESS_ARGS,
    ACCESS_METHOD,
    ACCESS_PATH,
    ACCESS_STATUS,
    INVALID_UTF8_MESSAGE,
)

REDACTED = "<redacted>"
SECRET_QUERY = re.compile(r"(?<![A-Za-z0-9_])((?:token|lease|milr_token)=)[^&\s\"';#]*", re.IGNORECASE)
"""A secret query parameter and its value (up to the next separator)."""
LOGGERS = ("uvicorn.access", "uvicorn.error")
"""The loggers that print request URLs."""


def redact(text: str) -> str:
    return SECRET_QUERY.sub(rf"\1{REDACTED}", text)


class RedactSecrets(logging.Filter):
    """Rewrites a record's message and string arguments in place; never drops a record.

    The arguments are redacted one by one rather than pre-formatted, because uvicorn's access formatter
    unpacks them (client, method, path, HTTP version, status)."""

    def filter(self, record: logging.LogRecord) -> bool:
        if isinstance(record.msg, str):
            record.msg = redact(record.msg)
        args: Any = record.args
        if isinstance(args, tuple):
            record.args = tuple(redact(a) if isinstance(a, str) else a for a in args)
        elif isinstance(args, dict):
            record.args = {k: redact(v) if isinstance(v, str) else v for k, v in args.items()}
        return True


class OneLineClientErrors(logging.Filter):
    """A client's malformed frame is the client's fault: one line in the log, not a traceback.

    uvicorn's WebSocket protocol logs a text frame that is not UTF-8 with the decoding traceback (it then
    closes the socket 1007, which is right); the traceback says nothing about the server."""

    MESSAGES = (INVALID_UTF8_MESSAGE,)

    def filter(self, record: logging.LogRecord) -> bool:
        if record.getMessage() in self.MESSAGES and record.exc_info:
            detail = record.exc_info[1]
            record.msg = f"{record.getMessage()} ({detail}); closed 1007"
            record.args = ()
            record.exc_info = None
            record.exc_text = None
            record.levelno, record.levelname = logging.WARNING, "WARNING"
        return True


class QuietPolls(logging.Filter):
    """Drops the access-log line of a poll answered 200: a lease holder heartbeats several times a
    second (the 3D scene's process for its viewers, scripts) and every page asks for the scene's status
    every 2 s; a line each would bury everything else. Refusals and errors are still logged."""

    POLLS = frozenset({("POST", "/api/lease/heartbeat"), ("GET", "/api/scene")})

    def filter(self, record: logging.LogRecord) -> bool:
        args = record.args
        # uvicorn's access record: (client, method, path, http version, status)
        if isinstance(args, tuple) and len(args) == ACCESS_ARGS and args[ACCESS_STATUS] == 200:
            path = args[ACCESS_PATH]
            if isinstance(path, str):
                return (args[ACCESS_METHOD], path.split("?", 1)[0]) not in self.POLLS
        return True


def install_redaction() -> None:
    """Add the filters to uvicorn's loggers (idempotent; logger filters survive uvicorn's dictConfig)."""
    for name in LOGGERS:
        logger = logging.getLogger(name)
        for kind in (RedactSecrets, OneLineClientErrors, QuietPolls):
            if not any(isinstance(f, kind) for f in logger.filters):
                logger.addFilter(kind())
