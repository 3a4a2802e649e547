"""The HTTP and WebSocket API of `fastvg serve`, over real HTTP against a running uvicorn server.

Images are SOTA frames (Cano Santín 2019, CC BY 4.0); apple, banana and laptop
are used because they are clearly apart for the encoder.
"""

from __future__ import annotations

import base64
import io
import json
import os
import re
import socket
import subprocess
import sys
import threading
import time
import zipfile
from concurrent.futures import ThreadPoolExecutor
from pathlib import Path

import httpx
import numpy as np
import pytest
from PIL import Image

from conftest import REPO, sota_path

LABELS = ("apple", "banana", "laptop")


pytestmark = pytest.mark.usefixtures("one_torch_thread")


def png(label: str, i: int) -> bytes:
    return sota_path(label, i).read_bytes()


def files(data: bytes, name: str = "frame.png") -> dict[str, tuple[str, bytes, str]]:
    return {"image": (name, data, "image/png")}


@pytest.fixture
def serve(tmp_path, plumbing_encoder, sota):
    """serve(settings=None, memory=None) -> (base url, agent, app): a server in a thread, stopped after the test."""
    from fastvg.agent import Agent
    from fastvg.interfaces.web.app import WebSettings, create_app
    from fastvg.interfaces.web.server import BackgroundServer

    started: list[tuple[BackgroundServer, Agent]] = []

    def start(settings: WebSettings | None = None, memory: Path | None = None, camera=None, encoder=None):
        settings = settings or WebSettings()
        agent = Agent.open(memory or tmp_path / f"memory{len(started)}", encoder=encoder or plumbing_encoder)
        app = create_app(agent, settings, camera)
        srv = BackgroundServer(app, settings).start()
        started.append((srv, agent))
        return srv.url, agent, app

    yield start
    for srv, agent in started:
        srv.stop()
        if srv.server.config.app.state.web.camera is not None:
            srv.server.config.app.state.web.camera.close()
        agent.close()


def teach(client: httpx.Client, labels=LABELS, n: int = 5) -> None:
    for label in labels:
        for i in range(n):
            r = client.post("/api/examples", files=files(png(label, i)), data={"label": label})
            assert r.status_code == 201, r.text


def test_teach_recognise_and_list_over_http(serve):
    url, agent, _ = serve()
    with httpx.Client(base_url=url, timeout=60) as c:
        for i in range(5):
            r = c.post("/api/examples", files=files(png("apple", i)), data={"label": "Apple"})
            assert r.status_code == 201
            body = r.json()
            assert body["label"] == "apple" and body["count"] == i + 1 and body["learned"] == (i == 4)
            assert body["text"] == ("I am learning apple." if i == 4 else "Please, show me more examples of apple.")
            assert body["example"]["width"] == 224 and body["example"]["label"] == "apple"
        teach(c, labels=("banana", "laptop"))
        labels = c.get("/api/labels").json()
        assert [(lbl["label"], lbl["count"], lbl["learned"]) for lbl in labels["labels"]] == [
            ("apple", 5, True),
            ("banana", 5, True),
            ("laptop", 5, True),
        ]
        thumb = c.get(labels["labels"][1]["thumbnail"])
        assert thumb.headers["content-type"] == "image/png"
        assert Image.open(io.BytesIO(thumb.content)).size == (224, 224)
        for label in LABELS:
            preds = c.post("/api/recognise", files=files(png(label, 6))).json()["predictions"]
            assert preds[0]["label"] == label
            scores = [p["score"] for p in preds]
            # confidences, best first; a head may keep some mass for "none of these", so the sum is at most 1
            assert scores == sorted(scores, reverse=True) and all(0 <= x <= 1 for x in scores)
            assert sum(scores) <= 1 + 1e-4
            assert {p["label"] for p in preds} == set(LABELS)
    assert agent.memory.labels() == {lbl: 5 for lbl in LABELS}


def test_chat_follows_the_dialogue_about_the_frame_sent(serve):
    url, agent, _ = serve()
    with httpx.Client(base_url=url, timeout=60) as c:
        r = c.post("/api/chat", data={"text": "What is this?"}, files=files(png("banana", 7)))
        assert r.json()["text"] == "I don't know what this is. Please, tell me."
        teach(c)
        r = c.post("/api/chat", data={"text": "What is this?"}, files=files(png("banana", 7)))
        reply = r.json()
        assert r.status_code == 200 and reply["intent"] == "ask" and reply["label"] == "banana"
        # two labels: too few to calibrate, so the memory's prior may ask "I am not sure. Is this a banana?"
        assert re.fullmatch(
            r"(This is|I think this is) a banana\. Am I right\?|I am not sure\. Is this a banana\?", reply["text"]
        )
        assert reply["predictions"][0]["label"] == "banana"
        r = c.post("/api/chat", data={"text": "yes"})
        assert r.json()["text"] in ("Great!", "I am updating my systems on banana.")
        assert agent.memory.count("banana") == 6
        # the kept frame is the one sent with the question, not one sent later
        kept = agent.memory.last_example()
        assert np.array_equal(
            agent.memory.load_image(kept), np.asarray(Image.open(sota_path("banana", 7)).convert("RGB"))
        )
        r = c.post("/api/chat", data={"text": "This is a laptop."})
        assert r.json()["text"] == "I can't see anything. Show me the object first."
        r = c.post("/api/chat", data={"text": "that is not what I said"})
        assert r.json()["text"] == "OK, I have removed the last example of banana."
        assert agent.memory.count("banana") == 5


def test_errors_are_json_with_actionable_messages(serve):
    url, agent, _ = serve()
    with httpx.Client(base_url=url, timeout=60) as c:
        r = c.post("/api/recognise")
        assert r.status_code == 422 and "field 'image'" in r.json()["message"]
        r = c.post("/api/recognise", files=files(b"#!/bin/sh\necho not an image\n", "x.sh"))
        assert r.status_code == 400 and r.json()["error"] == "invalid_image"
        assert "PNG or JPEG" in r.json()["message"]
        tiny = io.BytesIO()
        Image.new("RGB", (8, 8)).save(tiny, format="PNG")
        r = c.post("/api/examples", files=files(tiny.getvalue()), data={"label": "dot"})
        assert r.status_code == 400 and "16 x 16" in r.json()["message"]
        for bad in ("../../etc/passwd", ".hidden", "a\x00b", ""):
            r = c.post("/api/examples", files=files(png("apple", 0)), data={"label": bad})
            assert r.status_code in (400, 422), (bad, r.text)
            assert r.json()["message"]
        r = c.delete("/api/labels/unicorn")
        assert r.status_code == 404 and "GET /api/labels" in r.json()["message"]
        assert c.get("/api/labels/unicorn/examples").status_code == 404
        assert c.get("/api/examples/999/image").status_code == 404
        assert c.delete("/api/examples/999").status_code == 404
        r = c.get("/api/nothing-here")
        assert r.status_code == 404 and "/docs" in r.json()["message"]
        assert c.get("/static/../app.py").status_code == 404
        r = c.post("/api/chat", data={"text": "   "})
        assert r.status_code == 422 and "empty" in r.json()["message"]
        r = c.post("/api/import", files={"archive": ("m.zip", b"not a zip", "application/zip")})
        assert r.status_code == 400 and r.json()["error"] == "invalid_archive"
        docs = c.get("/docs")
        assert docs.status_code == 200 and "/docs-assets/swagger-ui-bundle.js" in docs.text
        assert "cdn" not in docs.text.lower()  # the docs page works offline
        asset = c.get("/docs-assets/swagger-ui-bundle.js")
        assert asset.status_code == 200 and len(asset.content) > 100_000
        paths = c.get("/openapi.json").json()["paths"]
        assert {"/api/recognise", "/api/examples", "/api/labels", "/api/labels/{label}", "/api/chat"} <= set(paths)
    assert agent.memory.labels() == {}
    assert list((agent.memory.directory / "images").glob("*.png")) == []


def test_upload_limit_is_enforced_before_the_body_is_read(serve):
    from fastvg.interfaces.web.app import WebSettings

    url, agent, _ = serve(WebSettings(max_image_bytes=100_000))
    big = png("laptop", 0) + b"\0" * 200_000
    with httpx.Client(base_url=url, timeout=60) as c:
        r = c.post("/api/examples", files=files(big), data={"label": "laptop"})
        assert r.status_code == 413 and "--max-upload-mb" in r.json()["message"]

        def chunks():  # no Content-Length: the limit must cut the stream
            yield b'--x\r\nContent-Disposition: form-data; name="image"; filename="a.png"\r\n\r\n'
            for _ in range(100):
                yield b"\0" * 10_000

        r = c.post("/api/recognise", content=chunks(), headers={"content-type": "multipart/form-data; boundary=x"})
        assert r.status_code == 413
        assert c.post("/api/recognise", files=files(png("laptop", 0))).status_code == 200
    # a client that says it sends 50 MB gets its answer at once, having sent nothing
    with socket.create_connection(("127.0.0.1", int(url.rsplit(":", 1)[1]))) as s:
        s.sendall(
            b"POST /api/examples HTTP/1.1\r\nHost: 127.0.0.1\r\nContent-Type: multipart/form-data; "
            b"boundary=x\r\nContent-Length: 50000000\r\n\r\n"
        )
        s.settimeout(10)
        assert s.recv(100).startswith(b"HTTP/1.1 413")
    assert agent.memory.labels() == {}


def test_client_disconnecting_mid_upload_leaves_nothing(serve):
    url, agent, _ = serve()
    port = int(url.rsplit(":", 1)[1])
    data = png("apple", 3)
    head = (
        b'--x\r\nContent-Disposition: form-data; name="label"\r\n\r\napple\r\n'
        b'--x\r\nContent-Disposition: form-data; name="image"; filename="a.png"\r\n'
        b"Content-Type: image/png\r\n\r\n"
    )
    body = head + data + b"\r\n--x--\r\n"
    for cut in (len(head) // 2, len(head) + len(data) // 2, len(body) - 3):
        with socket.create_connection(("127.0.0.1", port)) as s:
            s.sendall(
                b"POST /api/examples HTTP/1.1\r\nHost: 127.0.0.1\r\nContent-Type: multipart/form-data; "
                b"boundary=x\r\nContent-Length: " + str(len(body)).encode() + b"\r\n\r\n" + body[:cut]
            )
            time.sleep(0.2)
    time.sleep(0.5)
    with httpx.Client(base_url=url, timeout=60) as c:
        assert c.get("/api/labels").json()["labels"] == []
        r = c.post("/api/examples", files=files(data), data={"label": "apple"})
        assert r.status_code == 201 and r.json()["count"] == 1
    images = agent.memory.directory / "images"
    assert [p.name for p in images.glob("*.png")] == [Path(agent.memory.last_example().image).name]
    assert list((images / ".tmp").iterdir()) == []
    assert agent.memory.check().ok


def test_label_actions_rename_remove_forget(serve):
    url, agent, _ = serve()
    with httpx.Client(base_url=url, timeout=60) as c:
        teach(c, labels=("apple", "banana"))
        exs = c.get("/api/labels/apple/examples").json()["examples"]
        assert len(exs) == 5 and all(e["image_url"] == f"/api/examples/{e['id']}/image" for e in exs)
        r = c.delete(f"/api/examples/{exs[0]['id']}")
        assert r.status_code == 200 and r.json()["count"] == 4 and r.json()["learned"] is False
        preds = c.post("/api/recognise", files=files(png("apple", 6))).json()["predictions"]
        assert {p["label"] for p in preds} == {"apple", "banana"}  # apple, still learning, is still recognised
        r = c.patch("/api/labels/banana", json={"label": "Yellow Fruit"})
        assert r.status_code == 200 and r.json()["label"] == "yellow_fruit" and r.json()["count"] == 5
        preds = c.post("/api/recognise", files=files(png("banana", 6))).json()["predictions"]
        assert preds[0]["label"] == "yellow_fruit"
        assert c.patch("/api/labels/nothing", json={"label": "x"}).status_code == 404
        r = c.delete("/api/labels/yellow_fruit")
        assert r.status_code == 200 and r.json()["removed"] == 5
        assert [p["label"] for p in c.post("/api/recognise", files=files(png("banana", 6))).json()["predictions"]] == [
            "apple"
        ]
        assert [lbl["label"] for lbl in c.get("/api/labels").json()["labels"]] == ["apple"]
    assert agent.memory.labels() == {"apple": 4}


def test_export_zip_imports_into_another_memory(serve, tmp_path):
    url, _, _ = serve()
    url2, agent2, _ = serve()
    with httpx.Client(base_url=url, timeout=120) as c, httpx.Client(base_url=url2, timeout=120) as c2:
        teach(c, labels=("apple", "laptop"))
        r = c.get("/api/export")
        assert r.status_code == 200 and r.headers["content-type"] == "application/zip"
        zf = zipfile.ZipFile(io.BytesIO(r.content))
        names = zf.namelist()
        assert "manifest.json" in names and sum(n.startswith("apple/") for n in names) == 5
        manifest = json.loads(zf.read("manifest.json"))
        assert len(manifest["examples"]) == 10
        up = {"archive": ("m.zip", r.content, "application/zip")}
        out = c2.post("/api/import", files=up).json()
        assert out["added"] == 10 and out["labels"] == {"apple": 5, "laptop": 5}
        again = c2.post("/api/import", files=up).json()
        assert again["added"] == 0 and again["skipped_duplicates"] == 10
        assert c2.post("/api/recognise", files=files(png("laptop", 8))).json()["predictions"][0]["label"] == "laptop"
        # member names are parsed for a label, never used as paths
        evil = io.BytesIO()
        with zipfile.ZipFile(evil, "w") as z:
            z.writestr("../../outside/apple.png", png("apple", 9))
            z.writestr("/abs/x.png", png("apple", 9))
            z.writestr("pear/p.png", png("apple", 9))
            z.writestr("pear/broken.png", b"\x89PNG broken")
        out = c2.post("/api/import", files={"archive": ("e.zip", evil.getvalue(), "application/zip")}).json()
        assert out["added"] == 1 and out["labels"]["pear"] == 1 and len(out["refused"]) == 3
        assert sum("outside the archive" in m for m in out["refused"]) == 2
    assert not (tmp_path.parent / "outside").exists() and not Path("/abs").exists()
    assert agent2.memory.check().ok


def test_recognition_does_not_wait_for_mutations(serve):
    url, agent, app = serve()
    with httpx.Client(base_url=url, timeout=60) as c:
        teach(c, labels=("apple",))
        with app.state.web.lock:  # a mutation in progress
            t0 = time.perf_counter()
            r = c.post("/api/recognise", files=files(png("apple", 6)))
            assert r.status_code == 200 and r.json()["predictions"][0]["label"] == "apple"
            with pytest.raises(httpx.ReadTimeout):  # while a teaching request waits for the lock
                c.post("/api/examples", files=files(png("apple", 7)), data={"label": "apple"}, timeout=1.0)
        print(f"recognise during a mutation: {time.perf_counter() - t0:.2f} s")
        # concurrent mutations are serialised: every one stored, counts all different
        with ThreadPoolExecutor(4) as pool:
            counts = list(
                pool.map(
                    lambda i: c.post("/api/examples", files=files(png("laptop", i)), data={"label": "laptop"}).json()[
                        "count"
                    ],
                    range(4),
                )
            )
    assert sorted(counts) == [1, 2, 3, 4]
    deadline = time.monotonic() + 30
    while agent.memory.count("apple") != 6:  # the request that timed out on the client still completes
        assert time.monotonic() < deadline
        time.sleep(0.05)
    assert agent.memory.count("laptop") == 4
    assert agent.memory.check().ok


def test_websocket_chat_and_live_predictions(serve, encoder):
    from websockets.sync.client import connect

    class Slowed:
        """The real encoder, made slow on demand: frame 5 must still be encoding when frame 6 arrives, however
        fast the machine encodes."""

        def __init__(self, base) -> None:
            self.base, self.name, self.dim, self.delay = base, base.name, base.dim, 0.0

        def encode(self, images):
            time.sleep(self.delay)
            return self.base.encode(images)

    slowed = Slowed(encoder)
    url, agent, _ = serve(encoder=slowed)
    with httpx.Client(base_url=url, timeout=60) as c:
        teach(c, labels=("apple", "laptop"))

    def data_url(label: str, i: int) -> str:
        return "data:image/png;base64," + base64.b64encode(png(label, i)).decode()

    with connect(url.replace("http", "ws") + "/api/ws", origin=url) as ws:
        assert json.loads(ws.recv())["type"] == "hello"
        ws.send(json.dumps({"type": "frame", "id": 1, "image": data_url("laptop", 9)}))
        ws.send(json.dumps({"type": "chat", "id": 2, "teach": "banana", "image": data_url("banana", 0)}))
        ws.send(json.dumps({"type": "chat", "id": 3, "text": "what is this", "image": data_url("apple", 6)}))
        got = {m["id"]: m for m in (json.loads(ws.recv()) for _ in range(3))}
        ws.send(json.dumps({"type": "frame", "id": 4, "image": "data:image/png;base64,!!!"}))
        got[4] = json.loads(ws.recv())
        # one live frame in flight per socket: a frame sent before the answer to the one before is refused
        slowed.delay = 0.5
        ws.send(json.dumps({"type": "frame", "id": 5, "image": data_url("laptop", 8)}))
        ws.send(json.dumps({"type": "frame", "id": 6, "image": data_url("laptop", 7)}))
        later = {m["id"]: m for m in (json.loads(ws.recv()) for _ in range(2))}
    assert later[5]["type"] == "predictions" and later[5]["predictions"][0]["label"] == "laptop"
    assert later[6]["type"] == "error" and later[6]["status"] == 429 and "after its answer" in later[6]["message"]
    assert got[1]["type"] == "predictions" and got[1]["predictions"][0]["label"] == "laptop"
    assert got[2]["utterance"] == "This is a banana."
    assert got[2]["reply"]["text"] == "Please, show me more examples of banana."
    assert got[3]["reply"]["label"] == "apple" and got[3]["reply"]["intent"] == "ask"
    assert got[4]["type"] == "error" and got[4]["status"] == 400 and "base64" in got[4]["message"]
    assert agent.memory.count("banana") == 1


def test_token_host_and_origin_guard(serve):
    from websockets.exceptions import InvalidStatus
    from websockets.sync.client import connect

    from fastvg.interfaces.web.app import WebSettings

    url, _, _ = serve(WebSettings(token="s3cret-token", loopback_only=True))
    with httpx.Client(base_url=url, timeout=60) as c:
        r = c.get("/api/labels")
        assert r.status_code == 401 and "?token=" in r.json()["message"]
        assert c.get("/api/labels", headers={"Authorization": "Bearer wrong-token"}).status_code == 401
        assert c.get("/api/labels", headers={"Authorization": "Bearer s3cret-token"}).status_code == 200
        assert c.get("/docs", headers={"X-Fastvg-Token": "s3cret-token"}).status_code == 200
        page = c.get("/?token=s3cret-token")
        assert page.status_code == 200 and "fastvg_token=s3cret-token" in page.headers["set-cookie"]
        assert c.get("/api/labels").status_code == 200  # the cookie the page got
        c.cookies.clear()
        r = c.get("/api/labels", headers={"Host": "attacker.example", "X-Fastvg-Token": "s3cret-token"})
        assert r.status_code == 403 and r.json()["error"] == "wrong_host"
        r = c.post(
            "/api/recognise",
            files=files(png("apple", 0)),
            headers={"Origin": "http://attacker.example", "X-Fastvg-Token": "s3cret-token"},
        )
        assert r.status_code == 403 and r.json()["error"] == "cross_origin"
    with pytest.raises(InvalidStatus):
        connect(url.replace("http", "ws") + "/api/ws", origin=url)
    with connect(url.replace("http", "ws") + "/api/ws?token=s3cret-token", origin=url) as ws:
        assert json.loads(ws.recv())["type"] == "hello"


def test_serve_command_requires_a_token_off_loopback(tmp_path, sota):
    env = {**os.environ, "FASTVG_PROGRESS": "0"}
    proc = subprocess.Popen(
        [sys.executable, "-m", "fastvg", "serve", "--host", "0.0.0.0", "--port", "0", "--memory", str(tmp_path / "m")],
        stdout=subprocess.PIPE,
        stderr=subprocess.STDOUT,
        text=True,
        env=env,
        cwd=REPO,
    )
    lines: list[str] = []
    reader = threading.Thread(target=lambda: lines.extend(iter(proc.stdout.readline, "")), daemon=True)
    reader.start()
    try:
        deadline = time.monotonic() + 120
        while not any("access token" in ln for ln in lines):
            assert proc.poll() is None and time.monotonic() < deadline, lines
            time.sleep(0.1)
        address = re.search(r"open (http://\S+)", "".join(lines)).group(1)
        token = re.search(r"access token: (\S+)", "".join(lines)).group(1)
        assert address.endswith(f"?token={token}") and len(token) >= 20
        port = int(re.search(r":(\d+)/", address).group(1))
        base = f"http://127.0.0.1:{port}"
        assert httpx.get(base + "/api/labels").status_code == 401
        r = httpx.get(base + "/api/labels", headers={"Authorization": f"Bearer {token}"})
        assert r.status_code == 200 and r.json()["labels"] == []
    finally:
        proc.terminate()
        proc.wait(timeout=30)


def test_server_camera_frames_are_taken_when_the_utterance_arrives(serve, tmp_path):
    from fastvg.vision.frames import ImageFolderCamera

    shown = tmp_path / "camera"
    shown.mkdir()
    sequence = [("apple", i) for i in range(5)] + [("banana", i) for i in range(5)] + [("apple", 6)]
    for k, (label, i) in enumerate(sequence):
        (shown / f"{k:02d}.png").write_bytes(png(label, i))
    url, agent, _ = serve(camera=ImageFolderCamera(shown))
    with httpx.Client(base_url=url, timeout=60) as c:
        assert c.get("/api/status").json()["camera"] == f"dir:{shown}"
        first = c.get("/api/camera/frame")
        assert first.headers["content-type"] == "image/png"
        for label, _ in sequence[:10]:
            r = c.post("/api/chat", data={"text": f"This is a {label}", "camera": "true"})
            assert r.status_code == 200 and r.json()["label"] == label, r.text
        assert c.post("/api/chat", data={"text": "help", "camera": "true"}).json()["intent"] == "help"
        reply = c.post("/api/chat", data={"text": "What is this?", "camera": "true"}).json()
        assert reply["label"] == "apple" and reply["intent"] == "ask"
        seen = Image.open(io.BytesIO(c.get("/api/camera/frame").content))
        assert np.array_equal(
            np.asarray(seen.convert("RGB")), np.asarray(Image.open(sota_path("apple", 6)).convert("RGB"))
        )
    assert agent.memory.labels() == {"apple": 5, "banana": 5}
    assert np.array_equal(
        agent.memory.load_image(agent.memory.examples("apple")[0]),
        np.asarray(Image.open(sota_path("apple", 0)).convert("RGB")),
    )


def test_no_server_camera_says_how_to_get_one(serve):
    url, _, _ = serve()
    with httpx.Client(base_url=url, timeout=60) as c:
        r = c.get("/api/camera/frame")
        assert r.status_code == 404 and "--camera" in r.json()["message"]
        r = c.post("/api/chat", data={"text": "What is this?", "camera": "true"})
        assert r.status_code == 404 and r.json()["error"] == "no_camera"


# ---------------------------------------------------------------- the package's structure
WEB = REPO / "src" / "fastvg" / "interfaces" / "web"


def test_the_service_can_be_replaced_through_the_dependency():
    """Routes get the service from deps.get_service, so a test can swap it without an agent or encoder."""
    from unittest import mock

    from fastapi.testclient import TestClient

    from fastvg.interfaces.web.app import create_app
    from fastvg.interfaces.web.deps import get_service
    from fastvg.interfaces.web.schemas import LabelOut, LabelsOut
    from fastvg.interfaces.web.service import UnknownLabelError

    class FakeService:
        def labels(self) -> LabelsOut:
            return LabelsOut(
                labels=[LabelOut(label="cup", name="cup", count=2, learned=False, thumbnail="/api/examples/7/image")],
                threshold=5,
            )

        def forget(self, label: str):
            raise UnknownLabelError(f"There is no label {label!r}; GET /api/labels lists the labels.")

    app = create_app(mock.MagicMock())
    app.dependency_overrides[get_service] = FakeService
    with TestClient(app, base_url="http://127.0.0.1") as c:
        assert c.get("/api/labels").json() == {
            "labels": [
                {"label": "cup", "name": "cup", "count": 2, "learned": False, "thumbnail": "/api/examples/7/image"}
            ],
            "threshold": 5,
        }
        r = c.delete("/api/labels/pen")  # a domain error carries its status and kind
        assert r.status_code == 404 and r.json() == {"error": "no_label", "message": r.json()["message"]}
        schema = c.get("/openapi.json").json()
    ok = schema["paths"]["/api/labels"]["get"]["responses"]["200"]["content"]["application/json"]["schema"]
    assert ok == {"$ref": "#/components/schemas/LabelsOut"}  # /docs shows what each route answers


def test_routers_are_small_and_the_service_writes_only_through_the_agent():
    routers = sorted((WEB / "routes").glob("*.py"))
    assert len(routers) >= 6
    for path in routers:
        assert len(path.read_text().splitlines()) < 250, path.name
    service = (WEB / "service.py").read_text()
    writes = re.findall(r"\.memory\.(add|remove|forget|forget_all|rename|import_frames|import_folder|undo)\(", service)
    assert writes == []
    app = (WEB / "app.py").read_text()
    assert "@app." not in app and "def " in app  # the factory only: no routes of its own


@pytest.mark.browser
@pytest.mark.skipif(not Path("/usr/bin/chromium").exists(), reason="needs Debian chromium at /usr/bin/chromium")
def test_page_and_docs_work_under_their_content_security_policy(serve):
    """The page and the Swagger UI of /docs start, connect and render with the policy enforced (issue 14
    item 7), and the policy does block what it should (an injected inline script)."""
    from playwright.sync_api import sync_playwright

    url, _, _ = serve()
    inject = (
        "() => { const s = document.createElement('script'); s.textContent = 'window.injected = 1'; "
        "document.body.appendChild(s); return window.injected === 1; }"
    )
    with sync_playwright() as p:
        browser = p.chromium.launch(
            executable_path="/usr/bin/chromium",
            headless=True,
            args=[
                "--no-sandbox",
                "--disable-gpu",
                "--use-fake-ui-for-media-stream",
                "--use-fake-device-for-media-stream",
            ],
        )
        try:
            for path, ready in (("/", "#status"), ("/docs", ".opblock-summary-path[data-path='/api/recognise']")):
                page = browser.new_page()
                problems: list[str] = []
                page.on("console", lambda m: problems.append(m.text) if m.type == "error" else None)
                page.on("pageerror", lambda e: problems.append(str(e)))
                page.goto(url + path)
                page.wait_for_selector(ready, timeout=30000)
                if path == "/":  # connected over the WebSocket: the hello message filled in the status
                    page.wait_for_selector("#status:not(:has-text('connecting'))", timeout=30000)
                page.wait_for_timeout(1000)
                assert problems == [], (path, problems)
                assert page.evaluate(inject) is False, path
                assert any("Content Security Policy" in m for m in problems), (path, problems)
                page.close()
        finally:
            browser.close()


def test_frames_in_use_at_once_are_bounded_over_all_clients():
    """Generated images and a stand-in agent: 12 clients at once, at most max_frames_in_flight frames in use."""
    from unittest import mock

    from fastvg.interfaces.web.service import WebService
    from fastvg.interfaces.web.settings import WebSettings

    running, peak, guard = 0, 0, threading.Lock()

    def recognise(frame, stream=None):
        nonlocal running, peak
        with guard:
            running += 1
            peak = max(peak, running)
        time.sleep(0.05)
        with guard:
            running -= 1
        return []

    agent = mock.MagicMock()
    agent.recognise.side_effect = recognise
    service = WebService(agent, WebSettings(max_frames_in_flight=3))
    buf = io.BytesIO()
    Image.new("RGB", (64, 48), (200, 30, 30)).save(buf, format="PNG")
    with ThreadPoolExecutor(12) as pool:
        answers = list(pool.map(lambda _: service.recognise_image(buf.getvalue()), range(24)))
    assert all(a.predictions == [] for a in answers) and agent.recognise.call_count == 24
    assert 1 <= peak <= 3, peak
