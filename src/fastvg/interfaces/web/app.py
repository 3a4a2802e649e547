"""The application factory: ``create_app(agent)`` returns the FastAPI app of `fastvg serve`.

It wires the pieces of this package together: the guard (guard.py) in front, the service
(service.py) in ``app.state.web``, the error handlers (handlers.py), the offline docs and the
routers of routes/ listed in ``ROUTERS``.
"""

from __future__ import annotations

from importlib import import_module
from typing import Any

from fastapi import FastAPI

from fastvg import __version__
from fastvg.agent import Agent
from fastvg.interfaces.web.camera import ServerCamera
from fastvg.interfaces.web.guard import Guard
from fastvg.interfaces.web.handlers import add_error_handlers
from fastvg.interfaces.web.routes.docs import add_offline_docs
from fastvg.interfaces.web.service import WebService
from fastvg.interfaces.web.settings import WebSettings, is_loopback

__all__ = ["ROUTERS", "WebSettings", "create_app", "is_loopback"]

#: The modules of routes/ whose ``router`` the app includes, in the order /docs lists them.
#: Adding a resource is one line here (see the package docstring).
ROUTERS = (
    "page",
    "status",
    "recognition",
    "scene",
    "examples",
    "labels",
    "chat",
    "camera",
    "archive",
    "session",
    "model",
    "live",
)


def create_app(agent: Agent, settings: WebSettings | None = None, camera: Any = None) -> FastAPI:
    """The FastAPI application serving the page and the API over one agent.

    camera: an optional frame source on the server's machine (see ServerCamera), offered to the page.
    """
    settings = settings or WebSettings()
    app = FastAPI(
        title="fastvg",
        version=__version__,
        docs_url=None,
        redoc_url=None,
        description="Teach a camera-equipped agent the names of objects by showing them. "
        "Uploads are multipart/form-data with the image in a field named `image`. "
        'Errors are JSON `{"error": kind, "message": text}`.',
    )
    app.state.web = WebService(agent, settings, ServerCamera(camera) if camera is not None else None)
    app.add_middleware(Guard, settings=settings)
    add_error_handlers(app)
    add_offline_docs(app)
    for name in ROUTERS:
        app.include_router(import_module(f"fastvg.interfaces.web.routes.{name}").router)
    return app
