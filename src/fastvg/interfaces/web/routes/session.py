"""Routes of the page's undo: put back what Forget, x or the chat's "forget X" / "undo" removed."""
from __future__ import annotations

from typing import Any

from fastapi import APIRouter


def session_router(web: Any) -> APIRouter:
    """POST /api/undo/{token}: restore the examples a removal kept under that token (see session.Trash)."""
    router = APIRouter()

    @router.post("/api/undo/{token}", summary="Put back the examples a removal returned this undo token for")
    def undo(token: str) -> dict[str, Any]:
        return web.restore(token)

    return router
