"""Route of the model export: the learned model as one ONNX file, with labels and an example (fastvg.export)."""
from __future__ import annotations

from typing import Any

from fastapi import APIRouter
from fastapi.responses import Response


def model_router(web: Any) -> APIRouter:
    """GET /api/model/export: a zip of model.onnx, labels.txt, run_model.py and README.txt."""
    router = APIRouter()

    @router.get("/api/model/export", response_class=Response,
                summary="The learned model as ONNX (encoder + prototypes + confidence) with labels, zipped")
    def export_model() -> Response:
        from fastvg.export import export_model as build

        with web.lock:
            bundle = build(web.agent)
        return Response(bundle.zip_bytes(), media_type="application/zip",
                        headers={"content-disposition": 'attachment; filename="fastvg-model.zip"',
                                 "x-fastvg-labels": str(len(bundle.labels))})

    return router
