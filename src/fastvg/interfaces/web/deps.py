"""FastAPI dependencies: the service (from ``app.state``) and upload reading.

Routes take the service as a parameter of type ``Service``; a test replaces it with
``app.dependency_overrides[get_service] = lambda: fake``.
"""

from __future__ import annotations

from typing import Annotated

from fastapi import Depends, UploadFile
from starlette.requests import HTTPConnection

from fastvg.errors import TooLargeError
from fastvg.interfaces.web.guard import mib
from fastvg.interfaces.web.service import WebService


def get_service(conn: HTTPConnection) -> WebService:
    """The service of the application serving this request or WebSocket (set by create_app)."""
    service: WebService = conn.app.state.web
    return service


#: A route parameter that receives the service.
Service = Annotated[WebService, Depends(get_service)]


def read_upload(upload: UploadFile, limit: int, what: str = "image") -> bytes:
    """The bytes of an uploaded file, reading at most limit + 1 of them (TooLargeError past the limit)."""
    data = upload.file.read(limit + 1)
    if len(data) > limit:
        raise TooLargeError(f"The {what} is larger than the limit of {mib(limit)}; send a smaller one.")
    return data
