"""GET /api/camera/frame: what the server's own camera sees (fastvg serve --camera)."""

from __future__ import annotations

from fastapi import APIRouter
from fastapi.responses import Response

from fastvg.interfaces.web.deps import Service
from fastvg.interfaces.web.schemas import error_responses

router = APIRouter(prefix="/api/camera", tags=["camera"], responses=error_responses(404, 503))


@router.get("/frame", summary="The frame the server's camera sees now (PNG)", response_class=Response)
def camera_frame(service: Service) -> Response:
    return Response(service.camera_png(), media_type="image/png", headers={"cache-control": "no-store"})
