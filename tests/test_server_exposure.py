"""What `fastvg serve` lets in: the token off loopback, upload size limits, paths, and the bad-input corpus.

- Bound off loopback, every route (taken from the server's own OpenAPI schema,
  plus the page, static files and the WebSocket) refuses a request without the
  token, or with a wrong one.
- On loopback, a request for another Host (DNS rebinding) or from another
  Origin is refused.
- Oversized bodies are refused before they are read whole: a 2 GB
  Content-Length is answered at once, a chunked stream is cut off early.
- No endpoint reads or writes a path the client chose: path-like labels,
  upload file names, static names and zip members never touch a file outside
  the memory, and nothing outside it is ever served.
- The bad-input corpus through the HTTP API: clear 4xx JSON refusals, no 5xx.
"""

from __future__ import annotations

import io
import json
import re
import socket
import sys
import time
import zipfile
from pathlib import Path

import pytest

sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "benchmarks"))
import robustness

from conftest import sota_path
from fastvg.measure import rss_mb

pytestmark = pytest.mark.skipif(not robustness.server_available(), reason="fastvg serve is not installed")
httpx = pytest.importorskip("httpx")


@pytest.fixture(scope="module")
def launcher(sota, plumbing_env_module):  # the fork server and its children run the colour-histogram encoder
    return robustness.shared_fork_launcher()


@pytest.fixture(scope="module")
def exposed(launcher, tmp_path_factory):
    """A server bound to 0.0.0.0 (so it needs its token), with two labels taught."""
    memory = tmp_path_factory.mktemp("exposed") / "m"
    srv = robustness.start_server(launcher, memory, "--host", "0.0.0.0")
    assert srv.token and len(srv.token) >= 16
    with httpx.Client(base_url=srv.url, headers=srv.headers(), timeout=120) as http:
        for lbl in ("apple", "banana"):
            r = http.post(
                "/api/examples",
                data={"label": lbl},
                files={"image": ("x.png", sota_path(lbl, 0).read_bytes(), "image/png")},
            )
            assert r.status_code == 201, r.text
    yield srv
    srv.stop()


def _png() -> bytes:
    return sota_path("cup", 0).read_bytes()


def _requests(paths: dict) -> list[tuple[str, str, dict]]:
    """One request per (method, route) of the OpenAPI schema, with path parameters filled in."""
    out = []
    for route, methods in paths.items():
        url = re.sub(r"\{label\}", "apple", route)
        url = re.sub(r"\{example_id\}", "1", url)
        url = re.sub(r"\{[^}]+\}", "x", url)
        for method in methods:
            kw: dict = {}
            if method in ("post", "put", "patch"):
                kw = {"files": {"image": ("x.png", _png(), "image/png")}, "data": {"label": "cup", "text": "hi"}}
                if route.endswith("/import"):
                    kw = {"files": {"archive": ("x.zip", b"PK\x05\x06" + bytes(18), "application/zip")}}
                if method == "patch":
                    kw = {"json": {"label": "apple"}}
            out.append((method.upper(), url, kw))
    return out


def test_every_route_needs_the_token_off_loopback(exposed):
    with (
        httpx.Client(base_url=exposed.url, timeout=60) as anon,
        httpx.Client(base_url=exposed.url, headers=exposed.headers(), timeout=60) as auth,
    ):
        paths = auth.get("/openapi.json").json()["paths"]
        assert {"/api/recognise", "/api/examples", "/api/labels", "/api/chat"} <= set(paths)
        requests = _requests(paths) + [
            ("GET", "/", {}),
            ("GET", "/static/app.js", {}),
            ("GET", "/docs", {}),
            ("GET", "/openapi.json", {}),
            ("GET", "/api/nothing-here", {}),
        ]
        before = auth.get("/api/labels").json()
        for method, url, kw in requests:
            for headers in (
                {},
                {"Authorization": "Bearer wrong-token-123"},
                {"X-Fastvg-Token": "nope"},
                {"Cookie": "fastvg_token=nope"},
            ):
                r = anon.request(method, url, headers=headers, **kw)
                assert r.status_code == 401, (method, url, headers, r.status_code, r.text[:200])
                assert r.json()["error"] == "token_required" and "token" in r.json()["message"]
        r = anon.get(f"/api/labels?token={exposed.token}")
        assert r.status_code == 200
        assert auth.get("/api/labels").json() == before  # nothing the refused requests asked for happened
        assert auth.get("/api/status").status_code == 200


def test_websocket_needs_the_token(exposed):
    from websockets.exceptions import ConnectionClosed, InvalidStatus
    from websockets.sync.client import connect

    ws_url = exposed.url.replace("http://", "ws://") + "/api/ws"
    with pytest.raises((InvalidStatus, ConnectionClosed, OSError)), connect(ws_url, open_timeout=30) as ws:
        ws.recv(timeout=30)
    with connect(f"{ws_url}?token={exposed.token}", open_timeout=30) as ws:
        assert json.loads(ws.recv(timeout=30))["type"] == "hello"


def test_a_short_token_is_refused(launcher, tmp_path):
    rc, _, err = launcher.run(
        ["serve", "--host", "0.0.0.0", "--token", "abc", "--port", "0", "--memory", str(tmp_path / "m")]
    )
    assert rc == 2 and "token" in err and "Traceback" not in err


@pytest.mark.parametrize("token", [" " * 8, "\t" * 12, "  abc   def  ", "secret\x01token", "tøken-with-ø"])
def test_a_token_of_whitespace_or_control_characters_is_refused(token):
    """Eight spaces were accepted (issue 14 item 9); no header could carry such a token back."""
    from fastvg.errors import FastvgError
    from fastvg.interfaces.web.server import web_settings

    with pytest.raises(FastvgError, match="--token") as err:
        web_settings("127.0.0.1", token)
    assert "spaces" in str(err.value)


def test_serve_refuses_a_token_of_spaces_at_startup(launcher, tmp_path):
    try:
        rc, _, err = launcher.run(
            ["serve", "--token", " " * 8, "--port", "0", "--memory", str(tmp_path / "m")], timeout=120
        )
    except TimeoutError:
        pytest.fail("fastvg serve started serving with a token of eight spaces")
    assert rc == 2 and "--token" in err and "Traceback" not in err, err
    assert not (tmp_path / "m").exists()  # refused before the memory is opened


@pytest.fixture(scope="module")
def local(launcher, tmp_path_factory):
    """A loopback server with a 1 MiB upload limit; its memory sits next to a secret file."""
    root = tmp_path_factory.mktemp("local")
    (root / "secret.txt").write_text("SECRET-0xC0FFEE\n")
    srv = robustness.start_server(launcher, root / "m", "--max-upload-mb", "1")
    assert srv.token is None
    yield srv, root
    srv.stop()


def test_loopback_refuses_other_hosts_and_origins(local):
    srv, _ = local
    with httpx.Client(base_url=srv.url, timeout=60) as http:
        assert http.get("/api/labels").status_code == 200
        r = http.get("/api/labels", headers={"Host": "attacker.example"})
        assert r.status_code == 403 and r.json()["message"]
        r = http.post(
            "/api/examples",
            data={"label": "cup"},
            files={"image": ("x.png", _png(), "image/png")},
            headers={"Origin": "http://attacker.example"},
        )
        assert r.status_code == 403
        assert http.get("/api/labels").json()["labels"] == []


def _port(url: str) -> int:
    return int(url.rsplit(":", 1)[1])


def test_cross_site_requests_are_refused_on_loopback(local):
    """Issue 14 item 1: `Origin: null` (a sandboxed iframe, a file:// page) and pages of other sites or
    ports may not change the memory or open the WebSocket, even on loopback without a token."""
    from websockets.exceptions import ConnectionClosed, InvalidStatus
    from websockets.sync.client import connect

    srv, _ = local
    own = srv.url
    other_port = f"http://127.0.0.1:{_port(own) + 1}"
    cup = {"image": ("x.png", _png(), "image/png")}
    cross_site = [
        {"Origin": "null"},
        {"Origin": other_port},
        {"Origin": "http://attacker.example"},
        {"Origin": f"http://localhost:{_port(own)}"},  # another origin of this machine
        {"Sec-Fetch-Site": "cross-site"},
        {"Sec-Fetch-Site": "same-site"},
        {"Sec-Fetch-Site": "cross-site", "Origin": own},  # what the browser says wins
        {"Sec-Fetch-Site": "none", "Origin": "null"},
    ]
    with httpx.Client(base_url=own, timeout=60) as http:
        before = http.get("/api/labels").json()
        for headers in cross_site:
            for method, url, kw in [
                ("POST", "/api/examples", {"data": {"label": "cup"}, "files": cup}),
                ("POST", "/api/chat", {"data": {"text": "forget everything"}}),
                ("POST", "/api/recognise", {"files": cup}),
                ("PATCH", "/api/labels/cup", {"json": {"label": "mug"}}),
                ("DELETE", "/api/labels/cup", {}),
                ("DELETE", "/api/examples/1", {}),
                ("GET", "/api/labels", {}),
                ("GET", "/api/export", {}),
                ("GET", "/api/examples/1/image", {}),
            ]:
                r = http.request(method, url, headers=headers, **kw)
                assert r.status_code == 403, (method, url, headers, r.status_code, r.text[:200])
                assert r.json()["error"] == "cross_origin" and "this server serves" in r.json()["message"]
            with pytest.raises((InvalidStatus, ConnectionClosed, OSError)):
                ws_headers = {k: v for k, v in headers.items() if k != "Origin"}
                with connect(
                    own.replace("http://", "ws://") + "/api/ws",
                    origin=headers.get("Origin", own),
                    additional_headers=ws_headers,
                    open_timeout=30,
                ) as ws:
                    ws.recv(timeout=30)
        assert http.get("/api/labels").json() == before
        # the page's own requests, and clients that are not browsers (no Origin, no Sec-Fetch-Site)
        for headers in [
            {"Origin": own},
            {"Sec-Fetch-Site": "same-origin"},
            {"Sec-Fetch-Site": "same-origin", "Origin": own},
            {},
        ]:
            r = http.post("/api/recognise", files=cup, headers=headers)
            assert r.status_code == 200, (headers, r.text)
        # a link from another site to the page (a top-level navigation) opens it; the page's
        # subresources are then same-origin
        r = http.get(
            "/", headers={"Sec-Fetch-Site": "cross-site", "Sec-Fetch-Mode": "navigate", "Sec-Fetch-Dest": "document"}
        )
        assert r.status_code == 200 and "<html" in r.text
        assert http.get("/api/labels", headers={"Sec-Fetch-Site": "none"}).status_code == 200  # typed in
    with connect(
        own.replace("http://", "ws://") + "/api/ws",
        origin=own,
        additional_headers={"Sec-Fetch-Site": "same-origin"},
        open_timeout=30,
    ) as ws:
        assert json.loads(ws.recv(timeout=30))["type"] == "hello"


def test_every_answer_has_the_security_headers(local):
    """Issue 14 item 7: no framing (clickjacking), no MIME sniffing, no Referer leaving the page."""
    srv, _ = local
    with httpx.Client(base_url=srv.url, timeout=60) as http:
        answers = [
            http.get(u)
            for u in (
                "/",
                "/static/app.js",
                "/docs",
                "/docs-assets/swagger-ui.css",
                "/openapi.json",
                "/api/labels",
                "/api/nothing-here",
            )
        ]
        answers.append(http.get("/api/labels", headers={"Origin": "null"}))
        answers.append(http.get("/api/labels", headers={"Host": "attacker.example"}))
    for r in answers:
        where = (r.request.url.path, r.status_code)
        csp = r.headers.get("content-security-policy", "")
        assert "frame-ancestors 'none'" in csp, where
        assert r.headers.get("x-frame-options") == "DENY", where
        assert r.headers.get("x-content-type-options") == "nosniff", where
        assert r.headers.get("referrer-policy") == "no-referrer", where
    page = answers[0].headers["content-security-policy"]
    assert "default-src 'self'" in page and "unsafe-inline" not in page and "unsafe-eval" not in page


def test_out_of_range_ids_and_deep_json_are_refused_cleanly(local):
    """Issue 14 item 6: ids past SQLite's 64-bit integers gave 500 (OverflowError); a WebSocket message
    nested 100,000 deep dropped the socket without a close frame."""
    from websockets.sync.client import connect

    srv, _ = local
    with httpx.Client(base_url=srv.url, timeout=60) as http:
        for big in (2**63, 2**64, 10**40, -(2**63) - 1):
            for method, url in (("GET", f"/api/examples/{big}/image"), ("DELETE", f"/api/examples/{big}")):
                r = http.request(method, url)
                assert r.status_code in (404, 422), (method, url, r.status_code, r.text[:200])
                assert r.json()["message"]
        for deep in ("[" * 100_000 + "]" * 100_000, '{"label": ' * 100_000 + "1" + "}" * 100_000):
            r = http.patch("/api/labels/cup", content=deep, headers={"content-type": "application/json"})
            assert 400 <= r.status_code < 500, r.text[:200]
    with connect(srv.url.replace("http://", "ws://") + "/api/ws", origin=srv.url, open_timeout=30) as ws:
        assert json.loads(ws.recv(timeout=30))["type"] == "hello"
        for deep in ("[" * 100_000 + "]" * 100_000, '{"type": ' * 100_000 + '"x"' + "}" * 100_000):
            ws.send(deep)
            answer = json.loads(ws.recv(timeout=30))
            assert answer["type"] == "error" and answer["status"] == 400 and "JSON" in answer["message"]
        ws.send(json.dumps({"type": "chat", "id": 7, "text": "help"}))  # the socket still works
        assert json.loads(ws.recv(timeout=60))["id"] == 7


def test_error_messages_show_no_python_internals(local):
    """Issue 14 item 9: messages said `<_io.BytesIO object at 0x7f...>`."""
    from websockets.sync.client import connect

    srv, _ = local
    bad = [
        b"not an image at all",
        b"\x89PNG\r\n\x1a\n" + bytes(100),
        b"GIF89a" + bytes(30),
        b"\xff\xd8\xff" + bytes(50),
        b"BM" + bytes(60),
        b"II*\x00" + bytes(40),
    ]
    messages = []
    with httpx.Client(base_url=srv.url, timeout=60) as http:
        for data in bad:
            r = http.post("/api/recognise", files={"image": ("x.png", data, "image/png")})
            assert r.status_code == 400, r.text
            messages.append(r.json()["message"])
    with connect(srv.url.replace("http://", "ws://") + "/api/ws", origin=srv.url, open_timeout=30) as ws:
        ws.recv(timeout=30)
        for i, data in enumerate(bad):
            ws.send(
                json.dumps(
                    {
                        "type": "frame",
                        "id": i,
                        "image": "data:image/png;base64," + __import__("base64").b64encode(data).decode(),
                    }
                )
            )
            messages.append(json.loads(ws.recv(timeout=30))["message"])
    for m in messages:
        assert not re.search(r"object at 0x|<_io\.|Traceback|File \"", m), m
        assert "PNG or JPEG" in m, m


def _raw(url: str) -> socket.socket:
    host, port = url.removeprefix("http://").split(":")
    return socket.create_connection((host, int(port)), timeout=30)


def _response(sock: socket.socket, timeout: float) -> bytes:
    sock.settimeout(timeout)
    data = b""
    try:
        while b"\r\n\r\n" not in data:
            chunk = sock.recv(65536)
            if not chunk:
                break
            data += chunk
    except (TimeoutError, ConnectionResetError):
        pass
    return data


def _rss_kib(pid: int) -> int:
    return int(rss_mb(pid) * 1024)


def test_huge_content_length_is_refused_before_reading(local):
    srv, _ = local
    rss0 = _rss_kib(srv.handle.pid)
    for path in ("/api/examples", "/api/recognise", "/api/chat", "/api/import"):
        with _raw(srv.url) as sock:
            sock.sendall(
                f"POST {path} HTTP/1.1\r\nHost: 127.0.0.1\r\nContent-Type: multipart/form-data; "
                f"boundary=xx\r\nContent-Length: 2000000000\r\n\r\n".encode()
                + b"x" * 65536
            )
            t0 = time.monotonic()
            head = _response(sock, 30)
            assert head.startswith(b"HTTP/1.1 413"), (path, head[:200])
            assert time.monotonic() - t0 < 20
    assert _rss_kib(srv.handle.pid) - rss0 < 200_000  # nothing like 2 GB was taken in


def test_chunked_stream_is_cut_off_early(local):
    """A chunked upload (no Content-Length) of an endless image is answered 413 long before it ends."""
    import select

    srv, _ = local
    sent = 0
    head = b""
    with _raw(srv.url) as sock:
        part = (
            b'--xx\r\nContent-Disposition: form-data; name="image"; filename="x.png"\r\nContent-Type: image/png\r\n\r\n'
        )
        sock.sendall(
            b"POST /api/examples HTTP/1.1\r\nHost: 127.0.0.1\r\nTransfer-Encoding: chunked\r\n"
            b"Content-Type: multipart/form-data; boundary=xx\r\n\r\n" + b"%x\r\n" % len(part) + part + b"\r\n"
        )
        chunk = b"x" * (256 * 1024)
        sock.settimeout(30)
        try:
            while sent < 256 * 2**20 and not head:
                sock.sendall(b"%x\r\n" % len(chunk) + chunk + b"\r\n")
                sent += len(chunk)
                if select.select([sock], [], [], 0)[0]:
                    head = _response(sock, 30)
        except (BrokenPipeError, ConnectionResetError):
            head = head or _response(sock, 30)
    assert head.startswith(b"HTTP/1.1 413"), head[:300]
    assert sent < 32 * 2**20, f"the 413 came after {sent / 2**20:.0f} MiB of a 1 MiB-limited upload"
    with httpx.Client(base_url=srv.url, timeout=60) as http:
        assert http.get("/api/labels").status_code == 200  # still serving


def _tree(root: Path) -> dict[str, bytes]:
    return {
        str(p.relative_to(root)): p.read_bytes()
        for p in sorted(root.rglob("*"))
        if p.is_file() and "m" != p.relative_to(root).parts[0]
    }


def _zip(members: dict[str, bytes]) -> bytes:
    buf = io.BytesIO()
    with zipfile.ZipFile(buf, "w") as z:
        for name, data in members.items():
            info = zipfile.ZipInfo(name)
            z.writestr(info, data)
    return buf.getvalue()


def test_no_endpoint_touches_a_path_the_client_chose(local):
    srv, root = local
    outside = _tree(root)
    png = _png()
    evil = [
        "../secret.txt",
        "../../secret.txt",
        str(root / "secret.txt"),
        "..%2Fsecret.txt",
        "%2e%2e%2fsecret.txt",
        "....//secret.txt",
        "..\\secret.txt",
        "m/../secret.txt",
    ]
    bodies: list[bytes] = []
    with httpx.Client(base_url=srv.url, timeout=60) as http:
        assert (
            http.post(
                "/api/examples", data={"label": "cup"}, files={"image": ("../../evil.png", png, "image/png")}
            ).status_code
            == 201
        )
        for name in evil:
            for method, url, kw in [
                ("GET", f"/static/{name}", {}),
                ("GET", f"/api/labels/{name}/examples", {}),
                ("DELETE", f"/api/labels/{name}", {}),
                ("GET", f"/api/examples/{name}/image", {}),
                ("PATCH", "/api/labels/cup", {"json": {"label": name}}),
                ("POST", "/api/examples", {"data": {"label": name}, "files": {"image": (name, png, "image/png")}}),
                (
                    "POST",
                    "/api/chat",
                    {"data": {"text": f"this is a {name}"}, "files": {"image": (name, png, "image/png")}},
                ),
            ]:
                r = http.request(method, url, **kw)
                assert r.status_code < 500, (method, url, r.status_code, r.text[:300])
                if r.status_code < 300 and method == "POST" and url == "/api/examples":
                    stored = r.json()["label"]  # literal text such as "%2e%2e%2f..." is a name, not a path
                    assert "/" not in stored and "\\" not in stored and not stored.startswith("."), stored
                bodies.append(r.content)
        for raw in (
            b"/static/../../secret.txt",
            b"/static/%2e%2e/%2e%2e/secret.txt",
            b"/../secret.txt",
            b"/api/examples/1/image/../../../../secret.txt",
        ):
            with _raw(srv.url) as sock:
                sock.sendall(b"GET " + raw + b" HTTP/1.1\r\nHost: 127.0.0.1\r\nConnection: close\r\n\r\n")
                sock.settimeout(30)
                data = b""
                while chunk := sock.recv(65536):
                    data += chunk
                bodies.append(data)
                assert not data.startswith(b"HTTP/1.1 5"), data[:200]
        archive = _zip(
            {
                "../../evil/x.png": png,
                "/tmp/fastvg-evil-abs.png": png,
                "cup/../../../evil2.png": png,
                "..\\..\\evil3.png": png,
                "ok_label/../../evil4.png": png,
                "cup/fine.png": png,
            }
        )
        r = http.post("/api/import", files={"archive": ("x.zip", archive, "application/zip")})
        assert r.status_code < 500, r.text
        bodies.append(r.content)
        exported = http.get("/api/export")
        assert exported.status_code == 200
        names = zipfile.ZipFile(io.BytesIO(exported.content)).namelist()
        assert all(".." not in n and not n.startswith("/") for n in names), names
    assert not any(b"SECRET-0xC0FFEE" in b for b in bodies)
    assert _tree(root) == outside  # nothing outside the memory was written or changed
    assert not Path("/tmp/fastvg-evil-abs.png").exists()
    images = sorted(p.name for p in (root / "m" / "images").iterdir() if p.is_file())
    assert images and all(re.fullmatch(r"[0-9a-f]{32}\.png", n) for n in images), images
    assert {p.name for p in (root / "m").iterdir()} <= {
        "images",
        "memory.sqlite3",
        "memory.sqlite3-wal",
        "memory.sqlite3-shm",
        "lock",
    }


def test_no_route_takes_a_file_path(exposed):
    """The API's own schema: no parameter is a path, file name or folder."""
    with httpx.Client(base_url=exposed.url, headers=exposed.headers(), timeout=60) as http:
        schema = http.get("/openapi.json").json()
    names = set()
    for methods in schema["paths"].values():
        for op in methods.values():
            names |= {p["name"] for p in op.get("parameters", [])}
    for comp in schema.get("components", {}).get("schemas", {}).values():
        names |= set(comp.get("properties", {}))
    assert not {n for n in names if re.search(r"path|file(?!$)|dir|folder|filename", n, re.IGNORECASE)}, names


def test_bad_input_corpus_over_http(launcher, tmp_path):
    corpus = robustness.shared_corpus()
    fig = robustness.bad_input_http(tmp_path / "m", launcher, corpus)
    assert fig.failures == []
    assert fig.tried >= 2 * len(corpus) + len(robustness.LABEL_CASES)
    assert fig.accepted > 0 and fig.refused > 0
