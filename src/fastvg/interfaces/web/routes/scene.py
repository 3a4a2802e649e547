"""POST /api/locate and POST /api/detect: where the learned objects are in an image (grounding)."""

from __future__ import annotations

from typing import Annotated

from fastapi import APIRouter, File, Form, UploadFile

from fastvg.interfaces.web.deps import Service, read_upload
from fastvg.interfaces.web.schemas import Detections, error_responses

router = APIRouter(prefix="/api", tags=["grounding"], responses=error_responses(400, 413, 422))


@router.post("/locate", summary="Where one learned label is in an image: boxes in its pixels, best first")
def locate(
    service: Service,
    image: Annotated[UploadFile, File(description="the image (PNG, JPEG, ...)")],
    label: Annotated[str, Form(max_length=200, description="a learned label")],
) -> Detections:
    return service.locate(read_upload(image, service.settings.max_image_bytes), label)


@router.post("/detect", summary="Every learned object found in an image: boxes in its pixels, best first")
def detect(
    service: Service, image: Annotated[UploadFile, File(description="the image (PNG, JPEG, ...)")]
) -> Detections:
    return service.detect(read_upload(image, service.settings.max_image_bytes))
