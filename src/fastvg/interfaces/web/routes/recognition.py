"""POST /api/recognise: the scores of an image."""

from __future__ import annotations

from typing import Annotated

from fastapi import APIRouter, File, UploadFile

from fastvg.interfaces.web.deps import Service, read_upload
from fastvg.interfaces.web.schemas import Predictions, error_responses

router = APIRouter(prefix="/api", tags=["recognition"], responses=error_responses(400, 413, 422))


@router.post("/recognise", summary="Scores of every learned label for an image, best first")
def recognise(
    service: Service, image: Annotated[UploadFile, File(description="the image (PNG, JPEG, ...)")]
) -> Predictions:
    return service.recognise_image(read_upload(image, service.settings.max_image_bytes))
