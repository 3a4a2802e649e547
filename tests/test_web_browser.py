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

pytest.importorskip(
    "playwright", reason="needs playwright: pip install -e '.[test]' (the browser is Debian's chromium)"
)

# isort: split
from playwright.sync_api import Error as PlaywrightError
from playwright.sync_api import TimeoutError as PlaywrightTimeout

from conftest import REPO, sota_path

CHROMIUM = Path("/usr/bin/chromium")
ARTIFACTS = REPO / "test-artifacts"

#: The marks of every browser test module (this one's and test_web_browser_grounding's).
BROWSER_MARKS = [
    pytest.mark.browser,
    pytest.mark.usefixtures("one_torch_thread"),
    pytest.mark.skipif(
        not CHROMIUM.exists(),
        reason="needs Debian chromium at /usr/bin/chromium (scripts/setup.d/chromium.sh installs it)",
    ),
]
pytestmark = BROWSER_MARKS

LABELS = ("apple", "banana", "laptop")
TAUGHT = range(5)
UNTAUGHT = 6
BROWSER_ARGS = [
    "--no-sandbox",
    "--disable-gpu",
    "--disable-background-networking",
    "--disable-component-update",
    "--disable-sync",
    "--no-first-run",
    "--use-fake-ui-for-media-stream",
]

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


def wait_js(page, expression: str, timeout: float = 30000) -> None:
    """Wait until a JavaScript expression is truthy in the page, polling with page.evaluate.

    Not page.wait_for_function: its polling evaluates a string inside the page, which the server's
    Content-Security-Policy (script-src 'self', no 'unsafe-eval') rightly refuses; page.evaluate goes
    through the DevTools protocol instead, so the page runs under its real CSP in every test.
    """
    deadline = time.monotonic() + timeout / 1000
    while True:
        try:
            if page.evaluate(expression):
                return
        except PlaywrightError as exc:  # a reload or navigation in progress: try again
            if "context was destroyed" not in str(exc) and "navigation" not in str(exc).lower():
                raise
        if time.monotonic() > deadline:
            raise PlaywrightTimeout(f"waited {timeout / 1000:.0f} s for: {expression}")
        time.sleep(0.05)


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


def serving(memory: Path, encoder, camera=None, calibrated: bool = False):
    """A server in a thread over a new memory; yields (server, agent).

    calibrated=False (the default here): the dialogue's fixed tier bounds, so a test can say which words a
    score gets; a memory of five examples a label is too small for its own confidence model, which would
    only ever say "I am not sure" (fastvg.fewshot.calibration).
    """
    from fastvg.agent import Agent
    from fastvg.config import DialogueSettings, Settings
    from fastvg.interfaces.web.app import WebSettings, create_app
    from fastvg.interfaces.web.server import background_server

    settings = WebSettings()
    with Agent.open(memory, Settings(dialogue=DialogueSettings(calibrated=calibrated)), encoder=encoder) as agent:
        app = create_app(agent, settings, camera)
        with background_server(app, settings) as srv:
            yield srv, agent
        if app.state.web.camera is not None:
            app.state.web.camera.close()


@pytest.fixture
def web(tmp_path, plumbing_encoder, sota):
    yield from serving(tmp_path / "memory", plumbing_encoder)


@pytest.fixture
def web_efficientnet(tmp_path, encoder, sota):
    """A server with the real encoder (the model export needs EfficientNet-Lite; the plumbing encoder has none)
    and the memory's own confidence model, which the export includes."""
    yield from serving(tmp_path / "memory", encoder, calibrated=True)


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
def chromium():
    """Playwright's Chromium. Its pages run under the server's Content-Security-Policy: the tests wait with
    wait_js (page.evaluate through the DevTools protocol), not wait_for_function, whose string predicates
    Playwright runs with eval, which the policy forbids (no 'unsafe-eval'); axe-core goes in the same way.
    (tests/test_web_api.py::test_page_and_docs_work_under_their_content_security_policy checks the policy.)"""
    from playwright.sync_api import sync_playwright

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
            "els => els.map(e => ({text: e.firstChild.textContent, label: e.dataset.label || '', kind: e.className}))",
        )

    def show(self, image: Path) -> None:
        """Put an image in front of the fake camera and wait until the page sees it."""
        assert self.camera is not None
        write_y4m(self.camera, image)
        generation = self.page.evaluate("window.fastvg.cameraGeneration")
        self.page.click("#camera-restart")
        wait_js(self.page, f"window.fastvg.cameraGeneration > {generation}", timeout=15000)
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
        wait_js(
            self.page,
            f"document.querySelectorAll('#chat-log .msg.agent, #chat-log .msg.error').length > {n}",
            timeout=60000,
        )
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
    browser = chromium.launch(
        executable_path=str(CHROMIUM),
        headless=True,
        args=[*BROWSER_ARGS, "--use-fake-device-for-media-stream", f"--use-file-for-fake-video-capture={camera}"],
    )
    try:
        page = Page(browser.new_page(viewport={"width": 1280, "height": 860}), camera)
        page.page.goto(srv.url + "/")
        wait_js(page.page, "window.fastvg.wsReady && window.fastvg.source === 'camera'", timeout=15000)
        assert page.page.is_hidden("#camera-notice")

        for label in LABELS:
            for i in TAUGHT:
                page.show(sota_path(label, i))
                reply = page.teach(label)
                want = f"I am learning {label}." if i == 4 else f"Please, show me more examples of {label}."
                assert reply["text"] == want, reply
        assert agent.memory.labels() == {lbl: 5 for lbl in LABELS}
        wait_js(page.page, "document.querySelectorAll('#labels .card .badge.learned').length === 3")

        # an apple it has never seen: live guesses and the chat both name it
        page.show(sota_path("apple", UNTAUGHT))
        try:
            wait_js(
                page.page,
                "window.fastvg.predictions.length === 3 && window.fastvg.predictions[0].label === 'apple' && "
                "performance.now() - window.fastvg.predictedAt < 1000",
                timeout=20000,
            )
        except PlaywrightTimeout:
            raise AssertionError(
                "the live guesses never named the apple: "
                + page.page.evaluate("JSON.stringify(window.fastvg.predictions)")
            ) from None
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
        page.page.evaluate("window.scrollTo(0, 0)")
        page.page.wait_for_timeout(300)  # a frame drawn after the scroll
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
        wait_js(page.page, "window.fastvg.wsReady && window.fastvg.cameraError !== null", timeout=15000)
        assert "No camera" in page.page.inner_text("#camera-notice")
        for i in TAUGHT:
            page.page.set_input_files("#image-file", str(sota_path("banana", i)))
            wait_js(
                page.page,
                f"window.fastvg.image && window.fastvg.image.src && "
                f"document.getElementById('camera-notice').textContent.includes('banana{i}')",
            )
            reply = page.teach("banana")
            assert reply["text"].endswith("banana."), reply
        assert agent.memory.count("banana") == 5
        stored = agent.memory.examples("banana")[0]
        assert (stored.width, stored.height) == (224, 224)
        wait_js(page.page, "document.querySelector('#labels .card .badge.learned') !== null")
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
        wait_js(page.page, "document.querySelectorAll('#examples .example').length === 5")
        page.page.click("#examples .example >> nth=0 >> button")
        wait_js(page.page, "document.querySelectorAll('#examples .example').length === 4")
        assert page.page.inner_text("#labels .card[data-label=yellow_fruit] .badge") == "learning 4/5"
        page.page.click("#labels .card[data-label=yellow_fruit] >> button:text-is('Forget')")
        wait_js(page.page, "document.querySelectorAll('#labels .card').length === 0")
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
        wait_js(
            page.page, "window.fastvg.wsReady && document.querySelector('#camera-select option[value=server]') !== null"
        )
        page.page.select_option("#camera-select", "server")
        wait_js(page.page, "window.fastvg.source === 'server' && window.fastvg.serverFrame !== null")
        for label in ("apple", "laptop"):
            for i in TAUGHT:
                reply = page.teach(label)
                assert reply["text"] == (
                    f"I am learning {label}." if i == 4 else f"Please, show me more examples of {label}."
                )
        reply = page.ask()  # about the frame the server camera shows now: the untaught laptop
        assert reply["label"] == "laptop", reply
        assert agent.memory.labels() == {"apple": 5, "laptop": 5}
        first = agent.memory.examples("apple")[0]
        assert np.array_equal(
            agent.memory.load_image(first), np.asarray(Image.open(sota_path("apple", 0)).convert("RGB"))
        )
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
        wait_js(page.page, "window.fastvg.wsReady && window.fastvg.cameraError !== null", timeout=15000)
        page.page.set_input_files("#image-file", str(sota_path("banana", 0)))
        wait_js(page.page, "document.getElementById('camera-notice').textContent.includes('banana0')")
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


# ---------------------------------------------------------------- the page for everyone (issue 15)
PHONE = {"width": 390, "height": 844}
DESKTOP = {"width": 1280, "height": 800}
AXE = Path(os.environ.get("FASTVG_AXE_JS", REPO / ".cache" / "npm" / "node_modules" / "axe-core" / "axe.min.js"))
AXE_MISSING = "needs axe-core (bash scripts/setup.d/axe.sh installs it from npm into .cache/npm)"
WCAG_AA = ["wcag2a", "wcag2aa", "wcag21a", "wcag21aa"]
DOCS_IMG = REPO / "docs" / "img"


def axe_violations(page) -> list[str] | None:
    """axe-core's WCAG 2.1 AA violations on the page as it is now (None when axe-core is not installed)."""
    if not AXE.exists():
        return None
    if not page.evaluate("typeof window.axe !== 'undefined'"):
        # through the DevTools protocol: the page's CSP refuses an injected <script> (as it should)
        page.evaluate(AXE.read_text(encoding="utf-8") + "\n;undefined")
    return page.evaluate(
        """async (tags) => {
      const r = await axe.run(document, {runOnly: {type: 'tag', values: tags}});
      return r.violations.map(v => `${v.id}: ${v.nodes.map(n => n.target.join(' ')).join(', ')}`);
    }""",
        WCAG_AA,
    )


def assert_accessible(page) -> None:
    found = axe_violations(page)
    assert not found, f"axe-core (WCAG 2.1 AA) found: {found}"


def small_targets(page) -> list[str]:
    """Visible controls smaller than 44 x 44 CSS pixels (a checkbox counts by its label)."""
    return page.evaluate("""() => [...document.querySelectorAll(
        'button, input:not([type=checkbox]), select, label.inline')]
      .filter(e => e.offsetParent !== null && !e.closest('.sr-only'))
      .map(e => [e.id || e.getAttribute('aria-label') || e.textContent.trim(), e.getBoundingClientRect()])
      .filter(([, r]) => r.width > 0 && (r.height < 44 || r.width < 44))
      .map(([name, r]) => `${name} ${Math.round(r.width)}x${Math.round(r.height)}`)""")


def launch(chromium, camera: Path | None = None):
    args = list(BROWSER_ARGS)
    if camera is not None:
        args += ["--use-fake-device-for-media-stream", f"--use-file-for-fake-video-capture={camera}"]
    return chromium.launch(executable_path=str(CHROMIUM), headless=True, args=args)


def focus_by_tab(page, element_id: str, limit: int = 80) -> None:
    """Press Tab until the element has the focus: it is reachable with the keyboard alone."""
    page.evaluate("document.activeElement && document.activeElement.blur()")
    for _ in range(limit):
        page.keyboard.press("Tab")
        if page.evaluate("document.activeElement && document.activeElement.id") == element_id:
            return
    raise AssertionError(f"#{element_id} cannot be reached with Tab")


def focus_by_tab_name(page, name: str, limit: int = 120) -> None:
    """Press Tab until the focused control's accessible name (aria-label or text) is name."""
    page.evaluate("document.activeElement && document.activeElement.blur()")
    for _ in range(limit):
        page.keyboard.press("Tab")
        got = page.evaluate(
            "(() => { const e = document.activeElement; "
            "return e ? (e.getAttribute('aria-label') || e.textContent.trim()) : null; })()"
        )
        if got == name:
            return
    raise AssertionError(f"no control named {name!r} can be reached with Tab")


def choose_files_by_keyboard(page, button_id: str, input_id: str, files) -> None:
    """Tab to a file button, press Enter: the button must open its file input (the picker is the browser's;
    headless Chromium opens it for a key press only some of the time, so the input's click() is recorded
    and the files are then set on it)."""
    focus_by_tab(page, button_id)
    page.evaluate(
        "window.__picked = []; HTMLInputElement.prototype.click = function () { window.__picked.push(this.id); }"
    )
    page.keyboard.press("Enter")
    wait_js(page, f"window.__picked.includes('{input_id}')", timeout=5000)
    page.set_input_files(f"#{input_id}", files)


def test_phone_hold_to_teach_answer_beside_the_camera_accessible(web, chromium, tmp_path):
    """390 x 844: no sideways scroll, 44 px targets, holding the button stores a burst, the answer and the
    camera are on screen together with Yes / No, the overlay speaks the chat's words, axe-core finds nothing."""
    srv, agent = web
    camera = tmp_path / "camera.y4m"
    write_y4m(camera, sota_path("apple", 0))
    browser = launch(chromium, camera)
    try:
        page = Page(browser.new_page(viewport=PHONE, device_scale_factor=2, is_mobile=True, has_touch=True), camera)
        p = page.page
        p.goto(srv.url + "/")
        wait_js(p, "window.fastvg.wsReady && window.fastvg.source === 'camera'", timeout=15000)
        assert p.evaluate("document.documentElement.scrollWidth") <= PHONE["width"]
        p.set_viewport_size({"width": 360, "height": 740})  # the narrowest phone the layout is for
        assert p.evaluate("document.documentElement.scrollWidth") <= 360
        p.set_viewport_size(PHONE)
        assert "Five examples" in p.inner_text("#chat-log .greeting")
        assert small_targets(p) == []
        assert_accessible(p)

        # hold to teach: a burst of frames stored while the button is held, one summary in the chat
        p.fill("#teach-label", "apple")
        box = p.locator("#hold-button").bounding_box()
        p.mouse.move(box["x"] + box["width"] / 2, box["y"] + box["height"] / 2)
        p.mouse.down()
        wait_js(p, "window.fastvg.heldStored >= 6", timeout=30000)
        p.mouse.up()
        wait_js(p, "!window.fastvg.holding && document.querySelector('#labels .badge.learned')")
        held = agent.memory.count("apple")
        assert held >= 6
        assert p.locator("#chat-log .msg.agent").count() == 1  # summarised, not one reply per frame
        assert f"Stored {held} pictures of apple" in p.inner_text("#chat-log")

        page.show(sota_path("apple", UNTAUGHT))
        wait_js(
            p, "window.fastvg.predictions.length && performance.now() - window.fastvg.predictedAt < 1000", timeout=20000
        )
        reply = page.ask()
        assert re.fullmatch(r"(This is|I think this is) an apple\. Am I right\?", reply["text"]), reply
        # the overlay says the chat's words (without its question) in a box that fits, at a legible size
        overlay = p.evaluate("window.fastvg.overlay")
        assert reply["text"].startswith(overlay["lines"][0].rsplit(" ", 1)[0]), overlay
        x, y, w, h = overlay["box"]
        assert overlay["widest"] <= w and x + w <= overlay["canvas"][0] and y + h <= overlay["canvas"][1]
        assert overlay["fontPx"] >= 16
        wait_js(p, "document.getElementById('live-guess').textContent.includes('apple')", timeout=10000)
        # camera and the latest answer (with Yes / No, and "What is this?") on screen together, at the top
        assert p.is_visible("#yes-button") and p.is_visible("#no-button")
        p.evaluate("window.scrollTo(0, 0)")
        for sel in ("#view", "#answer", "#yes-button", "#ask-button"):
            r = p.locator(sel).bounding_box()
            assert r["y"] >= 0 and r["y"] + r["height"] <= PHONE["height"], (sel, r)
        assert p.evaluate("document.documentElement.scrollWidth") <= PHONE["width"]
        ARTIFACTS.mkdir(exist_ok=True)
        p.screenshot(path=str(ARTIFACTS / "web-phone.png"))
        yes = page.answer_to(lambda: p.click("#yes-button"))
        assert yes["text"] == "Great!" and agent.memory.count("apple") == held + 1
        assert p.is_hidden("#answer-actions")
        assert small_targets(p) == []
        assert_accessible(p)
        assert page.errors == []
    finally:
        browser.close()


def test_keyboard_only_files_import_export_undo_and_model(web_efficientnet, chromium, tmp_path):
    """Everything by keyboard at 1280 x 800: show an image, teach from several files, export, forget and undo,
    rename with a note in the chat, import; distinct names for each card's buttons; the exported ONNX model
    gives the server's scores (within export.CONFIDENCE_TOLERANCE; its head's within 1e-4, see
    test_web_session.py); network errors in plain words."""
    import base64
    import zipfile

    import httpx
    import onnxruntime as ort

    from fastvg.export import CONFIDENCE_TOLERANCE

    srv, agent = web_efficientnet
    browser = launch(chromium)
    try:
        page = Page(browser.new_page(viewport=DESKTOP), None)
        p = page.page
        p.goto(srv.url + "/")
        wait_js(p, "window.fastvg.wsReady && window.fastvg.cameraError !== null", timeout=15000)

        choose_files_by_keyboard(p, "image-button", "image-file", str(sota_path("banana", 0)))
        wait_js(p, "document.getElementById('camera-notice').textContent.includes('banana0')")

        focus_by_tab(p, "teach-label")
        p.keyboard.type("banana")
        choose_files_by_keyboard(p, "add-files-button", "add-files", [str(sota_path("banana", i)) for i in range(1, 5)])
        wait_js(
            p, "document.getElementById('chat-log').textContent.includes('Added 4 images (banana 4)')", timeout=30000
        )
        # a folder: each image under its folder's name
        folder = tmp_path / "upload" / "apple"
        folder.mkdir(parents=True)
        for i in TAUGHT:
            (folder / f"apple{i}.png").write_bytes(sota_path("apple", i).read_bytes())
        p.set_input_files("#add-folder", str(folder))
        wait_js(
            p, "document.getElementById('chat-log').textContent.includes('Added 5 images (apple 5)')", timeout=30000
        )
        focus_by_tab(p, "teach-button")
        p.keyboard.press("Enter")
        wait_js(p, "document.querySelectorAll('#labels .badge.learned').length === 2", timeout=30000)
        assert agent.memory.labels() == {"apple": 5, "banana": 5}
        names = p.eval_on_selector_all("#labels .card button", "bs => bs.map(b => b.getAttribute('aria-label'))")
        assert len(set(names)) == len(names) == 6 and "Forget banana" in names

        # pointing by keyboard: Tab to the picture, an arrow moves the point (announced), Enter asks about it
        focus_by_tab(p, "view")
        p.keyboard.press("ArrowLeft")
        wait_js(p, "document.getElementById('point-status').textContent.startsWith('Pointing at the middle')")
        p.keyboard.press("Enter")
        wait_js(p, "window.fastvg.lastReply && window.fastvg.lastReply.intent === 'ask'", timeout=30000)
        assert p.evaluate("window.fastvg.lastReply.box") is not None  # the reply is about the region pointed at

        focus_by_tab(p, "export")
        with p.expect_download() as download:
            p.keyboard.press("Enter")
        exported = tmp_path / "exported.zip"
        download.value.save_as(exported)
        wait_js(p, "document.getElementById('chat-log').textContent.includes('Saved the images')")

        focus_by_tab(p, "export-model")
        with p.expect_download() as download:
            p.keyboard.press("Enter")
        model_zip = tmp_path / "model.zip"
        download.value.save_as(model_zip)
        z = zipfile.ZipFile(model_zip)
        labels = z.read("labels.txt").decode().splitlines()
        session = ort.InferenceSession(z.read("model.onnx"), providers=["CPUExecutionProvider"])
        with httpx.Client(base_url=srv.url, timeout=60) as c:
            for label, i in (("apple", 9), ("banana", 9), ("laptop", 9)):
                pixels = np.asarray(Image.open(sota_path(label, i)).convert("RGB"))
                got = session.run(["scores"], {"image": pixels[None]})[0][0]
                served = c.post("/api/recognise", files={"image": ("f.png", sota_path(label, i).read_bytes())}).json()
                want = {q["label"]: q["score"] for q in served["predictions"]}
                assert np.max(np.abs(got - np.array([want[lbl] for lbl in labels]))) < CONFIDENCE_TOLERANCE

        # forget by keyboard, then Undo in the toast brings every example back
        focus_by_tab_name(p, "Forget banana")
        p.keyboard.press("Enter")
        p.wait_for_selector("#toast:not([hidden])")
        assert agent.memory.labels() == {"apple": 5}
        assert "Forgot banana (5 examples)." in p.inner_text("#chat-log")
        focus_by_tab(p, "toast-undo")
        p.keyboard.press("Enter")
        wait_js(
            p,
            "document.getElementById('chat-log').textContent.includes('Undone: 5 examples of banana')"
            " || document.querySelector('#chat-log .msg.error:last-child')",
            timeout=30000,
        )
        assert agent.memory.labels() == {"apple": 5, "banana": 5}, p.inner_text("#chat-log")
        p.wait_for_selector("#labels .card[data-label=banana] .badge.learned")

        p.on("dialog", lambda d: d.accept("yellow fruit"))
        focus_by_tab_name(p, "Rename banana")
        p.keyboard.press("Enter")
        p.wait_for_selector("#labels .card[data-label=yellow_fruit]")
        assert "Renamed banana to yellow fruit (5 examples)." in p.inner_text("#chat-log")
        assert p.input_value("#teach-label") == "yellow fruit"

        focus_by_tab_name(p, "Forget yellow fruit")
        p.keyboard.press("Enter")
        wait_js(p, "document.querySelectorAll('#labels .card').length === 1")
        choose_files_by_keyboard(p, "import-button", "import-file", str(exported))
        p.wait_for_selector("#labels .card[data-label=banana] .badge.learned")
        assert agent.memory.labels() == {"apple": 5, "banana": 5}
        assert "Imported 5 examples from exported.zip (5 already known)" in p.inner_text("#chat-log")
        assert_accessible(p)

        # images dropped on the camera are stored under the typed name
        p.fill("#teach-label", "cup")
        dropped = [base64.b64encode(sota_path("cup", i).read_bytes()).decode() for i in range(2)]
        p.evaluate(
            """(pngs) => {
          const dt = new DataTransfer();
          pngs.forEach((b64, i) => dt.items.add(new File([Uint8Array.from(atob(b64), c => c.charCodeAt(0))],
                                                         `cup${i}.png`, {type: 'image/png'})));
          document.getElementById('view-box').dispatchEvent(
            new DragEvent('drop', {dataTransfer: dt, bubbles: true, cancelable: true}));
        }""",
            dropped,
        )
        wait_js(p, "document.getElementById('chat-log').textContent.includes('Added 2 images (cup 2)')", timeout=30000)
        assert agent.memory.count("cup") == 2
        # hold to teach by keyboard: Space held on the button
        focus_by_tab(p, "hold-button")
        p.keyboard.down(" ")
        wait_js(p, "window.fastvg.heldStored >= 3", timeout=30000)
        p.keyboard.up(" ")
        wait_js(
            p,
            "!window.fastvg.holding && document.getElementById('chat-log').textContent"
            ".includes('of cup while the button was held')",
            timeout=30000,
        )
        assert agent.memory.count("cup") >= 5

        # a network failure reads as words, not "Failed to fetch"
        p.route("**/api/export", lambda route: route.abort())
        p.click("#export")
        wait_js(p, "document.querySelector('#chat-log .msg.error:last-child')")
        assert "can't reach the fastvg server" in p.inner_text("#chat-log .msg.error >> nth=-1")
        ARTIFACTS.mkdir(exist_ok=True)
        p.screenshot(path=str(ARTIFACTS / "web-desktop.png"))
        assert [e for e in page.errors if "ERR_FAILED" not in e] == []
    finally:
        browser.close()


def test_two_tabs_have_their_own_dialogue_and_a_reload_keeps_the_chat(web, chromium):
    """Each tab its own dialogue over the shared memory; "yes" after "I don't know" is no dead end; a reload
    keeps the chat and the question pending; a dropped connection shows a reconnect state and recovers."""
    srv, agent = web
    browser = launch(chromium)
    try:
        context = browser.new_context(viewport=DESKTOP)
        a, b = Page(context.new_page(), None), Page(context.new_page(), None)
        for tab in (a, b):
            tab.page.goto(srv.url + "/")
            wait_js(tab.page, "window.fastvg.wsReady && window.fastvg.cameraError !== null", timeout=15000)
            tab.page.set_input_files("#image-file", str(sota_path("apple", 0)))
            wait_js(tab.page, "document.getElementById('camera-notice').textContent.includes('apple0')")
        assert a.page.evaluate("window.fastvg.session") != b.page.evaluate("window.fastvg.session")

        dont_know = a.ask()
        assert dont_know["text"] == "I don't know what this is. Please, tell me."
        a.page.bring_to_front()
        wait_js(a.page, "window.fastvg.overlay.lines[0].startsWith('Teach me')", timeout=5000)
        reply = a.answer_to(lambda: (a.page.fill("#chat-input", "yes"), a.page.press("#chat-input", "Enter")))
        assert reply["text"] == 'Please, tell me its name: say "This is a/an X."'

        for i in TAUGHT:
            b.page.set_input_files("#image-file", str(sota_path("apple", i)))
            wait_js(b.page, f"document.getElementById('camera-notice').textContent.includes('apple{i}')")
            b.teach("apple")
        a.page.wait_for_timeout(200)
        asked = a.ask()  # tab a asks; tab b's next utterance is not an answer to it
        assert asked["text"].endswith("Am I right?")
        assert a.page.is_visible("#yes-button")
        b.page.set_input_files("#image-file", str(sota_path("banana", 0)))
        wait_js(b.page, "document.getElementById('camera-notice').textContent.includes('banana0')")
        assert b.teach("banana")["text"] == "Please, show me more examples of banana."

        a.page.reload()
        a.page.bring_to_front()
        wait_js(a.page, "window.fastvg.wsReady", timeout=15000)
        texts = [m["text"] for m in a.agent_messages()]
        assert texts[-1] == asked["text"] and dont_know["text"] in texts
        wait_js(a.page, "!document.getElementById('answer-actions').hidden", timeout=5000)  # the question is open
        assert a.page.inner_text("#answer-text") == asked["text"]
        yes = a.answer_to(lambda: (a.page.fill("#chat-input", "yes"), a.page.press("#chat-input", "Enter")))
        assert yes["text"] == "Great!"
        assert agent.memory.labels() == {"apple": 6, "banana": 1}

        # a dropped connection: the status and the overlay say so, then it comes back by itself
        a.page.evaluate("window.fastvg.ws.close()")
        wait_js(a.page, "document.getElementById('status').textContent.includes('Reconnecting')")
        # the overlay is drawn on animation frames, which a tab in the background does not get
        wait_js(a.page, "window.fastvg.overlay.lines[0].startsWith('Reconnecting')", timeout=5000)
        wait_js(a.page, "window.fastvg.wsReady", timeout=15000)
        wait_js(a.page, "document.getElementById('chat-log').textContent.includes('Connected to the server again')")
        assert a.errors == [] and b.errors == []
    finally:
        browser.close()


def test_overlay_says_dont_know_below_the_lowest_tier(web, chromium, tmp_path):
    """One label learned, an unlike object in front of the camera: the overlay shows "?" and "don't know" (never
    a bold label at 0.00), as the chat does."""
    srv, agent = web
    for i in TAUGHT:
        agent.learn("apple", np.asarray(Image.open(sota_path("apple", i)).convert("RGB")))
    camera = tmp_path / "camera.y4m"
    write_y4m(camera, sota_path("laptop", 0))
    browser = launch(chromium, camera)
    try:
        page = Page(browser.new_page(viewport=DESKTOP), camera)
        p = page.page
        p.goto(srv.url + "/")
        wait_js(
            p,
            "window.fastvg.wsReady && window.fastvg.source === 'camera' && window.fastvg.learned === 1",
            timeout=15000,
        )
        wait_js(p, "window.fastvg.overlay && window.fastvg.overlay.tier === 'unknown'", timeout=20000)
        assert p.evaluate("window.fastvg.overlay.lines") == ["? I don't know what this is"]
        assert p.evaluate("window.fastvg.predictions[0].score") < p.evaluate("window.fastvg.tiers.unsure")
        assert page.ask()["text"] == "I don't know what this is. Please, tell me."
        no = page.answer_to(lambda: (p.fill("#chat-input", "no"), p.press("#chat-input", "Enter")))
        assert no["text"].startswith("OK, never mind.")
        assert page.errors == []
    finally:
        browser.close()


@pytest.mark.skipif(not AXE.exists(), reason=AXE_MISSING)
def test_axe_core_is_installed_for_the_accessibility_checks():
    """The checks above run axe-core only when it is installed; this test says so when it is not."""
    assert AXE.stat().st_size > 100_000
