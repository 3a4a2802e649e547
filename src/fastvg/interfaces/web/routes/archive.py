"""/api/export and /api/import: the memory as an ImageFolder zip."""

from __future__ import annotations

from typing import Annotated

from fastapi import APIRouter, File, UploadFile
from fastapi.responses import Response

from fastvg.interfaces.web.deps import Service, read_upload
from fastvg.interfaces.web.schemas import Imported, error_responses

router = APIRouter(prefix="/api", tags=["archive"])


@router.get("/export", summary="The memory as a zip: <label>/<id>.png plus manifest.json", response_class=Response)
def export(service: Service) -> Response:
    return Response(
        service.export(),
        media_type="application/zip",
        headers={"content-disposition": 'attachment; filename="fastvg-memory.zip"'},
    )


@router.post(
    "/import",
    summary="Add the images of an ImageFolder zip (what /api/export writes)",
    responses=error_responses(400, 413, 422),
)
def import_archive(
    service: Service, archive: Annotated[UploadFile, File(description="a zip of <label>/<image> files")]
) -> Imported:
    return service.import_archive(read_upload(archive, service.settings.max_archive_bytes, "archive"))
