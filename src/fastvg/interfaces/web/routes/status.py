"""GET /api/status: what this server runs."""

from __future__ import annotations

from fastapi import APIRouter

from fastvg.interfaces.web.deps import Service
from fastvg.interfaces.web.schemas import StatusOut

router = APIRouter(prefix="/api", tags=["status"])


@router.get("/status", summary="Version, encoder, head and how many labels the agent knows")
def status(service: Service) -> StatusOut:
    return service.status()
