"""POST /api/locate, POST /api/detect and pointing in POST /api/chat: boxes and points in pixels of the image sent.

Generated scenes and the hue-histogram encoder (grounding_fixtures), so no weights are needed.
"""

from __future__ import annotations

import io

import numpy as np
import pytest
from grounding_fixtures import open_taught_agent, scene
from PIL import Image

from fastvg.grounding.types import contains, iou


def png(frame: np.ndarray) -> bytes:
    buf = io.BytesIO()
    Image.fromarray(frame).save(buf, format="PNG")
    return buf.getvalue()


def half(frame: np.ndarray) -> np.ndarray:
    h, w = frame.shape[:2]
    return np.asarray(Image.fromarray(frame).resize((w // 2, h // 2), Image.Resampling.BILINEAR))


@pytest.fixture(scope="module")
def client(tmp_path_factory):
    from fastapi.testclient import TestClient

    from fastvg.interfaces.web.app import create_app

    agent = open_taught_agent(tmp_path_factory.mktemp("web-grounding") / "memory")
    with TestClient(create_app(agent), base_url="http://127.0.0.1:8000") as c:
        yield c
    agent.close()


def post(client, url, frame, **fields):
    r = client.post(
        url, files={"image": ("frame.png", png(frame), "image/png")}, data={k: str(v) for k, v in fields.items()}
    )
    return r


def test_detect_boxes_are_in_pixels_of_the_image_sent(client):
    sc = scene(["red", "blue", "green"], seed=31)
    full = post(client, "/api/detect", sc.image)
    assert full.status_code == 200, full.text
    dets = {d["label"]: d for d in full.json()["detections"]}
    assert set(dets) == {"red", "blue", "green"}
    for o in sc.objects:
        d = dets[o.label]
        assert iou(tuple(d["box"]), o.box) >= 0.8 and 0 <= d["score"] <= 1 and d["tier"] in ("sure", "likely", "unsure")
    small = {d["label"]: d for d in post(client, "/api/detect", half(sc.image)).json()["detections"]}
    # at half the pixels a crop's confidence may fall below "likely", which detect needs (docs/grounding.md)
    assert set(small) <= set(dets) and len(small) >= 2
    for lbl, d in small.items():
        scaled = [v * 2 for v in d["box"]]
        assert max(abs(a - b) for a, b in zip(scaled, dets[lbl]["box"])) <= 6


def test_locate(client):
    sc = scene(["red", "blue"], seed=32)
    red = next(o for o in sc.objects if o.label == "red")
    r = post(client, "/api/locate", half(sc.image), label="Red")
    assert r.status_code == 200, r.text
    (best, *_rest) = r.json()["detections"]
    assert best["label"] == "red"
    assert contains(red.box, best["box"][0] + best["box"][2], best["box"][1] + best["box"][3])  # centre x 2
    assert post(client, "/api/locate", sc.image, label="green").json() == {"detections": []}
    assert post(client, "/api/locate", sc.image).status_code == 422  # no label


def test_chat_with_a_point_or_a_box_on_a_resized_image(client):
    sc = scene(["red", "blue", "yellow"], seed=33)
    small = half(sc.image)
    for o in sc.objects:
        x0, y0, x1, y1 = (v // 2 for v in o.box)
        r = post(client, "/api/chat", small, text="What is this?", x=(x0 + x1) // 2, y=(y0 + y1) // 2)
        assert r.status_code == 200, r.text
        body = r.json()
        assert body["label"] == o.label and iou(tuple(body["box"]), (x0, y0, x1, y1)) >= 0.7
        post(client, "/api/chat", small, text="no")
        r = post(client, "/api/chat", small, text="What is this?", box=f"{x0},{y0},{x1},{y1}")
        assert r.json()["label"] == o.label and r.json()["box"] == [x0, y0, x1, y1]
        post(client, "/api/chat", small, text="no")


def test_chat_scene_question_carries_detections(client):
    sc = scene(["red", "blue"], seed=34)
    body = post(client, "/api/chat", sc.image, text="What do you see?").json()
    assert body["intent"] == "see" and {d["label"] for d in body["detections"]} == {"red", "blue"}


@pytest.mark.parametrize(
    "fields", [{"x": 10}, {"y": 10}, {"box": "1,2,3"}, {"x": 10, "y": 10, "box": "1,2,30,40"}, {"x": 5000, "y": 10}]
)
def test_bad_pointing_is_a_clear_error(client, fields):
    sc = scene(["red"], seed=35)
    r = post(client, "/api/chat", sc.image, text="What is this?", **fields)
    assert r.status_code in (400, 422), r.text
    assert r.json()["message"]


def test_the_page_can_load_scene_js(client):
    r = client.get("/static/scene.js")
    assert r.status_code == 200 and r.headers["content-type"].startswith("text/javascript")
    assert "FastvgScene" in r.text and "takePointing" in r.text


def _run_scene_js(body: str, prelude: str = "") -> object:
    """Run static/scene.js in node with body after it; body prints one JSON value, returned (skip without node)."""
    import json
    import shutil
    import subprocess
    from pathlib import Path

    node = shutil.which("node")
    if node is None:
        pytest.skip("node is not installed")
    js = Path(__file__).resolve().parents[1] / "src/fastvg/interfaces/web/static/scene.js"
    script = f"globalThis.performance = {{now: () => 0}};\n{prelude}require({str(js)!r});\n{body}"
    out = subprocess.run([node, "-e", script], capture_output=True, text=True, timeout=30)
    assert out.returncode == 0, out.stderr
    return json.loads(out.stdout)


def test_scene_js_points_in_pixels_of_the_frame_sent():
    """Click and drag on a canvas shown at half size: the fields are in pixels of the captured frame (node)."""
    got = _run_scene_js("""
const on = {};
const canvas = {width: 640, height: 480, style: {}, addEventListener: (k, f) => on[k] = f,
  getBoundingClientRect: () => ({left: 0, top: 0, width: 320, height: 240}), dispatchEvent: () => {}};
const s = FastvgScene.attach(canvas);
on.pointerdown({clientX: 100, clientY: 50}); on.pointerup({});
const a = s.takePointing(320, 240), b = s.takePointing(320, 240);
on.pointerdown({clientX: 10, clientY: 10}); on.pointermove({clientX: 110, clientY: 60}); on.pointerup({});
console.log(JSON.stringify([a, b, s.takePointing(1280, 960)]));
""")
    assert got == [{"x": 100, "y": 50}, {}, {"box": "40,40,440,240"}]


def test_scene_js_points_with_the_keyboard():
    """Arrow keys move the point from the centre, Enter asks about it, Escape clears; each move is announced."""
    got = _run_scene_js(
        """
const on = {}, events = [], said = [];
const canvas = {width: 640, height: 480, style: {}, addEventListener: (k, f) => on[k] = f,
  getBoundingClientRect: () => ({left: 0, top: 0, width: 320, height: 240}),
  dispatchEvent: (e) => events.push(e.type)};
const s = FastvgScene.attach(canvas, {announce: (t) => said.push(t)});
const key = (k, shift = false) => on.keydown({key: k, shiftKey: shift, preventDefault() {}});
key("Enter");
const centre = s.takePointing(640, 480);
key("ArrowLeft"); key("ArrowLeft"); key("ArrowUp", true);
const a = s.takePointing(640, 480);
for (let i = 0; i < 30; i++) key("ArrowRight");
s.takePointing(640, 480);
key("Enter");
const b = s.pointing;
key("Escape");
console.log(JSON.stringify([canvas.tabIndex, centre, a, b, s.pointing, events, said[0], said[said.length - 1]]));
""",
        prelude="globalThis.CustomEvent = class { constructor(type, init) { this.type = type; this.detail = init.detail; } };\n",
    )
    tab, centre, a, b, cleared, events, first, last = got
    assert tab == 0  # the picture takes focus
    assert centre == {"x": 320, "y": 240}  # Enter before any point asks about the centre
    assert a == {"x": 256, "y": 234}  # 2 x 32 px left, 6 px up (Shift: an 80th), in frame pixels
    # the arrows go on from the last point, clamped to the picture; after a question Enter asks about the
    # same point again (what the screen reader was last told), not the centre
    assert b == {"x": 639, "y": 234}
    assert cleared is None
    assert events.count("fastvg-ask") == 2 and "fastvg-point" in events
    assert first == "Pointing at the middle of the picture. Enter asks what is there."
    assert last == "Pointing cleared."
