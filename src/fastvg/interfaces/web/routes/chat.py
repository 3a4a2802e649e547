"""POST /api/chat: one utterance of the tutor dialogue."""

from __future__ import annotations

from typing import Annotated

from fastapi import APIRouter, File, Form, UploadFile

from fastvg.grounding import pointing_fields
from fastvg.interfaces.web.deps import Service, read_upload
from fastvg.interfaces.web.schemas import ReplyOut, error_responses
from fastvg.interfaces.web.service import MAX_TEXT_CHARS

router = APIRouter(prefix="/api", tags=["chat"], responses=error_responses(400, 404, 413, 422, 503))


@router.post("/chat", summary="One utterance of the tutor dialogue, about the image sent with it")
def chat(
    service: Service,
    text: Annotated[str, Form(max_length=MAX_TEXT_CHARS)],
    image: Annotated[UploadFile | None, File(description="the frame the utterance is about")] = None,
    camera: Annotated[bool, Form(description="use the server's camera (fastvg serve --camera)")] = False,
    x: Annotated[float | None, Form(description="pointing: the column of a pixel of the image (with y)")] = None,
    y: Annotated[float | None, Form(description="pointing: the pixel's row (with x)")] = None,
    box: Annotated[
        str | None,
        Form(max_length=100, description='pointing: "x0,y0,x1,y1" in pixels of the image (instead of x and y)'),
    ] = None,
    session: Annotated[
        str | None,
        Form(description="whose dialogue: a session id (8 to 64 of A-Z a-z 0-9 _ -); none: the server's own"),
    ] = None,
) -> ReplyOut:
    pointing = pointing_fields(x, y, box)
    data = read_upload(image, service.settings.max_image_bytes) if image is not None else None
    return service.chat(text, data, camera=camera, pointing=pointing, session=session)
