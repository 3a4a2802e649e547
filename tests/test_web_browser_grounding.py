"""Grounding on the teaching page in real headless Chromium: point, drag, ask and see the boxes, with a mouse,
a touch screen and the keyboard.

The fake camera is a still .y4m of a composed scene (fastvg.experiments.scenes.compose_scene: three SOTA
images, Cano Santín 2019, CC BY 4.0, pasted on a plain background). The scene says where each object is in
the frame; the tests check where the page draws its boxes in the screenshot, in screen pixels, at two
window sizes, and that the picture on screen is the frame there (the canvas is scaled by CSS).
One browser for the module; each test its own server, memory and page. The plumbing encoder (colour
histograms) tells these three objects apart.
"""

from __future__ import annotations

import io
import time

import httpx
import numpy as np
import pytest
from PIL import Image

from conftest import SOTA, sota_path
from test_web_browser import (
    BROWSER_MARKS,
    DESKTOP,
    PHONE,
    Page,
    assert_accessible,
    focus_by_tab,
    launch,
    serving,
    small_targets,
    wait_js,
    write_y4m,
)

pytestmark = [
    *BROWSER_MARKS,
    pytest.mark.skipif(not SOTA.is_dir(), reason="needs the SOTA images (fastvg data get sota)"),
]

LABELS = ("cup", "banana", "book")
SHOWN = 8  # the image of each label in the scene; 0..4 are the taught ones
SMALL = {"width": 860, "height": 600}  # one column; the picture scaled down by CSS and centred in it


@pytest.fixture(scope="module")
def scene(tmp_path_factory):
    """The composed frame (640 x 480) and the objects in it; the fake camera's file shows it."""
    from fastvg.experiments.scenes import compose_scene

    items = [(lbl, np.asarray(Image.open(sota_path(lbl, SHOWN)).convert("RGB")), "") for lbl in LABELS]
    sc = compose_scene(items, np.random.default_rng(1), kind="plain")
    folder = tmp_path_factory.mktemp("grounding-camera")
    Image.fromarray(sc.image).save(folder / "scene.png")
    write_y4m(folder / "camera.y4m", folder / "scene.png")
    sc.camera = folder / "camera.y4m"  # type: ignore[attr-defined]
    return sc


@pytest.fixture(scope="module")
def browser(scene):
    from playwright.sync_api import sync_playwright

    with sync_playwright() as p:
        b = launch(p.chromium, scene.camera)
        yield b
        b.close()


@pytest.fixture
def taught(tmp_path, plumbing_encoder, scene):
    """A server over a new memory; the test teaches it (teach_whole_frames)."""
    yield from serving(tmp_path / "memory", plumbing_encoder)


def teach_whole_frames(agent, shots: int) -> None:
    for lbl in LABELS:
        for i in range(shots):
            agent.learn(lbl, np.asarray(Image.open(sota_path(lbl, i)).convert("RGB")))


def open_page(browser, url: str, **context) -> Page:
    page = Page(browser.new_page(**context), None)
    page.page.goto(url + "/")
    wait_js(
        page.page, "window.fastvg.wsReady && window.fastvg.source === 'camera' && window.fastvg.labels.length", 15000
    )
    return page


def on_screen(page, box) -> tuple[float, float, float, float]:
    """A box in frame pixels -> CSS pixels of the viewport, by where the picture is on the page."""
    r = page.page.locator("#view").bounding_box()
    w, h = page.page.evaluate("[view.width, view.height]")
    kx, ky = r["width"] / w, r["height"] / h
    return r["x"] + box[0] * kx, r["y"] + box[1] * ky, r["x"] + box[2] * kx, r["y"] + box[3] * ky


def centre(box) -> tuple[float, float]:
    return (box[0] + box[2]) / 2, (box[1] + box[3]) / 2


def screenshot(page) -> np.ndarray:
    """The viewport as the user sees it, scrolled (as the user would) so the picture is on screen."""
    page.page.locator("#view").scroll_into_view_if_needed()
    return np.asarray(Image.open(io.BytesIO(page.page.screenshot())).convert("RGB"), dtype=np.float64)


def assert_picture_is_the_frame(shot: np.ndarray, page, scene) -> None:
    """The middle of each object on screen shows the frame's pixels there: no letterbox, no stretch."""
    for o in scene.objects:
        sx, sy = centre(on_screen(page, o.box))
        fx, fy = centre(o.box)
        seen = shot[int(sy) - 2 : int(sy) + 3, int(sx) - 2 : int(sx) + 3].mean((0, 1))
        want = scene.image[int(fy) - 2 : int(fy) + 3, int(fx) - 2 : int(fx) + 3].mean((0, 1))
        assert np.linalg.norm(seen - want) < 30, (o.label, seen, want)


def assert_box_drawn(shot: np.ndarray, page, frame_box, colour: str, slack: float = 6) -> None:
    """A box of colour is drawn along each side of frame_box as it is on screen (within slack CSS pixels)."""
    rgb = np.array([int(colour[i : i + 2], 16) for i in (1, 3, 5)], dtype=np.float64)
    x0, y0, x1, y1 = on_screen(page, frame_box)
    mx, my = (x0 + x1) / 2, (y0 + y1) / 2
    for name, (xa, xb, ya, yb) in {
        "left": (x0 - slack, x0 + slack, my - 1, my + 1),
        "right": (x1 - slack, x1 + slack, my - 1, my + 1),
        "top": (mx - 1, mx + 1, y0 - slack, y0 + slack),
        "bottom": (mx - 1, mx + 1, y1 - slack, y1 + slack),
    }.items():
        patch = shot[int(ya) : int(yb) + 1, int(xa) : int(xb) + 1]
        near = np.linalg.norm(patch - rgb, axis=-1).min()
        assert near < 60, f"no {colour} line at the {name} side of {frame_box} on screen ({x0:.0f},{y0:.0f} ...)"


def drag(page, box) -> None:
    """Drag with the mouse from a box's top left to its bottom right (frame pixels)."""
    x0, y0, x1, y1 = on_screen(page, box)
    page.page.mouse.move(x0, y0)
    page.page.mouse.down()
    page.page.mouse.move(x1, y1, steps=6)
    page.page.mouse.up()


def say(page, text: str) -> dict[str, str]:
    return page.answer_to(lambda: (page.page.fill("#chat-input", text), page.page.press("#chat-input", "Enter")))


def stored_crop(srv, label: str) -> np.ndarray:
    """The image of the last example stored under label, through the HTTP API (what the page's Examples shows)."""
    with httpx.Client(base_url=srv.url, timeout=30) as c:
        last = c.get(f"/api/labels/{label}/examples").json()["examples"][-1]
        return np.asarray(Image.open(io.BytesIO(c.get(last["image_url"]).content)).convert("RGB"), dtype=np.float64)


def assert_is_crop(stored: np.ndarray, scene, box) -> None:
    x0, y0, x1, y1 = box
    h, w = stored.shape[:2]
    assert abs(w - (x1 - x0)) <= 3 and abs(h - (y1 - y0)) <= 3, (stored.shape, box)
    crop = Image.fromarray(scene.image[y0:y1, x0:x1]).resize((w, h), Image.Resampling.BILINEAR)
    assert np.abs(stored - np.asarray(crop, dtype=np.float64)).mean() < 12  # through the camera's YUV 4:2:0


def test_mouse_drag_teaches_the_crop_click_asks_and_the_boxes_land_on_the_objects(browser, taught, scene):
    srv, agent = taught
    teach_whole_frames(agent, 4)
    page = open_page(browser, srv.url, viewport=DESKTOP)
    p = page.page
    colours = p.evaluate("FastvgScene.COLOURS")

    # the fifth example of each label: a box dragged round it in the scene, stored as that crop
    for o in scene.objects:
        drag(page, o.box)
        assert p.evaluate("window.fastvg.scene.pointing") is not None
        assert page.teach(o.label)["text"] == f"I am learning {o.label}."
        assert_is_crop(stored_crop(srv, o.label), scene, o.box)
    assert agent.memory.labels() == dict.fromkeys(LABELS, 5)

    for size in (DESKTOP, SMALL):
        p.set_viewport_size(size)
        p.evaluate("window.scrollTo(0, 0)")
        for o in scene.objects:
            p.mouse.click(*centre(on_screen(page, o.box)))
            reply = page.ask()
            assert reply["label"] == o.label, (size, o.label, reply)
            shot = screenshot(page)
            assert_picture_is_the_frame(shot, page, scene)
            assert_box_drawn(shot, page, p.evaluate("window.fastvg.lastReply.box"), colours[0])
        page.answer_to(lambda: p.click("#yes-button"))

    # the point made before answering "No" is still there for the next question
    page.ask()
    p.mouse.click(*centre(on_screen(page, scene.objects[0].box)))
    page.answer_to(lambda: p.click("#no-button"))
    assert p.evaluate("window.fastvg.scene.pointing") is not None
    assert page.ask()["label"] == scene.objects[0].label

    reply = say(page, "What do you see?")
    assert reply["text"].startswith("I see"), reply
    found = p.evaluate("window.fastvg.lastReply.detections")
    assert sorted(d["label"] for d in found) == sorted(LABELS)
    shot = screenshot(page)
    for i, d in enumerate(found):
        truth = next(o for o in scene.objects if o.label == d["label"])
        assert max(abs(a - b) for a, b in zip(d["box"], truth.box)) <= 4, (d, truth)
        assert_box_drawn(shot, page, truth.box, colours[i])

    where = say(page, "Where is the banana?")
    assert where["label"] == "banana" and "banana" in where["text"], where
    banana = next(o for o in scene.objects if o.label == "banana")
    drawn = p.evaluate("window.fastvg.scene.boxes")
    assert any(b["label"] == "banana" for b in drawn)
    shot = screenshot(page)
    focus = [d["label"] for d in p.evaluate("window.fastvg.lastReply.detections")].index("banana")
    assert_box_drawn(shot, page, banana.box, colours[focus])

    # a reply about no region takes the boxes away; so does another picture (the camera restarted)
    say(page, "What do you see?")
    assert p.evaluate("window.fastvg.scene.boxes.length") == 3
    say(page, "help")
    assert p.evaluate("window.fastvg.scene.boxes") == []
    say(page, "What do you see?")
    p.mouse.click(*centre(on_screen(page, banana.box)))
    generation = p.evaluate("window.fastvg.cameraGeneration")
    p.click("#camera-restart")
    wait_js(p, f"window.fastvg.cameraGeneration > {generation}", timeout=15000)
    assert p.evaluate("[window.fastvg.scene.boxes, window.fastvg.scene.pointing]") == [[], None]
    assert page.errors == []


def touch_drag(page, box, steps: int = 8) -> None:
    """One finger dragged from a box's top left to its bottom right, through the browser's input pipeline
    (touch-action and scrolling apply, as on a phone)."""
    x0, y0, x1, y1 = on_screen(page, box)
    cdp = page.page.context.new_cdp_session(page.page)
    cdp.send("Input.dispatchTouchEvent", {"type": "touchStart", "touchPoints": [{"x": x0, "y": y0}]})
    for t in np.linspace(0, 1, steps + 1)[1:]:
        point = {"x": x0 + t * (x1 - x0), "y": y0 + t * (y1 - y0)}
        cdp.send("Input.dispatchTouchEvent", {"type": "touchMove", "touchPoints": [point]})
        time.sleep(0.02)
    cdp.send("Input.dispatchTouchEvent", {"type": "touchEnd", "touchPoints": []})
    cdp.detach()


def test_phone_tap_points_and_a_finger_drag_makes_a_box_not_a_scroll(browser, taught, scene):
    srv, agent = taught
    teach_whole_frames(agent, 5)
    page = open_page(browser, srv.url, viewport=PHONE, is_mobile=True, has_touch=True)
    p = page.page
    cup, banana = (next(o for o in scene.objects if o.label == lbl) for lbl in ("cup", "banana"))

    p.touchscreen.tap(*centre(on_screen(page, banana.box)))
    assert "x" in p.evaluate("window.fastvg.scene.pointing")
    assert p.inner_text("#point-status").startswith("Pointing at the")
    assert page.ask()["label"] == "banana"

    p.evaluate("window.scrollTo(0, 40)")  # scrolled a little, as a thumb leaves it
    scrolled = p.evaluate("window.scrollY")
    assert scrolled > 0
    touch_drag(page, cup.box)
    assert p.evaluate("window.scrollY") == scrolled, "a drag on the picture scrolled the page"
    pointing = p.evaluate("window.fastvg.scene.pointing")
    assert pointing is not None and "x0" in pointing, pointing
    assert p.inner_text("#point-status").startswith("A box around")
    page.answer_to(lambda: p.click("#no-button"))  # the banana question: answered, the box kept
    p.fill("#teach-label", "cup")
    assert page.teach("cup")["text"].endswith("cup."), page.agent_messages()[-1]
    assert_is_crop(stored_crop(srv, "cup"), scene, cup.box)

    say(page, "What do you see?")
    assert p.evaluate("window.fastvg.scene.boxes.length") == 3
    assert p.evaluate("document.documentElement.scrollWidth") <= PHONE["width"]
    assert small_targets(p) == []
    assert_accessible(p)  # with the boxes drawn
    assert page.errors == []


def test_keyboard_points_asks_and_is_announced(browser, taught, scene):
    srv, agent = taught
    teach_whole_frames(agent, 5)
    page = open_page(browser, srv.url, viewport=DESKTOP)
    p = page.page
    book = next(o for o in scene.objects if o.label == "book")
    w, h = p.evaluate("[view.width, view.height]")

    focus_by_tab(p, "view")
    # from the centre, a 20th of the picture a press, to the middle of the book
    bx, by = centre(book.box)
    for key, n in (
        ("ArrowRight" if bx > w / 2 else "ArrowLeft", round(abs(bx - w / 2) / (w / 20))),
        ("ArrowDown" if by > h / 2 else "ArrowUp", round(abs(by - h / 2) / (h / 20))),
    ):
        for _ in range(n):
            p.keyboard.press(key)
    status = p.inner_text("#point-status")
    assert status.startswith("Pointing at the") and status.endswith("Enter asks what is there."), status
    reply = page.answer_to(lambda: p.keyboard.press("Enter"))
    assert reply["label"] == "book", reply
    assert p.evaluate("document.activeElement.id") == "view"  # the focus stays for the next question
    # the reply is read out from the chat's live log, the pointing from its own live region
    assert p.get_attribute("#chat-log", "role") == "log"
    assert p.get_attribute("#point-status", "aria-live") == "polite"
    tree = p.locator("#camera-panel").aria_snapshot()
    assert status in tree and reply["text"] in tree, tree
    assert_accessible(p)  # with the book's box drawn

    # Enter again asks about the same point (what was announced), not the centre
    assert page.answer_to(lambda: p.keyboard.press("Enter"))["label"] == "book"
    p.keyboard.press("Escape")
    assert p.inner_text("#point-status") == "Pointing cleared."
    assert p.evaluate("window.fastvg.scene.pointing") is None
    assert page.errors == []
