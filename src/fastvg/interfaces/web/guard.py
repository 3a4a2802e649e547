"""The ASGI guard in front of every route: Host and same-origin checks, the token, size limits, headers.

Cross-site requests. A browser tells the server where a request comes from: ``Sec-Fetch-Site``
(same-origin, same-site, cross-site or none) on every request to http://127.0.0.1, localhost and
https, and ``Origin`` on every request but same-origin GETs, and on every WebSocket handshake;
a page cannot remove or forge either. The guard refuses (403 cross_origin):

- any request whose Origin is not this server's own (``null`` included: a sandboxed iframe or a
  file:// page sends it), or whose Sec-Fetch-Site is same-site or cross-site (another port of this
  machine is same-site), except a top-level navigation to a page (a link from elsewhere opens it);
- an unsafe request (POST, PUT, PATCH, DELETE) or a WebSocket that a browser marks as anything
  but same-origin.

A request with neither header does not come from a web page (every browser of the last years
adds Origin to unsafe requests and WebSockets): curl, httpx and scripts keep working without
one. Off loopback the token is needed as well, and its cookie is SameSite=Strict.
"""

from __future__ import annotations

import hmac
import json
from collections.abc import Awaitable, Callable
from typing import Any
from urllib.parse import parse_qs, urlsplit

from starlette.exceptions import HTTPException as StarletteHTTPException

from fastvg.interfaces.web.settings import WebSettings

Scope = dict[str, Any]
Receive = Callable[[], Awaitable[dict[str, Any]]]
Send = Callable[[dict[str, Any]], Awaitable[None]]
ASGIApp = Callable[[Scope, Receive, Send], Awaitable[None]]

#: Room for the multipart framing and the other form fields around an upload.
FORM_OVERHEAD_BYTES = 64 * 1024
#: Name of the cookie that carries the access token once the page was opened with ?token=.
TOKEN_COOKIE = "fastvg_token"
#: Hosts a server bound to a loopback address answers to (others are refused: DNS rebinding).
LOOPBACK_NAMES = ("127.0.0.1", "localhost", "::1")
#: The route that takes a memory zip (its limit is --max-import-mb, not --max-upload-mb).
ARCHIVE_PATH = "/api/import"
#: Methods that change nothing; the others need same-origin proof from a browser.
SAFE_METHODS = frozenset({"GET", "HEAD", "OPTIONS"})


def content_security_policy(script_hashes: tuple[str, ...] = ()) -> str:
    """The Content-Security-Policy of every answer: only this server's own files, never in a frame.

    script_hashes: ``sha256-...`` sources of inline scripts a page needs (the docs page has one).
    """
    scripts = " ".join(["'self'", *(f"'{h}'" for h in script_hashes)])
    return (
        "default-src 'self'; "
        f"script-src {scripts}; "
        "img-src 'self' data: blob:; "
        "media-src 'self' blob: mediastream:; "
        "connect-src 'self'; "
        "object-src 'none'; base-uri 'none'; form-action 'self'; "
        "frame-ancestors 'none'"
    )


#: Headers added to every HTTP answer (the CSP unless the answer sets its own).
SECURITY_HEADERS = (
    (b"x-frame-options", b"DENY"),
    (b"x-content-type-options", b"nosniff"),
    (b"referrer-policy", b"no-referrer"),
)


class BodyTooLarge(StarletteHTTPException):
    """Raised from inside the body stream when a body without Content-Length passes the limit.

    An HTTP exception (not a domain error) because it is raised while FastAPI parses the body,
    which lets only HTTP exceptions through unchanged.
    """

    kind = "too_large"

    def __init__(self, message: str) -> None:
        super().__init__(status_code=413, detail=message)


def mib(n: int) -> str:
    """A byte count as the messages show it."""
    return f"{n / 2**20:.0f} MiB"


def _header(scope: Scope, name: bytes) -> str | None:
    for key, value in scope.get("headers", ()):
        if key == name:
            return str(value.decode("latin-1"))
    return None


def _cookie(scope: Scope, name: str) -> str | None:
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


def with_security_headers(message: dict[str, Any]) -> dict[str, Any]:
    """An ``http.response.start`` message with the security headers added (others unchanged)."""
    if message["type"] != "http.response.start":
        return message
    headers = list(message.get("headers", []))
    names = {bytes(k).lower() for k, _ in headers}
    headers += [(k, v) for k, v in SECURITY_HEADERS if k not in names]
    if b"content-security-policy" not in names:
        headers.append((b"content-security-policy", content_security_policy().encode()))
    return {**message, "headers": headers}


async def send_json(
    send: Send, status: int, body: dict[str, Any], extra: list[tuple[bytes, bytes]] | None = None
) -> None:
    """Answer an HTTP request with a JSON body from the ASGI layer (before any route runs)."""
    data = json.dumps(body).encode()
    headers = [(b"content-type", b"application/json"), (b"content-length", str(len(data)).encode()), *(extra or [])]
    await send({"type": "http.response.start", "status": status, "headers": headers})
    await send({"type": "http.response.body", "body": data})


class Guard:
    """ASGI middleware: Host and Origin checks, the access token, and the upload size limit.

    The size limit is enforced from Content-Length before anything is read, and
    while a body without one (chunked) is streamed in, so a huge upload is cut
    off early instead of being read whole.
    """

    def __init__(self, app: ASGIApp, settings: WebSettings) -> None:
        self.app = app
        self.settings = settings

    def _limit(self, path: str) -> int:
        top = self.settings.max_archive_bytes if path == ARCHIVE_PATH else self.settings.max_image_bytes
        return top + FORM_OVERHEAD_BYTES

    def _refusal(self, scope: Scope) -> tuple[int, str, str] | None:
        host = _header(scope, b"host") or ""
        if self.settings.loopback_only and _hostname(host) not in LOOPBACK_NAMES:
            return (
                403,
                "wrong_host",
                (
                    "This server answers only on this machine: open http://127.0.0.1:PORT/ "
                    "(start it with --host 0.0.0.0 to reach it from elsewhere)."
                ),
            )
        elsewhere = self._cross_site(scope, host)
        if elsewhere is not None:
            return (
                403,
                "cross_origin",
                (
                    f"Requests from {elsewhere} are refused; "
                    "use the page this server serves, or a client that is not a browser."
                ),
            )
        token = self.settings.token
        if token:
            auth = _header(scope, b"authorization") or ""
            given = [
                auth[7:].strip() if auth.lower().startswith("bearer ") else None,
                _header(scope, b"x-fastvg-token"),
                _cookie(scope, TOKEN_COOKIE),
                *parse_qs(scope.get("query_string", b"").decode("latin-1")).get("token", []),
            ]
            if not any(g and hmac.compare_digest(g.encode(), token.encode()) for g in given):
                return (
                    401,
                    "token_required",
                    (
                        "This server needs its access token: open the address `fastvg serve` printed "
                        "(it ends in ?token=...), or send the header 'Authorization: Bearer TOKEN'."
                    ),
                )
        return None

    @staticmethod
    def _cross_site(scope: Scope, host: str) -> str | None:
        """Where a request comes from when that is not this server's own page (None: same origin, or no browser)."""
        origin = (_header(scope, b"origin") or "").strip()
        if origin == "null":
            return "a page with no origin (Origin: null)"
        if origin and _netloc(origin) != host.lower():
            return f"the page {origin[:100]!r}"
        site = (_header(scope, b"sec-fetch-site") or "").strip().lower()
        if not site or site == "same-origin":
            return None
        safe = scope["type"] == "http" and scope.get("method", "GET") in SAFE_METHODS
        if safe and site == "none":  # typed in, a bookmark
            return None
        mode = (_header(scope, b"sec-fetch-mode") or "").strip().lower()
        dest = (_header(scope, b"sec-fetch-dest") or "").strip().lower()
        if safe and mode == "navigate" and dest == "document":  # a link from elsewhere opens the page
            return None
        return f"a page of another site (Sec-Fetch-Site: {site})"

    async def __call__(self, scope: Scope, receive: Receive, send: Send) -> None:
        if scope["type"] not in ("http", "websocket"):
            await self.app(scope, receive, send)
            return
        if scope["type"] == "http":
            plain_send = send

            async def secured(message: dict[str, Any]) -> None:
                await plain_send(with_security_headers(message))

            send = secured
        refusal = self._refusal(scope)
        if refusal is not None:
            status, kind, message = refusal
            if scope["type"] == "websocket":
                reason = message.encode()[:120].decode("utf-8", "ignore")  # a close reason holds 123 bytes
                await send({"type": "websocket.close", "code": 1008, "reason": reason})
                return
            await send_json(send, status, {"error": kind, "message": message})
            return
        if scope["type"] == "websocket":
            await self.app(scope, receive, send)
            return
        limit = self._limit(scope["path"])
        length = _header(scope, b"content-length")
        too_big = (
            f"The upload is larger than the limit of {mib(limit - FORM_OVERHEAD_BYTES)}; "
            "send a smaller image (a camera frame is well under it), or restart the server "
            "with a larger --max-upload-mb."
        )
        if length is not None and length.isdigit() and int(length) > limit:
            await send_json(send, 413, {"error": "too_large", "message": too_big}, extra=[(b"connection", b"close")])
            return
        received = 0

        async def counted() -> dict[str, Any]:
            nonlocal received
            message = await receive()
            if message["type"] == "http.request":
                received += len(message.get("body", b""))
                if received > limit:
                    raise BodyTooLarge(too_big)
            return message

        token_in_query = bool(self.settings.token) and "token" in parse_qs(
            scope.get("query_string", b"").decode("latin-1")
        )

        async def sending(message: dict[str, Any]) -> None:
            if token_in_query and message["type"] == "http.response.start":
                cookie = f"{TOKEN_COOKIE}={self.settings.token}; Path=/; HttpOnly; SameSite=Strict"
                message = {**message, "headers": [*message.get("headers", []), (b"set-cookie", cookie.encode())]}
            await send(message)

        await self.app(scope, counted, sending)
