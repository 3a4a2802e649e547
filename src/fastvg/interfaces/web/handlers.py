"""Every error as JSON ``{"error": kind, "message": text}``: domain errors with the status they carry.

A FastvgError names its own HTTP status and kind (``http_status``, ``kind`` in fastvg.errors), so
one handler answers them all; HTTP errors (unknown route, wrong method, a body cut off by the
guard) and validation errors get the API's wording here.
"""

from __future__ import annotations

import logging
import re

from fastapi import FastAPI, Request
from fastapi.exceptions import RequestValidationError
from fastapi.responses import JSONResponse
from starlette.exceptions import HTTPException as StarletteHTTPException

from fastvg.errors import FastvgError

log = logging.getLogger("fastvg.interfaces.web")

#: Kinds of the HTTP errors FastAPI raises itself.
HTTP_KINDS = {404: "not_found", 405: "method_not_allowed"}


#: Reprs of Python objects (``<_io.BytesIO object at 0x7f...>``, from a library's exception text)
#: that tell a user nothing and show the server's internals.
OBJECT_REPR = re.compile(r"\s*<[\w.]+ object at 0x[0-9a-fA-F]+>")


def public_message(exc: BaseException) -> str:
    """An error's message as a client sees it: without Python object reprs."""
    return OBJECT_REPR.sub("", str(exc))


def error_json(kind: str, message: str, status: int, headers: dict[str, str] | None = None) -> JSONResponse:
    return JSONResponse({"error": kind, "message": message}, status_code=status, headers=headers)


def validation_message(exc: RequestValidationError) -> str:
    """A validation error in words: which field is missing or wrong."""
    parts = []
    for err in exc.errors():
        loc = [str(x) for x in err.get("loc", ()) if x not in ("body", "query", "path")]
        field = ".".join(loc) or "request"
        if err.get("type") == "missing":
            if field == "image":
                parts.append(
                    "The form field 'image' is missing: send the picture as multipart/form-data "
                    "with the file in a field named 'image'."
                )
            else:
                parts.append(f"The field '{field}' is missing; add it to the form.")
        else:
            parts.append(f"The field '{field}' is not valid: {err.get('msg', 'wrong value')}.")
    return " ".join(parts) or "The request is not valid."


async def http_error(_: Request, exc: Exception) -> JSONResponse:
    assert isinstance(exc, StarletteHTTPException)
    kind = getattr(exc, "kind", None) or HTTP_KINDS.get(exc.status_code, "error")
    message = str(exc.detail)
    if exc.status_code == 404 and kind == "not_found":
        message = "There is no such page or API route; the routes are listed at /docs."
    return error_json(kind, message, exc.status_code, getattr(exc, "headers", None))


async def validation_error(_: Request, exc: Exception) -> JSONResponse:
    assert isinstance(exc, RequestValidationError)
    return error_json("invalid_request", validation_message(exc), 422)


async def fastvg_error(_: Request, exc: Exception) -> JSONResponse:
    assert isinstance(exc, FastvgError)
    return error_json(exc.kind, public_message(exc), exc.http_status)


async def server_error(_: Request, exc: Exception) -> JSONResponse:
    log.exception("request failed")
    return error_json("server_error", f"The server failed ({type(exc).__name__}); see its log.", 500)


def add_error_handlers(app: FastAPI) -> None:
    """Install the handlers that turn every exception into the API's error JSON."""
    app.add_exception_handler(StarletteHTTPException, http_error)
    app.add_exception_handler(RequestValidationError, validation_error)
    app.add_exception_handler(FastvgError, fastvg_error)
    app.add_exception_handler(Exception, server_error)
