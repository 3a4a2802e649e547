"""`fastvg serve`: the teaching page and the HTTP API on http://127.0.0.1:8000/.

On a loopback address no token is needed (unless --token is given); on any
other address every request needs one: --token T, or one generated here and
printed with the address to open.
"""

from __future__ import annotations

import argparse
import asyncio
import secrets
import socket
import threading
from collections.abc import Iterator
from contextlib import contextmanager, nullcontext
from typing import TYPE_CHECKING

from fastvg.config import Settings, default_memory_dir
from fastvg.errors import FastvgError
from fastvg.interfaces.options import add_memory_option, add_model_options, add_stream_option
from fastvg.interfaces.web import DEFAULT_MAX_ARCHIVE_BYTES, DEFAULT_MAX_IMAGE_BYTES

if TYPE_CHECKING:
    import uvicorn
    from fastapi import FastAPI

    from fastvg.interfaces.web.settings import WebSettings


def register(sub: argparse._SubParsersAction) -> None:
    """Add the `serve` sub-command."""
    p = sub.add_parser(
        "serve",
        help="teach the agent in a browser: webcam page, chat and HTTP API",
        description="Serve the teaching page (webcam view, chat, labels) and the HTTP API "
        "(docs at /docs). Binds 127.0.0.1 unless --host says otherwise; off "
        "loopback every request needs the access token.",
    )
    p.add_argument("--host", default="127.0.0.1", help="address to bind (default 127.0.0.1: this machine only)")
    p.add_argument("--port", type=int, default=8000, help="port (default 8000; 0 picks a free one)")
    p.add_argument(
        "--token",
        default=None,
        help="access token required on every request (default: none on 127.0.0.1, "
        "generated and printed on any other address)",
    )
    p.add_argument(
        "--max-upload-mb",
        type=float,
        default=DEFAULT_MAX_IMAGE_BYTES / 2**20,
        metavar="MB",
        help=f"largest image upload (default {DEFAULT_MAX_IMAGE_BYTES // 2**20})",
    )
    p.add_argument(
        "--max-import-mb",
        type=float,
        default=DEFAULT_MAX_ARCHIVE_BYTES / 2**20,
        metavar="MB",
        help=f"largest memory zip to import (default {DEFAULT_MAX_ARCHIVE_BYTES // 2**20})",
    )
    p.add_argument(
        "--camera",
        default=None,
        metavar="SPEC",
        help="also offer a camera of this machine (a robot's) to the page: an OpenCV device number, "
        "a video file or stream URL, dir:PATH or image:PATH (default: only the browser's cameras)",
    )
    add_memory_option(p)
    add_model_options(p)
    add_stream_option(p)
    p.set_defaults(func=run_serve)


def web_settings(
    host: str,
    token: str | None,
    max_upload_mb: float = DEFAULT_MAX_IMAGE_BYTES / 2**20,
    max_import_mb: float = DEFAULT_MAX_ARCHIVE_BYTES / 2**20,
) -> WebSettings:
    """The guard settings for a bind address: a token is generated off loopback when none is given."""
    from fastvg.interfaces.web.settings import WebSettings, is_loopback

    if max_upload_mb <= 0 or max_import_mb <= 0:
        raise FastvgError("--max-upload-mb and --max-import-mb must be positive.")
    loopback = is_loopback(host)
    if token is not None and not usable_token(token):
        raise FastvgError(
            "--token must be at least 8 visible ASCII characters (letters, digits, punctuation), "
            "with no spaces or control characters, as a header carries it; or leave it out "
            "and one is generated."
        )
    if token is None and not loopback:
        token = secrets.token_urlsafe(18)
    return WebSettings(
        token=token,
        loopback_only=loopback,
        max_image_bytes=int(max_upload_mb * 2**20),
        max_archive_bytes=int(max_import_mb * 2**20),
    )


def usable_token(token: str) -> bool:
    """At least 8 characters, each visible ASCII (``!`` to ``~``): what a header or URL carries back unchanged."""
    return len(token) >= 8 and all("!" <= c <= "~" for c in token)


def bind(host: str, port: int) -> socket.socket:
    """A listening socket on host:port (port 0: a free one); FastvgError with advice when it is taken."""
    family = socket.AF_INET6 if ":" in host else socket.AF_INET
    sock = socket.socket(family, socket.SOCK_STREAM)
    sock.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 1)
    try:
        sock.bind((host, port))
    except OSError as exc:
        sock.close()
        raise FastvgError(
            f"Cannot listen on {host}:{port} ({exc.strerror}); pass another --port "
            "(0 picks a free one) or stop what uses it."
        ) from None
    sock.listen(128)
    sock.set_inheritable(True)
    return sock


def page_url(sock: socket.socket, settings: WebSettings) -> str:
    """The address to open: http://HOST:PORT/ (with ?token=... when one is needed)."""
    host, port = sock.getsockname()[:2]
    if host in ("0.0.0.0", "::"):
        host = socket.gethostname()
    shown = f"[{host}]" if ":" in host else host
    return f"http://{shown}:{port}/" + (f"?token={settings.token}" if settings.token else "")


def uvicorn_config(app: FastAPI, settings: WebSettings) -> uvicorn.Config:
    """uvicorn settings: WebSocket messages may carry one image (base64) and no more, and few wait unread."""
    import uvicorn

    # ws_max_queue: messages read off a socket before the app takes them; each may be one image
    return uvicorn.Config(
        app,
        log_level="warning",
        ws_max_size=settings.max_image_bytes * 4 // 3 + 65536,
        ws_max_queue=2,
        lifespan="off",
        access_log=False,
    )


def run_serve(args: argparse.Namespace) -> int:
    """Open the agent of the memory and serve it until interrupted."""
    import uvicorn

    from fastvg.agent import Agent
    from fastvg.interfaces.web.app import create_app
    from fastvg.vision.frames import open_camera

    settings = web_settings(args.host, args.token, args.max_upload_mb, args.max_import_mb)
    camera = open_camera(args.camera) if args.camera else None
    sock = bind(args.host, args.port)
    memory_dir = args.memory if args.memory is not None else default_memory_dir()
    with (
        sock,
        camera or nullcontext(),
        Agent.open(
            memory_dir, Settings(encoder=args.encoder, head=args.head, stream_fusion=args.stream_fusion)
        ) as agent,
    ):
        app = create_app(agent, settings, camera)
        n = len(agent.known_labels())
        print(
            f"fastvg: serving the memory {memory_dir} ({n} label{'s' if n != 1 else ''}); "
            f"open {page_url(sock, settings)}  (API docs at /docs; Ctrl-C stops)",
            flush=True,
        )
        if settings.token:
            print(f"fastvg: access token: {settings.token}", flush=True)
        try:
            uvicorn.Server(uvicorn_config(app, settings)).run(sockets=[sock])
        finally:
            if app.state.web.camera is not None:
                app.state.web.camera.close()
    return 0


class BackgroundServer:
    """A uvicorn server for an app in a thread (tests, notebooks): ``url``, then ``stop()``."""

    def __init__(self, app: FastAPI, settings: WebSettings, host: str = "127.0.0.1", port: int = 0) -> None:
        import uvicorn

        self.sock = bind(host, port)
        self.url = page_url(self.sock, settings).split("?")[0].rstrip("/")
        self.server = uvicorn.Server(uvicorn_config(app, settings))
        self.thread = threading.Thread(target=self._run, name="fastvg-web", daemon=True)

    def _run(self) -> None:
        asyncio.run(self.server.serve(sockets=[self.sock]))

    def start(self, timeout: float = 30.0) -> BackgroundServer:
        """Start serving; returns once the server accepts connections."""
        self.thread.start()
        waited = 0.0
        while not self.server.started and waited < timeout and self.thread.is_alive():
            threading.Event().wait(0.02)
            waited += 0.02
        if not self.server.started:
            raise FastvgError("The web server did not start; see the log above.")
        return self

    def stop(self) -> None:
        """Stop serving and wait for the thread."""
        self.server.should_exit = True
        self.thread.join(timeout=10)
        self.sock.close()


@contextmanager
def background_server(app: FastAPI, settings: WebSettings, host: str = "127.0.0.1") -> Iterator[BackgroundServer]:
    """``with background_server(app, settings) as srv: httpx.get(srv.url + "/api/labels")``."""
    srv = BackgroundServer(app, settings, host).start()
    try:
        yield srv
    finally:
        srv.stop()
