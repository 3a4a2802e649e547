"""POST /api/undo/{token}: put back what the page's Forget or x, or the chat's "forget X" / "undo", removed."""

from __future__ import annotations

from fastapi import APIRouter

from fastvg.interfaces.web.deps import Service
from fastvg.interfaces.web.schemas import Restored, error_responses

router = APIRouter(prefix="/api", tags=["undo"], responses=error_responses(410))


@router.post("/undo/{token}", summary="Put back the examples a removal returned this undo token for")
def undo(service: Service, token: str) -> Restored:
    return service.restore(token)
