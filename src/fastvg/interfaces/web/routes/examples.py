"""/api/examples: storing an image under a label, an example's image, removing one example."""

from __future__ import annotations

from typing import Annotated

from fastapi import APIRouter, File, Form, UploadFile
from fastapi.responses import Response

from fastvg.interfaces.web.deps import Service, read_upload
from fastvg.interfaces.web.schemas import Removed, Taught, error_responses

router = APIRouter(prefix="/api/examples", tags=["examples"], responses=error_responses(400, 404, 422))


@router.post(
    "", status_code=201, summary='Store an image under a label (as "This is a/an X.")', responses=error_responses(413)
)
def add_example(
    service: Service,
    image: Annotated[UploadFile, File(description="the image (PNG, JPEG, ...)")],
    label: Annotated[str, Form(max_length=200)],
) -> Taught:
    return service.learn(label, read_upload(image, service.settings.max_image_bytes))


@router.get("/{example_id}/image", summary="The stored PNG of one example", response_class=Response)
def example_image(service: Service, example_id: int) -> Response:
    return Response(
        service.image(example_id), media_type="image/png", headers={"cache-control": "private, max-age=3600"}
    )


@router.delete("/{example_id}", summary="Remove one stored example")
def remove_example(service: Service, example_id: int) -> Removed:
    return service.remove_example(example_id)
