"""GET /api/model/export: the learned model as one ONNX file with its labels and an example (fastvg.export)."""

from __future__ import annotations

from fastapi import APIRouter
from fastapi.responses import Response

from fastvg.interfaces.web.deps import Service
from fastvg.interfaces.web.schemas import error_responses

router = APIRouter(prefix="/api", tags=["model"], responses=error_responses(400))


@router.get(
    "/model/export",
    response_class=Response,
    summary="The learned model as ONNX (encoder + prototypes + confidence) with labels, zipped",
    responses={
        200: {"content": {"application/zip": {}}, "description": "model.onnx, labels.txt, run_model.py and README.txt"}
    },
)
def export_model(service: Service) -> Response:
    return Response(
        service.export_model(),
        media_type="application/zip",
        headers={"content-disposition": 'attachment; filename="fastvg-model.zip"'},
    )
