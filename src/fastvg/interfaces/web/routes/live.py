"""WebSocket /api/ws: chat messages answered in order, live frames answered as they come."""

from __future__ import annotations

import asyncio
import base64
import binascii
import json
import logging
from typing import Any

from fastapi import APIRouter, WebSocket, WebSocketDisconnect
from starlette.concurrency import run_in_threadpool

from fastvg.errors import FastvgError, InvalidImageError, TooLargeError
from fastvg.grounding import pointing_fields
from fastvg.interfaces.web.deps import Service
from fastvg.interfaces.web.guard import mib
from fastvg.interfaces.web.handlers import public_message
from fastvg.interfaces.web.service import MAX_TEXT_CHARS, BusyError, WebService
from fastvg.interfaces.web.session import Sessions

log = logging.getLogger(__name__)

router = APIRouter()

#: Most utterances of one socket waiting for their answer (they are answered in order).
MAX_CHATS_WAITING = 8


def data_url_bytes(value: object, limit: int) -> bytes:
    """The image bytes of a ``data:image/...;base64,...`` URL (or bare base64), as the page sends them."""
    if not isinstance(value, str) or not value:
        raise InvalidImageError("The message has no image; the page sends the frame as a data URL.")
    _, sep, payload = value.partition(",")
    payload = payload if sep else value
    if len(payload) * 3 // 4 > limit:
        raise TooLargeError(f"The frame is larger than the limit of {mib(limit)}.")
    try:
        return base64.b64decode(payload, validate=True)
    except (binascii.Error, ValueError):
        raise InvalidImageError("The frame is not valid base64; send a data URL from canvas.toDataURL().") from None


class LiveSession:
    """One WebSocket: chat messages answered in order, live frames answered as they come.

    The socket is opened as ``/api/ws?session=ID`` (8 to 64 of A-Z a-z 0-9 _ -): its chat is that
    session's dialogue (the page keeps the id in sessionStorage, so a reload keeps the dialogue);
    without a valid id each connection gets a new one. The hello message says which.

    Client -> server (JSON): ``{"type": "chat", "id": n, "text": "...", "image": DATA_URL}``
    (or ``"teach": LABEL`` instead of text, for the "This is a ..." button), optionally with
    ``"x"`` and ``"y"`` or ``"box": "x0,y0,x1,y1"`` (pointing, in pixels of the image),
    ``{"type": "frame", "id": n, "image": DATA_URL}``; ``"camera": "server"`` instead of an
    image uses the server's camera. ``"live": true`` with an image says it is a frame of the
    page's live camera (not a picture it shows): the live guess and "What is this?" then read
    this socket's last frames of the same object (Agent.recognise's stream; a live server camera
    always has its own).
    Server -> client: ``{"type": "reply", "id": n, "utterance": "...", "reply": {...}}``,
    ``{"type": "predictions", "id": n, "predictions": [...]}``,
    ``{"type": "error", "id": n, "status": 400, "message": "..."}``.

    One live frame per socket is recognised at a time: a frame that comes while one is in
    flight is answered at once with an error of status 429 (the page sends its next frame when
    the answer before has come). At most MAX_CHATS_WAITING utterances wait, holding no more
    than two messages' worth of bytes; their frames take the service's frame slots like any upload's.
    """

    def __init__(self, ws: WebSocket, service: WebService) -> None:
        self.ws = ws
        self.service = service
        self.send_lock = asyncio.Lock()
        self.chat_lock = asyncio.Lock()
        self.tasks: set[asyncio.Task[None]] = set()
        self.frame_in_flight = False
        self.chats_waiting = 0
        self.chat_bytes_waiting = 0
        #: Bytes of utterances that may wait at once: two of the largest messages.
        self.max_chat_bytes = 2 * (service.settings.max_image_bytes * 4 // 3 + 65536)

    async def send(self, message: dict[str, Any]) -> None:
        async with self.send_lock:
            await self.ws.send_json(message)

    async def run(self) -> None:
        asked = self.ws.query_params.get("session")
        self.session = asked if Sessions.valid(asked) else Sessions.new_id()
        await self.ws.accept()
        awaiting = self.service.sessions.get(self.session).state.awaiting  # a question pending before a reload
        await self.send(
            {
                "type": "hello",
                **self.service.status().model_dump(mode="json"),
                "session": self.session,
                "awaiting": awaiting,
            }
        )
        try:
            while True:
                frame = await self.ws.receive()
                if frame["type"] == "websocket.disconnect":
                    break
                text = frame.get("text") or ""
                try:
                    msg = json.loads(text)
                except (ValueError, RecursionError):  # RecursionError: nested thousands deep
                    msg = None
                if not isinstance(msg, dict):
                    await self.send(
                        {
                            "type": "error",
                            "id": None,
                            "status": 400,
                            "message": "Messages are JSON objects with a 'type' (chat or frame).",
                        }
                    )
                    continue
                refusal = self.admit(msg, len(text))
                if refusal is not None:
                    await self.send(
                        {"type": "error", "id": msg.get("id"), "status": refusal.http_status, "message": str(refusal)}
                    )
                    continue
                task = asyncio.create_task(self.handle(msg, len(text)))
                self.tasks.add(task)
                task.add_done_callback(self.tasks.discard)
        except WebSocketDisconnect:
            pass
        finally:
            for task in list(self.tasks):
                task.cancel()

    def admit(self, msg: dict[str, Any], size: int) -> BusyError | None:
        """Take a message on (counting it as in flight or waiting), or say why not."""
        if msg.get("type") == "frame":
            if self.frame_in_flight:
                return BusyError("A live frame is being recognised; send the next one after its answer.")
            self.frame_in_flight = True
        elif msg.get("type") == "chat":
            if self.chats_waiting >= MAX_CHATS_WAITING or (
                self.chats_waiting and self.chat_bytes_waiting + size > self.max_chat_bytes
            ):
                return BusyError(
                    "Too many utterances are waiting for an answer; send this one again "
                    "when the answers before have come."
                )
            self.chats_waiting += 1
            self.chat_bytes_waiting += size
        return None

    async def handle(self, msg: dict[str, Any], size: int = 0) -> None:
        mid = msg.get("id")
        try:
            if msg.get("type") == "frame":
                try:
                    await self.frame(mid, msg)
                finally:
                    self.frame_in_flight = False
            elif msg.get("type") == "chat":
                try:
                    async with self.chat_lock:
                        await self.chat(mid, msg)
                finally:
                    self.chats_waiting -= 1
                    self.chat_bytes_waiting -= size
            else:
                await self.send(
                    {
                        "type": "error",
                        "id": mid,
                        "status": 400,
                        "message": "Unknown message type; use 'chat' or 'frame'.",
                    }
                )
        except FastvgError as exc:
            await self.send_quietly(
                {"type": "error", "id": mid, "status": exc.http_status, "message": public_message(exc)}
            )
        except (WebSocketDisconnect, RuntimeError):
            pass
        except Exception as exc:  # a bug: tell the page instead of leaving it waiting
            log.exception("WebSocket message failed")
            await self.send_quietly(
                {
                    "type": "error",
                    "id": mid,
                    "status": 500,
                    "message": f"The server failed ({type(exc).__name__}); see its log.",
                }
            )

    async def send_quietly(self, message: dict[str, Any]) -> None:
        """Send unless the socket has gone."""
        try:
            await self.send(message)
        except (WebSocketDisconnect, RuntimeError):
            pass

    def stream(self, msg: dict[str, Any]) -> str | None:
        """The agent's stream key of a message's image: this socket's session when the page says it is a frame
        of its live camera, else None (a picture shown, one frame)."""
        return f"page:{self.session}" if msg.get("live") is True else None

    async def frame(self, mid: object, msg: dict[str, Any]) -> None:
        service, image, from_camera = self.service, msg.get("image", ""), msg.get("camera") == "server"

        def answer() -> dict[str, Any]:
            if from_camera:
                return service.recognise_camera().model_dump(mode="json")
            return service.recognise_image(
                data_url_bytes(image, service.settings.max_image_bytes), name="the frame", stream=self.stream(msg)
            ).model_dump(mode="json")

        await self.send({"type": "predictions", "id": mid, **await run_in_threadpool(answer)})

    async def chat(self, mid: object, msg: dict[str, Any]) -> None:
        service = self.service
        teach = msg.get("teach")
        text = service.teach_utterance(str(teach)) if teach is not None else str(msg.get("text", ""))
        text = text[:MAX_TEXT_CHARS]
        image = msg.get("image")
        from_camera = msg.get("camera") == "server"

        def answer() -> dict[str, Any]:
            pointing = pointing_fields(msg.get("x"), msg.get("y"), msg.get("box"))
            data = data_url_bytes(image, service.settings.max_image_bytes) if image else None
            return service.chat(
                text,
                data,
                camera=from_camera,
                name="the frame",
                pointing=pointing,
                session=self.session,
                stream=self.stream(msg),
            ).model_dump(mode="json")

        reply = await run_in_threadpool(answer)
        await self.send({"type": "reply", "id": mid, "utterance": text, "reply": reply})


@router.websocket("/api/ws")
async def socket(ws: WebSocket, service: Service) -> None:
    await LiveSession(ws, service).run()
