"""End to end in real headless Chromium: the teaching page with a fake webcam playing SOTA frames.

The fake camera is a .y4m file written here from SOTA images (Cano Santín 2019,
CC BY 4.0); showing another object means replacing the file and pressing the
page's "Restart camera" button, then waiting until the page's video shows the
new picture (checked by its mean colour, not by time). A screenshot of the page
is kept in test-artifacts/.
"""
from __future__ import annotations

import os
import re
import time
from pathlib import Path

import numpy as np
import pytest
from PIL import Image
from playwright.sync_api import TimeoutError as PlaywrightTimeout

from conftest import REPO, sota_path

CHROMIUM = Path("/usr/bin/chromium")
ARTIFACTS = REPO / "test-artifacts"

pytestmark = [
    pytest.mark.browser,
    pytest.mark.usefixtures("one_torch_thread"),
    pytest.mark.skipif(not CHROMIUM.exists(), reason="needs Debian chromium at /usr/bin/chromium "
                       "(scripts/setup.d/chromium.sh installs it)"),
]

LABELS = ("apple", "banana", "laptop")
TAUGHT = range(5)
UNTAUGHT = 6
BROWSER_ARGS = ["--no-sandbox", "--disable-gpu", "--disable-background-networking", "--disable-component-update",
                "--disable-sync", "--no-first-run", "--use-fake-ui-for-media-stream"]

# mean RGB of what the page's <video> shows now
VIDEO_MEAN_JS = """() => {
  const v = document.getElementById('video');
  if (!v.videoWidth || window.fastvg.source !== 'camera') return null;
  const c = document.createElement('canvas'); c.width = v.videoWidth; c.height = v.videoHeight;
  const x = c.getContext('2d', {willReadFrequently: true}); x.drawImage(v, 0, 0);
  const d = x.getImageData(0, 0, c.width, c.height).data; const s = [0, 0, 0];
  for (let i = 0; i < d.length; i += 4) { s[0] += d[i]; s[1] += d[i + 1]; s[2] += d[i + 2]; }
  const n = d.length / 4; return [s[0] / n, s[1] / n, s[2] / n];
}"""


def rgb_to_i420(rgb: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """BT.601 limited-range Y, U, V planes (4:2:0), what Chromium's fake camera assumes."""
    f = rgb.astype(np.float32) / 255
    r, g, b = f[..., 0], f[..., 1], f[..., 2]
    y = 16 + 65.481 * r + 128.553 * g + 24.966 * b
    u = 128 - 37.797 * r - 74.203 * g + 112.0 * b
    v = 128 + 112.0 * r - 93.786 * g - 18.214 * b
    h, w = y.shape
    u = u.reshape(h // 2, 2, w // 2, 2).mean((1, 3))
    v = v.reshape(h // 2, 2, w // 2, 2).mean((1, 3))
    return tuple(np.clip(np.rint(p), 0, 255).astype(np.uint8) for p in (y, u, v))  # type: ignore[return-value]


def write_y4m(path: Path, image: Path, fps: int = 10) -> None:
    """A one-frame y4m (a still camera) of an image, swapped in atomically so a running stream never reads half."""
    rgb = np.asarray(Image.open(image).convert("RGB"))
    h, w, _ = rgb.shape
    tmp = path.with_suffix(".tmp")
    with open(tmp, "wb") as f:
        f.write(f"YUV4MPEG2 W{w} H{h} F{fps}:1 Ip A1:1 C420jpeg\n".encode())
        f.write(b"FRAME\n" + b"".join(p.tobytes() for p in rgb_to_i420(rgb)))
    os.replace(tmp, path)


def mean_rgb(image: Path) -> np.ndarray:
    return np.asarray(Image.open(image).convert("RGB"), dtype=np.float64).mean((0, 1))




def serving(memory: Path, encoder, camera=None):
    """A server in a thread over a new memory; yields (server, agent)."""
    from fastvg.agent import Agent
    from fastvg.interfaces.web.app import WebSettings, create_app
    from fastvg.interfaces.web.server import background_server

    settings = WebSettings()
    with Agent.open(memory, encoder=encoder) as agent:
        app = create_app(agent, settings, camera)
        with background_server(app, settings) as srv:
            yield srv, agent
        if app.state.web.camera is not None:
            app.state.web.camera.close()


@pytest.fixture
def web(tmp_path, plumbing_encoder, sota):
    yield from serving(tmp_path / "memory", plumbing_encoder)


@pytest.fixture
def web_with_camera(tmp_path, plumbing_encoder, sota):
    """A server with a camera of its own: a replayed folder of five SOTA apples, five laptops, an untaught laptop."""
    from fastvg.vision.frames import ImageFolderCamera

    folder = tmp_path / "server-camera"
    folder.mkdir()
    shown = [("apple", i) for i in TAUGHT] + [("laptop", i) for i in TAUGHT] + [("laptop", UNTAUGHT)]
    for k, (label, i) in enumerate(shown):
        (folder / f"{k:02d}.png").write_bytes(sota_path(label, i).read_bytes())
    yield from serving(tmp_path / "memory", plumbing_encoder, ImageFolderCamera(folder))


@pytest.fixture
def chromium(monkeypatch):
    """Playwright's Chromium; its pages bypass the server's Content-Security-Policy, because Playwright
    runs wait_for_function's string predicates with eval, which the policy forbids (no 'unsafe-eval').
    The page and /docs themselves run under the policy in
    tests/test_web_api.py::test_page_and_docs_work_under_their_content_security_policy."""
    from playwright.sync_api import Browser, sync_playwright

    for name in ("new_page", "new_context"):
        original = getattr(Browser, name)
        monkeypatch.setattr(Browser, name, lambda self, *args, _original=original, **kwargs:
                            _original(self, *args, **{"bypass_csp": True, **kwargs}))
    with sync_playwright() as p:
        yield p.chromium


class Page:
    """The teaching page in a browser tab, driven the way a person would."""

    def __init__(self, page, camera: Path | None) -> None:
        self.page = page
        self.camera = camera
        self.errors: list[str] = []
        page.on("pageerror", lambda e: self.errors.append(str(e)))
        page.on("console", lambda m: self.errors.append(m.text) if m.type == "error" else None)

    def agent_messages(self) -> list[dict[str, str]]:
        return self.page.eval_on_selector_all(
            "#chat-log .msg.agent, #chat-log .msg.error",
            "els => els.map(e => ({text: e.firstChild.textContent, label: e.dataset.label || '', "
            "kind: e.className}))")

    def show(self, image: Path) -> None:
        """Put an image in front of the fake camera and wait until the page sees it."""
        assert self.camera is not None
        write_y4m(self.camera, image)
        generation = self.page.evaluate("window.fastvg.cameraGeneration")
        self.page.click("#camera-restart")
        self.page.wait_for_function(f"window.fastvg.cameraGeneration > {generation}", timeout=15000)
        want = mean_rgb(image)
        deadline = time.monotonic() + 10
        while True:
            got = self.page.evaluate(VIDEO_MEAN_JS)
            if got is not None and np.linalg.norm(np.asarray(got) - want) < 3:
                return
            assert time.monotonic() < deadline, f"the page never showed {image.name} (mean {got} vs {want})"
            time.sleep(0.05)

    def answer_to(self, action) -> dict[str, str]:
        """Do something that sends an utterance; return the agent's reply as shown in the chat."""
        n = len(self.agent_messages())
        action()
        self.page.wait_for_function(
            f"document.querySelectorAll('#chat-log .msg.agent, #chat-log .msg.error').length > {n}",
            timeout=60000)
        return self.agent_messages()[n]

    def teach(self, label: str) -> dict[str, str]:
        def act() -> None:
            self.page.fill("#teach-label", label)
            self.page.click("#teach-button")
        return self.answer_to(act)

    def ask(self) -> dict[str, str]:
        return self.answer_to(lambda: self.page.click("#ask-button"))


def test_teach_three_labels_in_the_browser_then_ask(web, chromium, tmp_path):
    srv, agent = web
    camera = tmp_path / "camera.y4m"
    write_y4m(camera, sota_path(LABELS[0], 0))
    browser = chromium.launch(executable_path=str(CHROMIUM), headless=True,
                              args=[*BROWSER_ARGS, "--use-fake-device-for-media-stream",
                                    f"--use-file-for-fake-video-capture={camera}"])
    try:
        page = Page(browser.new_page(viewport={"width": 1280, "height": 860}), camera)
        page.page.goto(srv.url + "/")
        page.page.wait_for_function("window.fastvg.wsReady && window.fastvg.source === 'camera'", timeout=15000)
        assert page.page.is_hidden("#camera-notice")

        for label in LABELS:
            for i in TAUGHT:
                page.show(sota_path(label, i))
                reply = page.teach(label)
                want = f"I am learning {label}." if i == 4 else f"Please, show me more examples of {label}."
                assert reply["text"] == want, reply
        assert agent.memory.labels() == {lbl: 5 for lbl in LABELS}
        page.page.wait_for_function("document.querySelectorAll('#labels .card .badge.learned').length === 3")

        # an apple it has never seen: live guesses and the chat both name it
        page.show(sota_path("apple", UNTAUGHT))
        try:
            page.page.wait_for_function(
                "window.fastvg.predictions.length === 3 && window.fastvg.predictions[0].label === 'apple' && "
                "performance.now() - window.fastvg.predictedAt < 1000", timeout=20000)
        except PlaywrightTimeout:
            raise AssertionError("the live guesses never named the apple: " + page.page.evaluate(
                "JSON.stringify(window.fastvg.predictions)")) from None
        reply = page.ask()
        assert reply["label"] == "apple", reply
        assert re.fullmatch(r"(This is|I think this is) an apple\. Am I right\?", reply["text"]), reply

        # the live guesses keep coming while a label is known: at least 5 a second
        n0, t0 = page.page.evaluate("[window.fastvg.predictionCount, performance.now()]")
        page.page.wait_for_timeout(2000)
        n1, t1 = page.page.evaluate("[window.fastvg.predictionCount, performance.now()]")
        rate = (n1 - n0) / ((t1 - t0) / 1000)
        print(f"live guesses: {rate:.1f} per second")
        assert rate >= 5.0, f"live guesses came {rate:.2f} times a second; the page needs at least 5"

        yes = page.answer_to(lambda: (page.page.fill("#chat-input", "yes"), page.page.press("#chat-input", "Enter")))
        assert yes["text"] == "Great!"
        assert agent.memory.count("apple") == 6
        ARTIFACTS.mkdir(exist_ok=True)
        page.page.screenshot(path=str(ARTIFACTS / "web-browser.png"))
        undo = page.answer_to(lambda: page.page.click("#undo-button"))
        assert undo["text"] == "OK, I have removed the last example of apple."
        assert agent.memory.count("apple") == 5
        assert page.errors == []
    finally:
        browser.close()


def test_page_without_camera_offers_image_upload(web, chromium, tmp_path):
    srv, agent = web
    browser = chromium.launch(executable_path=str(CHROMIUM), headless=True, args=BROWSER_ARGS)
    try:
        page = Page(browser.new_page(viewport={"width": 1100, "height": 800}), None)
        page.page.goto(srv.url + "/")
        page.page.wait_for_function("window.fastvg.wsReady && window.fastvg.cameraError !== null", timeout=15000)
        assert "No camera" in page.page.inner_text("#camera-notice")
        for i in TAUGHT:
            page.page.set_input_files("#image-file", str(sota_path("banana", i)))
            page.page.wait_for_function(f"window.fastvg.image && window.fastvg.image.src && "
                                        f"document.getElementById('camera-notice').textContent.includes('banana{i}')")
            reply = page.teach("banana")
            assert reply["text"].endswith("banana."), reply
        assert agent.memory.count("banana") == 5
        stored = agent.memory.examples("banana")[0]
        assert (stored.width, stored.height) == (224, 224)
        page.page.wait_for_function("document.querySelector('#labels .card .badge.learned') !== null")
        assert page.page.inner_text("#labels .card[data-label=banana] .count") == "5 examples"

        with page.page.expect_download() as download:
            page.page.click("#export")
        exported = tmp_path / "exported.zip"
        download.value.save_as(exported)

        # the label card's actions: rename, see the examples, remove one, forget
        page.page.on("dialog", lambda d: d.accept("yellow fruit") if d.type == "prompt" else d.accept())
        page.page.click("#labels .card[data-label=banana] >> button:text-is('Rename')")
        page.page.wait_for_selector("#labels .card[data-label=yellow_fruit]")
        assert agent.memory.labels() == {"yellow_fruit": 5}
        page.page.click("#labels .card[data-label=yellow_fruit] >> button:text-is('Examples')")
        page.page.wait_for_function("document.querySelectorAll('#examples .example').length === 5")
        page.page.click("#examples .example >> nth=0 >> button")
        page.page.wait_for_function("document.querySelectorAll('#examples .example').length === 4")
        assert page.page.inner_text("#labels .card[data-label=yellow_fruit] .badge") == "learning 4/5"
        page.page.click("#labels .card[data-label=yellow_fruit] >> button:text-is('Forget')")
        page.page.wait_for_function("document.querySelectorAll('#labels .card').length === 0")
        assert agent.memory.labels() == {}

        page.page.set_input_files("#import-file", str(exported))  # the zip exported before brings banana back
        page.page.wait_for_selector("#labels .card[data-label=banana] .badge.learned")
        assert agent.memory.labels() == {"banana": 5}
        assert page.errors == []
    finally:
        browser.close()


def test_page_uses_the_server_camera(web_with_camera, chromium):
    srv, agent = web_with_camera
    browser = chromium.launch(executable_path=str(CHROMIUM), headless=True, args=BROWSER_ARGS)
    try:
        page = Page(browser.new_page(viewport={"width": 1100, "height": 800}), None)
        page.page.goto(srv.url + "/")
        page.page.wait_for_function("window.fastvg.wsReady && "
                                    "document.querySelector('#camera-select option[value=server]') !== null")
        page.page.select_option("#camera-select", "server")
        page.page.wait_for_function("window.fastvg.source === 'server' && window.fastvg.serverFrame !== null")
        for label in ("apple", "laptop"):
            for i in TAUGHT:
                reply = page.teach(label)
                assert reply["text"] == (f"I am learning {label}." if i == 4
                                         else f"Please, show me more examples of {label}.")
        reply = page.ask()  # about the frame the server camera shows now: the untaught laptop
        assert reply["label"] == "laptop", reply
        assert agent.memory.labels() == {"apple": 5, "laptop": 5}
        first = agent.memory.examples("apple")[0]
        assert np.array_equal(agent.memory.load_image(first), np.asarray(Image.open(sota_path("apple", 0)).convert("RGB")))
        assert page.errors == []
    finally:
        browser.close()


SPEECH_STUB = """() => {
  window.__spoken = [];
  Object.defineProperty(window, 'speechSynthesis', {configurable: true, value: {
    speak: (u) => window.__spoken.push(u.text), cancel: () => {}, getVoices: () => []}});
}"""


def test_replies_are_spoken_only_when_asked(web, chromium):
    """With "speak replies" ticked every reply goes to speech synthesis (stubbed: headless Chromium has no
    voices); unticked, nothing is spoken."""
    srv, _agent = web
    browser = chromium.launch(executable_path=str(CHROMIUM), headless=True, args=BROWSER_ARGS)
    try:
        page = Page(browser.new_page(viewport={"width": 1100, "height": 800}), None)
        page.page.add_init_script(f"({SPEECH_STUB})()")
        page.page.goto(srv.url + "/")
        page.page.wait_for_function("window.fastvg.wsReady && window.fastvg.cameraError !== null", timeout=15000)
        page.page.set_input_files("#image-file", str(sota_path("banana", 0)))
        page.page.wait_for_function("document.getElementById('camera-notice').textContent.includes('banana0')")
        quiet = page.teach("banana")
        assert page.page.evaluate("window.__spoken") == []
        page.page.check("#speak")
        loud = page.teach("banana")
        assert page.page.evaluate("window.__spoken") == [loud["text"]]
        assert quiet["text"] == loud["text"] == "Please, show me more examples of banana."
        assert page.errors == []
    finally:
        browser.close()


def test_api_docs_page_renders_offline(web, chromium):
    """/docs is Swagger UI from the installed fastapi-swagger files: it renders the API in a real browser, and
    every request it makes stays on this server (no CDN)."""
    srv, _agent = web
    browser = chromium.launch(executable_path=str(CHROMIUM), headless=True, args=BROWSER_ARGS)
    try:
        page = browser.new_page(viewport={"width": 1100, "height": 800})
        requested: list[str] = []
        page.on("request", lambda r: requested.append(r.url))
        errors: list[str] = []
        page.on("pageerror", lambda e: errors.append(str(e)))
        page.goto(srv.url + "/docs")
        page.wait_for_selector(".swagger-ui .info .title", timeout=30000)
        assert "fastvg" in page.inner_text(".swagger-ui .info .title")
        page.wait_for_selector(".opblock-summary-path[data-path='/api/recognise']", timeout=30000)
        assert requested and all(u.startswith(srv.url) for u in requested if not u.startswith("data:")), requested
        assert errors == []
    finally:
        browser.close()
