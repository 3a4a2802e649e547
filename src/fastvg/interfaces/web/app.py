"""The web interface: an HTTP + WebSocket API over one Agent, and the page that uses it.

``create_app(agent)`` returns a FastAPI application (OpenAPI docs at /docs).
Mutations (teaching, chat, forgetting, renaming, removing, importing) are
serialised by one lock; recognition runs concurrently with them. Uploads are
multipart/form-data with the image in a field named ``image``; every image is
decoded and validated by fastvg.vision.preprocess; nothing the client sends
becomes a file path. Errors are JSON ``{"error": kind, "message": text}``.
"""
from __future__ import annotations

import asyncio
import base64
import binascii
import hmac
import ipaddress
import json
import logging
import threading
from collections.abc import Awaitable, Callable
from dataclasses import dataclass
from importlib import resources
from typing import Annotated, Any
from urllib.parse import parse_qs, urlsplit

import numpy as np
from fastapi import Body, FastAPI, File, Form, Request, UploadFile, WebSocket, WebSocketDisconnect
from fastapi.exceptions import RequestValidationError
from fastapi.responses import JSONResponse, Response
from starlette.concurrency import run_in_threadpool
from starlette.exceptions import HTTPException as StarletteHTTPException

from fastvg import __version__
from fastvg.agent import Agent
from fastvg.dialogue.intents import needs_frame, parse
from fastvg.dialogue.policy import guess_text, tier_of, with_article
from fastvg.errors import FastvgError, InvalidImageError, InvalidLabelError, MemoryInUseError
from fastvg.interfaces.web import DEFAULT_MAX_ARCHIVE_BYTES, DEFAULT_MAX_IMAGE_BYTES
from fastvg.interfaces.web.archive import ArchiveError, export_zip, read_imagefolder_zip
from fastvg.interfaces.web.session import Sessions, Trash, at_risk
from fastvg.memory.labels import normalise_label, spoken_label
from fastvg.memory.store import Example
from fastvg.vision.frames import OpenCVCamera
from fastvg.vision.preprocess import decode_image, encode_png

log = logging.getLogger(__name__)

#: Room for the multipart framing and the other form fields around an upload.
FORM_OVERHEAD_BYTES = 64 * 1024
#: Name of the cookie that carries the access token once the page was opened with ?token=.
TOKEN_COOKIE = "fastvg_token"
#: Hosts a server bound to a loopback address answers to (others are refused: DNS rebinding).
LOOPBACK_NAMES = ("127.0.0.1", "localhost", "::1")

STATIC_FILES = {"app.js": "text/javascript; charset=utf-8", "style.css": "text/css; charset=utf-8"}
#: Removals of up to this many examples can be undone from the page (their pixels are kept until then).
MAX_UNDOABLE = 2000


class ApiError(StarletteHTTPException):
    """An HTTP error with a message a person can act on; ``kind`` is a short machine-readable name."""

    def __init__(self, status_code: int, message: str, kind: str = "bad_request") -> None:
        super().__init__(status_code=status_code, detail=message)
        self.kind = kind


@dataclass(frozen=True)
class WebSettings:
    """How the server guards itself.

    token: required on every request when set (header ``Authorization: Bearer T`` or
    ``X-Fastvg-Token``, query ``?token=T`` or the cookie the page gets).
    loopback_only: refuse requests whose Host is not a loopback name (a server bound to 127.0.0.1).
    """

    token: str | None = None
    loopback_only: bool = True
    max_image_bytes: int = DEFAULT_MAX_IMAGE_BYTES
    max_archive_bytes: int = DEFAULT_MAX_ARCHIVE_BYTES


def is_loopback(host: str) -> bool:
    """Whether a bind address only accepts connections from this machine."""
    if host == "localhost":
        return True
    try:
        return ipaddress.ip_address(host.strip("[]")).is_loopback
    except ValueError:
        return False


# ---------------------------------------------------------------- the guard (auth, origin, size)
def _header(scope: dict[str, Any], name: bytes) -> str | None:
    for key, value in scope.get("headers", ()):
        if key == name:
            return value.decode("latin-1")
    return None


def _cookie(scope: dict[str, Any], name: str) -> str | None:
    raw = _header(scope, b"cookie") or ""
    for part in raw.split(";"):
        key, _, value = part.strip().partition("=")
        if key == name:
            return value
    return None


def _hostname(netloc: str) -> str:
    try:
        return (urlsplit(f"//{netloc}").hostname or "").lower()
    except ValueError:  # a malformed Host, e.g. "[::1"
        return ""


def _netloc(url: str) -> str:
    try:
        return urlsplit(url).netloc.lower()
    except ValueError:
        return ""


class Guard:
    """ASGI middleware: Host and Origin checks, the access token, and the upload size limit.

    The size limit is enforced from Content-Length before anything is read, and
    while a body without one (chunked) is streamed in, so a huge upload is cut
    off early instead of being read whole.
    """

    def __init__(self, app: Callable[..., Awaitable[None]], settings: WebSettings) -> None:
        self.app = app
        self.settings = settings

    def _limit(self, path: str) -> int:
        top = self.settings.max_archive_bytes if path == "/api/import" else self.settings.max_image_bytes
        return top + FORM_OVERHEAD_BYTES

    def _refusal(self, scope: dict[str, Any]) -> tuple[int, str, str] | None:
        host = _header(scope, b"host") or ""
        if self.settings.loopback_only and _hostname(host) not in LOOPBACK_NAMES:
            return (403, "wrong_host", "This server answers only on this machine: open http://127.0.0.1:PORT/ "
                                       "(start it with --host 0.0.0.0 to reach it from elsewhere).")
        origin = _header(scope, b"origin")
        if origin and origin != "null" and _netloc(origin) != host.lower():
            return (403, "cross_origin", f"Requests from the page {origin} are refused; "
                                         "use the page this server serves.")
        token = self.settings.token
        if token:
            auth = _header(scope, b"authorization") or ""
            given = [auth[7:].strip() if auth.lower().startswith("bearer ") else None,
                     _header(scope, b"x-fastvg-token"), _cookie(scope, TOKEN_COOKIE),
                     *parse_qs(scope.get("query_string", b"").decode("latin-1")).get("token", [])]
            if not any(g and hmac.compare_digest(g.encode(), token.encode()) for g in given):
                return (401, "token_required",
                        "This server needs its access token: open the address `fastvg serve` printed "
                        "(it ends in ?token=...), or send the header 'Authorization: Bearer TOKEN'.")
        return None

    async def __call__(self, scope: dict[str, Any], receive: Callable[..., Awaitable[dict[str, Any]]],
                       send: Callable[[dict[str, Any]], Awaitable[None]]) -> None:
        if scope["type"] not in ("http", "websocket"):
            await self.app(scope, receive, send)
            return
        refusal = self._refusal(scope)
        if refusal is not None:
            status, kind, message = refusal
            if scope["type"] == "websocket":
                await send({"type": "websocket.close", "code": 1008, "reason": message[:120]})
                return
            await _send_json(send, status, {"error": kind, "message": message})
            return
        if scope["type"] == "websocket":
            await self.app(scope, receive, send)
            return
        limit = self._limit(scope["path"])
        length = _header(scope, b"content-length")
        too_big = (f"The upload is larger than the limit of {_mib(limit - FORM_OVERHEAD_BYTES)}; "
                   "send a smaller image (a camera frame is well under it), or restart the server "
                   "with a larger --max-upload-mb.")
        if length is not None and length.isdigit() and int(length) > limit:
            await _send_json(send, 413, {"error": "too_large", "message": too_big},
                             extra=[(b"connection", b"close")])
            return
        received = 0

        async def counted() -> dict[str, Any]:
            nonlocal received
            message = await receive()
            if message["type"] == "http.request":
                received += len(message.get("body", b""))
                if received > limit:
                    raise ApiError(413, too_big, "too_large")
            return message

        token_in_query = bool(self.settings.token) and "token" in parse_qs(
            scope.get("query_string", b"").decode("latin-1"))

        async def sending(message: dict[str, Any]) -> None:
            if token_in_query and message["type"] == "http.response.start":
                cookie = f"{TOKEN_COOKIE}={self.settings.token}; Path=/; HttpOnly; SameSite=Strict"
                message = {**message, "headers": [*message.get("headers", []), (b"set-cookie", cookie.encode())]}
            await send(message)

        await self.app(scope, counted, sending)


def _mib(n: int) -> str:
    return f"{n / 2 ** 20:.0f} MiB"


async def _send_json(send: Callable[[dict[str, Any]], Awaitable[None]], status: int, body: dict[str, Any],
                     extra: list[tuple[bytes, bytes]] | None = None) -> None:
    data = json.dumps(body).encode()
    headers = [(b"content-type", b"application/json"), (b"content-length", str(len(data)).encode()),
               *(extra or [])]
    await send({"type": "http.response.start", "status": status, "headers": headers})
    await send({"type": "http.response.body", "body": data})


# ---------------------------------------------------------------- a camera on the server's machine
class ServerCamera:
    """A frame source on the server's machine (a robot's camera), offered to the page next to the browser's.

    A live camera (OpenCV) is read continuously in a thread, so the frame handed out
    is the newest. A replayed folder or a still image shows one frame until an
    utterance takes it (teaching or asking about it); the next frame is read after
    that, so the page shows the frame the next utterance will be about. The owner of
    the source closes it.
    """

    def __init__(self, source: Any) -> None:
        self.source = source
        self.description = str(getattr(source, "description", "server camera"))
        self.live = isinstance(source, OpenCVCamera)
        self._lock = threading.Lock()
        self._latest: np.ndarray | None = None
        self._taken = False
        self._stop = threading.Event()
        self._thread: threading.Thread | None = None
        if self.live:
            self._thread = threading.Thread(target=self._pump, name="fastvg-web-camera", daemon=True)
            self._thread.start()

    def _pump(self) -> None:
        while not self._stop.is_set():
            frame = self.source.read()
            if frame is None:
                self._stop.wait(0.05)
                continue
            with self._lock:
                self._latest = frame

    def frame(self) -> np.ndarray | None:
        """The frame in front of the camera now (None when it has given none)."""
        with self._lock:
            if not self.live and (self._taken or self._latest is None):
                frame = self.source.read()
                if frame is not None:
                    self._latest, self._taken = frame, False
            return self._latest

    def take(self) -> np.ndarray | None:
        """The frame an utterance is about: the one in front of the camera; a replayed source moves on after it."""
        frame = self.frame()
        with self._lock:
            self._taken = True
        return frame

    def close(self) -> None:
        """Stop reading (the source itself stays open)."""
        self._stop.set()
        if self._thread is not None:
            self._thread.join(timeout=5)


# ---------------------------------------------------------------- the service behind the routes
class WebAgent:
    """The one Agent of a server with the lock that serialises its mutations, and JSON views of it."""

    def __init__(self, agent: Agent, settings: WebSettings, camera: ServerCamera | None = None) -> None:
        self.agent = agent
        self.settings = settings
        self.camera = camera
        self.lock = threading.Lock()
        self.sessions = Sessions()
        self.trash = Trash()

    @property
    def threshold(self) -> int:
        return self.agent.settings.dialogue.learn_threshold

    def example_json(self, ex: Example) -> dict[str, Any]:
        """An example as the API shows it, with the URL of its image."""
        return {**ex.as_dict(), "image_url": f"/api/examples/{ex.id}/image"}

    def labels_json(self) -> dict[str, Any]:
        with self.lock:
            counts = self.agent.memory.labels()
            firsts = {lbl: self.agent.memory.examples(lbl)[0] for lbl in counts}
        return {"labels": [{"label": lbl, "name": spoken_label(lbl), "count": n, "learned": n >= self.threshold,
                            "thumbnail": f"/api/examples/{firsts[lbl].id}/image"} for lbl, n in counts.items()],
                "threshold": self.threshold}

    def status_json(self) -> dict[str, Any]:
        return {"version": __version__, "encoder": self.agent.encoder.name, "head": self.agent.settings.head,
                "threshold": self.threshold, "labels": len(self.agent.memory.labels()),
                "max_image_bytes": self.settings.max_image_bytes, "tiers": self.tier_bounds(),
                "camera": self.camera.description if self.camera else None}

    def camera_frame(self, take: bool = False) -> np.ndarray:
        """The server camera's frame (take: for an utterance); ApiError when there is none."""
        if self.camera is None:
            raise ApiError(404, "This server has no camera of its own; start it with --camera 0 (or another "
                                "source), or send the image with the request.", "no_camera")
        frame = self.camera.take() if take else self.camera.frame()
        if frame is None:
            raise ApiError(503, f"The server camera {self.camera.description} gives no frame; check that it "
                                "is connected, or send the image with the request.", "camera_empty")
        return frame

    def tier_bounds(self) -> dict[str, float]:
        """Lower bounds of the dialogue's confidence tiers (the page words its live guesses by them)."""
        d = self.agent.settings.dialogue
        return {"sure": d.sure, "likely": d.likely, "unsure": d.unsure}

    def recognise(self, frame: np.ndarray) -> dict[str, Any]:
        """Scores best first with their tiers; text: the best guess in the chat's words (absent: nothing learned)."""
        d = self.agent.settings.dialogue
        preds = [{"label": p.label, "score": p.score, "tier": tier_of(p.score, d)} for p in self.agent.recognise(frame)]
        return {"predictions": preds, "text": guess_text(preds[0]["tier"], preds[0]["label"])} if preds else \
            {"predictions": preds}

    def chat(self, text: str, frame: np.ndarray | None, session: str | None = None) -> dict[str, Any]:
        """One utterance in a session's dialogue (None: the agent's own), with an undo token when it removed
        examples ("forget X", "undo", "forget everything") and what the reply waits for (awaiting)."""
        if not text.strip():
            raise ApiError(422, "Say something: the field 'text' is empty (try \"What is this?\").", "empty_text")
        conv = self.sessions.get(session) if session and Sessions.valid(session) else self.agent.conversation
        with self.lock:
            risky = at_risk(self.agent, parse(text), conv)
            copies = self.agent.removed_copies(risky) if 0 < len(risky) <= MAX_UNDOABLE else []
            reply = self.agent.respond(text, frame, source="web", conversation=conv)
            if "store" in reply.actions:
                self.trash.clear()
            undo = None
            if copies and {"forget", "forget_all", "undo"} & set(reply.actions):
                undo = self.trash.keep(reply.intent, copies)
            awaiting = conv.state.awaiting
        out = reply.as_dict()
        if reply.example is not None:
            out["example"] = self.example_json(reply.example)
        out["awaiting"] = awaiting
        out["undo"] = undo
        return out

    def restore(self, token: str) -> dict[str, Any]:
        """Put back what a removal with this undo token removed."""
        with self.lock:
            entry = self.trash.take(token)
            if entry is None:
                raise ApiError(410, "That can no longer be undone: removed examples are kept only until the next "
                                    "example is stored.", "undo_expired")
            what, removed = entry
            stored = self.agent.restore(removed)
            labels = self.agent.memory.labels()
        return {"restored": len(stored), "what": what, "labels": sorted({e.label for e in stored}),
                "counts": labels}

    def learn(self, label: str, frame: np.ndarray) -> dict[str, Any]:
        name = normalise_label(label)
        with self.lock:
            reply = self.agent.learn(name, frame, source="web")
            count = self.agent.memory.count(name)
            if reply.example is not None:
                self.trash.clear()
        if reply.example is None:
            raise ApiError(400, reply.text, "not_stored")
        return {"example": self.example_json(reply.example), "label": name, "count": count,
                "learned": count >= self.threshold, "text": reply.text, "actions": list(reply.actions)}

    def examples(self, label: str) -> dict[str, Any]:
        name = normalise_label(label)
        with self.lock:
            exs = self.agent.memory.examples(name)
        if not exs:
            raise self._no_label(name)
        return {"label": name, "count": len(exs), "examples": [self.example_json(e) for e in exs]}

    def image(self, example_id: int) -> bytes:
        with self.lock:
            ex = self.agent.memory.get(example_id)
            if ex is None:
                raise ApiError(404, f"There is no example {example_id}; GET /api/labels/LABEL/examples "
                                    "lists the examples of a label.", "no_example")
            return self.agent.memory.image_path(ex).read_bytes()

    def remove_example(self, example_id: int) -> dict[str, Any]:
        with self.lock:
            ex = self.agent.memory.get(example_id)
            if ex is None:
                raise ApiError(404, f"There is no example {example_id}; it may have been removed already.",
                               "no_example")
            copies = self.agent.removed_copies([ex])
            self.agent.remove_example(example_id)
            count = self.agent.memory.count(ex.label)
            undo = self.trash.keep("remove", copies)
        return {"removed": self.example_json(ex), "label": ex.label, "count": count,
                "learned": count >= self.threshold, "undo": undo}

    def forget(self, label: str) -> dict[str, Any]:
        name = normalise_label(label)
        with self.lock:
            exs = self.agent.memory.examples(name)
            copies = self.agent.removed_copies(exs) if len(exs) <= MAX_UNDOABLE else []
            n = self.agent.forget(name)
            undo = self.trash.keep("forget", copies) if n else None
        if n == 0:
            raise self._no_label(name)
        return {"label": name, "removed": n, "undo": undo}

    def rename(self, label: str, new: str) -> dict[str, Any]:
        old, name = normalise_label(label), normalise_label(new)
        with self.lock:
            if self.agent.memory.count(old) == 0:
                raise self._no_label(old)
            moved = self.agent.rename(old, name)
            count = self.agent.memory.count(name)
        return {"label": name, "renamed_from": old, "moved": moved, "count": count,
                "learned": count >= self.threshold}

    def export(self) -> bytes:
        with self.lock:
            return export_zip(self.agent.memory)

    def import_archive(self, data: bytes) -> dict[str, Any]:
        contents = read_imagefolder_zip(data)
        agent = self.agent
        with self.lock:
            added, skipped = agent.import_frames(
                ((label, frame, f"web-import:{member}") for label, frame, member in contents.images),
                total=len(contents.images), desc="importing archive")
            labels = agent.memory.labels()
        return {"added": added, "skipped_duplicates": skipped, "refused": contents.refused, "labels": labels}

    def _no_label(self, name: str) -> ApiError:
        return ApiError(404, f"There is no label {name!r}; GET /api/labels lists the labels.", "no_label")


def _read_upload(upload: UploadFile, limit: int, what: str = "image") -> bytes:
    data = upload.file.read(limit + 1)
    if len(data) > limit:
        raise ApiError(413, f"The {what} is larger than the limit of {_mib(limit)}; send a smaller one.",
                       "too_large")
    return data


def decode_data_url(value: str, limit: int) -> np.ndarray:
    """A frame from a ``data:image/...;base64,...`` URL (or bare base64), as the page sends over the WebSocket."""
    if not isinstance(value, str) or not value:
        raise InvalidImageError("The message has no image; the page sends the frame as a data URL.")
    _, sep, payload = value.partition(",")
    payload = payload if sep else value
    if len(payload) * 3 // 4 > limit:
        raise ApiError(413, f"The frame is larger than the limit of {_mib(limit)}.", "too_large")
    try:
        data = base64.b64decode(payload, validate=True)
    except (binascii.Error, ValueError):
        raise InvalidImageError("The frame is not valid base64; send a data URL from canvas.toDataURL().") from None
    return decode_image(data, name="the frame")


def _validation_message(exc: RequestValidationError) -> str:
    parts = []
    for err in exc.errors():
        loc = [str(x) for x in err.get("loc", ()) if x not in ("body", "query", "path")]
        field = ".".join(loc) or "request"
        if err.get("type") == "missing":
            if field == "image":
                parts.append("The form field 'image' is missing: send the picture as multipart/form-data "
                             "with the file in a field named 'image'.")
            else:
                parts.append(f"The field '{field}' is missing; add it to the form.")
        else:
            parts.append(f"The field '{field}' is not valid: {err.get('msg', 'wrong value')}.")
    return " ".join(parts) or "The request is not valid."


def _static(name: str) -> bytes:
    return resources.files("fastvg.interfaces.web").joinpath("static", name).read_bytes()


# ---------------------------------------------------------------- the application
DOCS_ASSETS = "/docs-assets"


def add_offline_docs(app: FastAPI) -> None:
    """Serve the OpenAPI docs page at /docs from Swagger UI files installed with fastvg, not from a CDN:
    fastvg runs on machines without internet.

    The files come from the fastapi-swagger package (Swagger UI 5): FastAPI writes OpenAPI 3.1, which the
    Swagger UI 4 of the swagger-ui-bundle package refuses to render ("does not specify a valid version
    field"; tests/test_web_browser.py::test_api_docs_page_renders_offline).
    """
    from fastapi.openapi.docs import get_swagger_ui_html
    from fastapi.staticfiles import StaticFiles

    assets = str(resources.files("fastapi_swagger.resources"))
    app.mount(DOCS_ASSETS, StaticFiles(directory=assets), name="docs-assets")

    @app.get("/docs", include_in_schema=False)
    async def docs() -> Response:
        return get_swagger_ui_html(openapi_url=app.openapi_url or "/openapi.json", title="fastvg API",
                                   swagger_js_url=f"{DOCS_ASSETS}/swagger-ui-bundle.js",
                                   swagger_css_url=f"{DOCS_ASSETS}/swagger-ui.css",
                                   swagger_favicon_url=f"{DOCS_ASSETS}/favicon-32x32.png")


def create_app(agent: Agent, settings: WebSettings | None = None, camera: Any = None) -> FastAPI:
    """The FastAPI application serving the page and the API over one agent.

    camera: an optional frame source on the server's machine (see ServerCamera), offered to the page.
    """
    settings = settings or WebSettings()
    web = WebAgent(agent, settings, ServerCamera(camera) if camera is not None else None)
    app = FastAPI(title="fastvg", version=__version__, docs_url=None, redoc_url=None,
                  description="Teach a camera-equipped agent the names of objects by showing them. "
                              "Uploads are multipart/form-data with the image in a field named `image`.")
    add_offline_docs(app)
    app.state.web = web
    app.add_middleware(Guard, settings=settings)
    limit = settings.max_image_bytes

    @app.exception_handler(StarletteHTTPException)
    async def http_error(_: Request, exc: StarletteHTTPException) -> JSONResponse:
        kind = getattr(exc, "kind", None) or {404: "not_found", 405: "method_not_allowed"}.get(
            exc.status_code, "error")
        message = str(exc.detail)
        if exc.status_code == 404 and kind == "not_found":
            message = "There is no such page or API route; the routes are listed at /docs."
        return JSONResponse({"error": kind, "message": message}, status_code=exc.status_code,
                            headers=getattr(exc, "headers", None))

    @app.exception_handler(RequestValidationError)
    async def validation_error(_: Request, exc: RequestValidationError) -> JSONResponse:
        return JSONResponse({"error": "invalid_request", "message": _validation_message(exc)}, status_code=422)

    @app.exception_handler(FastvgError)
    async def fastvg_error(_: Request, exc: FastvgError) -> JSONResponse:
        status, kind = 400, "error"
        if isinstance(exc, InvalidImageError):
            kind = "invalid_image"
        elif isinstance(exc, InvalidLabelError):
            kind = "invalid_label"
        elif isinstance(exc, ArchiveError):
            kind = "invalid_archive"
        elif isinstance(exc, MemoryInUseError):
            status, kind = 409, "memory_in_use"
        return JSONResponse({"error": kind, "message": str(exc)}, status_code=status)

    @app.exception_handler(Exception)
    async def server_error(_: Request, exc: Exception) -> JSONResponse:
        log.exception("request failed")
        return JSONResponse({"error": "server_error",
                             "message": f"The server failed ({type(exc).__name__}); see its log."}, status_code=500)

    # -- the page
    @app.get("/", include_in_schema=False)
    def page() -> Response:
        return Response(_static("index.html"), media_type="text/html; charset=utf-8",
                        headers={"cache-control": "no-store"})

    @app.get("/static/{name}", include_in_schema=False)
    def static(name: str) -> Response:
        if name not in STATIC_FILES:
            raise ApiError(404, f"There is no static file {name!r}.", "not_found_static")
        return Response(_static(name), media_type=STATIC_FILES[name], headers={"cache-control": "no-store"})

    # -- the API
    @app.get("/api/status", summary="Version, encoder, head and how many labels the agent knows")
    def status() -> dict[str, Any]:
        return web.status_json()

    @app.post("/api/recognise", summary="Scores of every learned label for an image, best first")
    def recognise(image: Annotated[UploadFile, File(description="the image (PNG, JPEG, ...)")]) -> dict[str, Any]:
        return web.recognise(decode_image(_read_upload(image, limit), name="the uploaded image"))

    @app.post("/api/examples", status_code=201, summary="Store an image under a label (as \"This is a/an X.\")")
    def add_example(image: Annotated[UploadFile, File(description="the image (PNG, JPEG, ...)")],
                    label: Annotated[str, Form(max_length=200)]) -> dict[str, Any]:
        frame = decode_image(_read_upload(image, limit), name="the uploaded image")
        return web.learn(label, frame)

    @app.get("/api/labels", summary="Known labels with their number of examples and whether they are learned")
    def labels() -> dict[str, Any]:
        return web.labels_json()

    @app.get("/api/labels/{label}/examples", summary="Every stored example of a label")
    def label_examples(label: str) -> dict[str, Any]:
        return web.examples(label)

    @app.patch("/api/labels/{label}", summary="Rename a label (merging into the new name if it exists)")
    def rename_label(label: str, new: Annotated[str, Body(embed=True, alias="label", max_length=200)]
                     ) -> dict[str, Any]:
        return web.rename(label, new)

    @app.delete("/api/labels/{label}", summary="Forget every example of a label")
    def forget_label(label: str) -> dict[str, Any]:
        return web.forget(label)

    @app.get("/api/examples/{example_id}/image", summary="The stored PNG of one example",
             response_class=Response)
    def example_image(example_id: int) -> Response:
        return Response(web.image(example_id), media_type="image/png",
                        headers={"cache-control": "private, max-age=3600"})

    @app.delete("/api/examples/{example_id}", summary="Remove one stored example")
    def remove_example(example_id: int) -> dict[str, Any]:
        return web.remove_example(example_id)

    @app.post("/api/chat", summary="One utterance of the tutor dialogue, about the image sent with it")
    def chat(text: Annotated[str, Form(max_length=2000)],
             image: Annotated[UploadFile | None, File(description="the frame the utterance is about")] = None,
             camera: Annotated[bool, Form(description="use the server's camera (fastvg serve --camera)")] = False,
             session: Annotated[str | None, Form(description="whose dialogue: a session id (8-64 of A-Z a-z 0-9 _ -); "
                                                             "none: the server's own")] = None
             ) -> dict[str, Any]:
        frame = None
        if image is not None:
            frame = decode_image(_read_upload(image, limit), name="the uploaded image")
        elif camera and needs_frame(text):
            frame = web.camera_frame(take=True)
        return web.chat(text, frame, session)

    @app.get("/api/camera/frame", summary="The frame the server's camera sees now (PNG)", response_class=Response)
    def camera_frame() -> Response:
        return Response(encode_png(web.camera_frame()), media_type="image/png",
                        headers={"cache-control": "no-store"})

    @app.get("/api/export", summary="The memory as a zip: <label>/<id>.png plus manifest.json",
             response_class=Response)
    def export() -> Response:
        return Response(web.export(), media_type="application/zip",
                        headers={"content-disposition": 'attachment; filename="fastvg-memory.zip"'})

    @app.post("/api/import", summary="Add the images of an ImageFolder zip (what /api/export writes)")
    def import_archive(archive: Annotated[UploadFile, File(description="a zip of <label>/<image> files")]
                       ) -> dict[str, Any]:
        return web.import_archive(_read_upload(archive, settings.max_archive_bytes, "archive"))

    from fastvg.interfaces.web.routes.model import model_router
    from fastvg.interfaces.web.routes.session import session_router

    app.include_router(session_router(web))
    app.include_router(model_router(web))

    @app.websocket("/api/ws")
    async def socket(ws: WebSocket) -> None:
        await LiveSession(ws, web).run()

    return app


class LiveSession:
    """One WebSocket: chat messages answered in order, live frames answered as they come.

    Client -> server (JSON): ``{"type": "chat", "id": n, "text": "...", "image": DATA_URL}``
    (or ``"teach": LABEL`` instead of text, for the "This is a ..." button),
    ``{"type": "frame", "id": n, "image": DATA_URL}``; ``"camera": "server"`` instead of an
    image uses the server's camera.
    Server -> client: ``{"type": "reply", "id": n, "utterance": "...", "reply": {...}}``,
    ``{"type": "predictions", "id": n, "predictions": [...]}``,
    ``{"type": "error", "id": n, "status": 400, "message": "..."}``.
    """

    def __init__(self, ws: WebSocket, web: WebAgent) -> None:
        self.ws = ws
        self.web = web
        self.send_lock = asyncio.Lock()
        self.chat_lock = asyncio.Lock()
        self.tasks: set[asyncio.Task[None]] = set()

    async def send(self, message: dict[str, Any]) -> None:
        async with self.send_lock:
            await self.ws.send_json(message)

    async def run(self) -> None:
        asked = self.ws.query_params.get("session")
        self.session = asked if Sessions.valid(asked) else Sessions.new_id()
        await self.ws.accept()
        await self.send({"type": "hello", **self.web.status_json(), "session": self.session})
        try:
            while True:
                frame = await self.ws.receive()
                if frame["type"] == "websocket.disconnect":
                    break
                try:
                    msg = json.loads(frame.get("text") or "")
                    if not isinstance(msg, dict):
                        raise ValueError
                except ValueError:
                    await self.send({"type": "error", "id": None, "status": 400,
                                     "message": "Messages are JSON objects with a 'type' (chat or frame)."})
                    continue
                task = asyncio.create_task(self.handle(msg))
                self.tasks.add(task)
                task.add_done_callback(self.tasks.discard)
        except WebSocketDisconnect:
            pass
        finally:
            for task in list(self.tasks):
                task.cancel()

    async def handle(self, msg: dict[str, Any]) -> None:
        mid = msg.get("id")
        try:
            if msg.get("type") == "frame":
                image = msg.get("image", "")
                from_camera = msg.get("camera") == "server"
                out = await run_in_threadpool(lambda: self.web.recognise(
                    self.web.camera_frame() if from_camera else
                    decode_data_url(image, self.web.settings.max_image_bytes)))
                await self.send({"type": "predictions", "id": mid, **out})
            elif msg.get("type") == "chat":
                async with self.chat_lock:
                    await self.chat(mid, msg)
            else:
                await self.send({"type": "error", "id": mid, "status": 400,
                                 "message": "Unknown message type; use 'chat' or 'frame'."})
        except (StarletteHTTPException, FastvgError) as exc:
            status = exc.status_code if isinstance(exc, StarletteHTTPException) else 400
            message = str(exc.detail) if isinstance(exc, StarletteHTTPException) else str(exc)
            try:
                await self.send({"type": "error", "id": mid, "status": status, "message": message})
            except (WebSocketDisconnect, RuntimeError):
                pass
        except (WebSocketDisconnect, RuntimeError):
            pass
        except Exception as exc:  # a bug: tell the page instead of leaving it waiting
            log.exception("WebSocket message failed")
            try:
                await self.send({"type": "error", "id": mid, "status": 500,
                                 "message": f"The server failed ({type(exc).__name__}); see its log."})
            except (WebSocketDisconnect, RuntimeError):
                pass

    async def chat(self, mid: object, msg: dict[str, Any]) -> None:
        teach = msg.get("teach")
        if teach is not None:
            text = f"This is {with_article(normalise_label(str(teach)))}."
        else:
            text = str(msg.get("text", ""))[:2000]
        image = msg.get("image")
        from_camera = msg.get("camera") == "server"

        def answer() -> dict[str, Any]:
            frame = None
            if image:
                frame = decode_data_url(image, self.web.settings.max_image_bytes)
            elif from_camera and needs_frame(text):
                frame = self.web.camera_frame(take=True)
            return self.web.chat(text, frame, self.session)

        reply = await run_in_threadpool(answer)
        await self.send({"type": "reply", "id": mid, "utterance": text, "reply": reply})
