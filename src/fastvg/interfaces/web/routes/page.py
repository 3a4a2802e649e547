"""The teaching page: / and its static files (a fixed list: no client text becomes a path)."""

from __future__ import annotations

from importlib import resources

from fastapi import APIRouter
from fastapi.responses import Response

from fastvg.errors import NotFoundError

router = APIRouter(include_in_schema=False)

#: The static files the page loads, with their media types.
STATIC_FILES = {
    "app.js": "text/javascript; charset=utf-8",
    "style.css": "text/css; charset=utf-8",
    "scene.js": "text/javascript; charset=utf-8",
}


class NoStaticFileError(NotFoundError):
    kind = "not_found_static"


def static_bytes(name: str) -> bytes:
    """A file of the package's static/ folder."""
    return resources.files("fastvg.interfaces.web").joinpath("static", name).read_bytes()


@router.get("/")
def page() -> Response:
    return Response(
        static_bytes("index.html"), media_type="text/html; charset=utf-8", headers={"cache-control": "no-store"}
    )


@router.get("/static/{name}")
def static(name: str) -> Response:
    if name not in STATIC_FILES:
        raise NoStaticFileError(f"There is no static file {name!r}.")
    return Response(static_bytes(name), media_type=STATIC_FILES[name], headers={"cache-control": "no-store"})
