"""The page's server pieces: a dialogue per browser session, undo of removals, and the ONNX model export.

Images are SOTA frames (Cano Santín 2019, CC BY 4.0).
"""

from __future__ import annotations

import io
import os
import subprocess
import sys
import zipfile

import httpx
import numpy as np
import pytest
from PIL import Image

from conftest import REPO, sota_path
from fastvg.export import CONFIDENCE_TOLERANCE
from fastvg.vision.preprocess import encode_png

pytestmark = pytest.mark.usefixtures("one_torch_thread")


def png(label: str, i: int) -> bytes:
    return sota_path(label, i).read_bytes()


@pytest.fixture
def server(tmp_path, encoder, sota):
    """(base url, agent): a server in a thread over a new memory."""
    from fastvg.agent import Agent
    from fastvg.interfaces.web.app import WebSettings, create_app
    from fastvg.interfaces.web.server import BackgroundServer

    settings = WebSettings()
    with Agent.open(tmp_path / "memory", encoder=encoder) as agent:
        srv = BackgroundServer(create_app(agent, settings), settings).start()
        try:
            yield srv.url, agent
        finally:
            srv.stop()


def teach(c: httpx.Client, label: str, n: int = 5) -> None:
    for i in range(n):
        r = c.post("/api/examples", files={"image": ("f.png", png(label, i), "image/png")}, data={"label": label})
        assert r.status_code == 201, r.text


def say(c: httpx.Client, text: str, session: str | None = None, image: bytes | None = None) -> dict:
    data = {"text": text, **({"session": session} if session else {})}
    r = c.post("/api/chat", data=data, files={"image": ("f.png", image, "image/png")} if image else None)
    assert r.status_code == 200, r.text
    return r.json()


def test_each_session_has_its_own_dialogue_and_shares_the_memory(server):
    url, agent = server
    with httpx.Client(base_url=url, timeout=60) as c:
        teach(c, "apple")
        asked = say(c, "What is this?", "tab-one-123", png("apple", 7))
        assert asked["awaiting"] == "confirm" and asked["label"] == "apple"
        # another tab's first utterance is not taken as the answer to tab one's question
        other = say(c, "This is a banana.", "tab-two-456", png("banana", 0))
        assert other["text"] == "Please, show me more examples of banana."
        yes = say(c, "yes", "tab-one-123")  # "Great!" or, while the memory is too small to be sure, "updating"
        assert yes["text"] in ("Great!", "I am updating my systems on apple.") and agent.memory.count("apple") == 6
        assert say(c, "yes", "tab-two-456")["text"].startswith("Sorry, I didn't understand you. I did not ask")
        assert agent.memory.labels() == {"apple": 6, "banana": 1}


def test_forget_and_remove_can_be_undone_until_the_next_teaching(server):
    url, agent = server
    with httpx.Client(base_url=url, timeout=60) as c:
        teach(c, "apple")
        before = [np.asarray(agent.memory.load_image(e)) for e in agent.memory.examples("apple")]
        out = c.delete("/api/labels/apple").json()
        assert out["removed"] == 5 and out["undo"] and agent.memory.labels() == {}
        back = c.post(f"/api/undo/{out['undo']}").json()
        assert back["restored"] == 5 and agent.memory.labels() == {"apple": 5}
        after = [np.asarray(agent.memory.load_image(e)) for e in agent.memory.examples("apple")]
        assert all(np.array_equal(a, b) for a, b in zip(before, after))
        assert agent.learned_labels() == ["apple"]
        assert c.post(f"/api/undo/{out['undo']}").status_code == 410  # once only

        first = agent.memory.examples("apple")[0]
        removed = c.delete(f"/api/examples/{first.id}").json()
        teach(c, "banana", 1)  # teaching moves on: the removal is no longer undoable
        r = c.post(f"/api/undo/{removed['undo']}")
        assert r.status_code == 410 and "next example" in r.json()["message"]

        chat = say(c, "forget apple", "tab-one-123")
        assert chat["text"] == "I have forgotten apple." and chat["undo"]
        assert c.post(f"/api/undo/{chat['undo']}").json()["restored"] == 4
        assert agent.memory.labels() == {"apple": 4, "banana": 1}


def test_exported_model_gives_the_servers_scores(server, tmp_path):
    import onnxruntime as ort

    url, agent = server
    with httpx.Client(base_url=url, timeout=120) as c:
        r = c.get("/api/model/export")
        assert r.status_code == 400 and "Nothing is learned yet" in r.json()["message"]
        for label in ("apple", "banana", "laptop"):
            teach(c, label)
        r = c.get("/api/model/export")
        assert r.status_code == 200, r.text
        z = zipfile.ZipFile(io.BytesIO(r.content))
        assert set(z.namelist()) == {"model.onnx", "labels.txt", "run_model.py", "README.txt"}
        labels = z.read("labels.txt").decode().splitlines()
        assert labels == ["apple", "banana", "laptop"]
        session = ort.InferenceSession(z.read("model.onnx"), providers=["CPUExecutionProvider"])
        rng = np.random.default_rng(1)
        frames = [("apple", 8), ("banana", 9), ("laptop", 10), ("cup", 3)]
        noise = rng.integers(0, 256, (224, 224, 3), dtype=np.uint8)  # generated data, not SOTA
        shown = [np.asarray(Image.open(sota_path(label, i)).convert("RGB")) for label, i in frames] + [noise]
        for pixels in shown:
            got, head = session.run(["scores", "head_scores"], {"image": pixels[None]})
            served = c.post("/api/recognise", files={"image": ("f.png", encode_png(pixels), "image/png")}).json()
            want = {p["label"]: p["score"] for p in served["predictions"]}
            # the head's scores to 1e-4; the confidences to export.CONFIDENCE_TOLERANCE (float32 cancellation)
            assert np.max(np.abs(got[0] - np.array([want[lbl] for lbl in labels]))) < CONFIDENCE_TOLERANCE
            assert np.max(np.abs(head - agent.model.predict_proba(agent.encoder.encode([pixels])))) < 1e-4


def test_export_model_command_writes_a_runnable_bundle(tmp_path, sota):
    memory, out = tmp_path / "memory", tmp_path / "model"
    env = {**os.environ, "PYTHONPATH": str(REPO / "src"), "FASTVG_PROGRESS": "0"}

    def run(*args: str) -> subprocess.CompletedProcess:
        return subprocess.run([sys.executable, "-m", "fastvg", *args], capture_output=True, text=True, env=env)

    empty = run("memory", "export-model", str(out), "--memory", str(memory))
    assert empty.returncode != 0 and "Nothing is learned yet" in empty.stderr + empty.stdout
    folder = tmp_path / "images"
    for label in ("apple", "banana"):
        (folder / label).mkdir(parents=True)
        for i in range(5):
            (folder / label / f"{i}.png").write_bytes(png(label, i))
    assert run("memory", "import", str(folder), "--memory", str(memory)).returncode == 0
    done = run("memory", "export-model", str(out), "--memory", str(memory))
    assert done.returncode == 0, done.stderr
    assert "2 labels (apple, banana)" in done.stdout
    example = subprocess.run(
        [sys.executable, str(out / "run_model.py"), str(sota_path("banana", 9))], capture_output=True, text=True
    )
    assert example.returncode == 0 and example.stdout.split(": ")[1].startswith("banana"), example


def test_trash_and_sessions_are_bounded():
    """Generated data: the trash drops the oldest entries past its byte budget and refuses one that alone is
    larger; the session registry forgets the least recently used id past its limit."""
    from fastvg.agent import RemovedExample
    from fastvg.interfaces.web.session import Sessions, Trash

    item = RemovedExample("thing", np.zeros((100, 100, 3), np.uint8), "test")  # 30,000 bytes
    trash = Trash(max_bytes=70_000)
    first, second, third = (trash.keep("remove", [item]) for _ in range(3))
    assert trash.take(first) is None and trash.take(second) is not None and trash.take(second) is None
    assert trash.keep("forget", [item] * 3) is None and trash.keep("forget", []) is None
    assert trash.take(third) is not None

    sessions = Sessions(limit=2)
    a = sessions.get("tab-aaaaaaaa")
    b = sessions.get("tab-bbbbbbbb")
    assert sessions.get("tab-aaaaaaaa") is a  # used again: now the most recent
    sessions.get("tab-cccccccc")  # one too many: b, the least recently used, is forgotten
    assert sessions.get("tab-aaaaaaaa") is a and sessions.get("tab-bbbbbbbb") is not b
    assert not Sessions.valid("short") and not Sessions.valid("../../etc") and Sessions.valid(Sessions.new_id())


def test_exported_confidence_model_is_calibrations_own(tmp_path, encoder, sota, monkeypatch):
    """The graph's confidence part against fastvg.fewshot.calibration.ConfidenceModel.confidence itself, for a
    fitted model (a memory of three labels is too small to fit one, so its weights are given here)."""
    import onnxruntime as ort

    import fastvg.export as export
    from fastvg.agent import Agent
    from fastvg.fewshot.calibration import ConfidenceModel

    model = ConfidenceModel((0.9, 0.35, 0.2), -1.3, 0.9, 0.6, 0.3)
    monkeypatch.setattr(export, "_confidence_of", lambda agent: model.as_dict())
    monkeypatch.setattr(export, "_check", lambda data, agent, size: 0.0)  # the agent answers with its own model
    with Agent.open(tmp_path / "memory", encoder=encoder) as agent:
        for label in ("apple", "banana", "laptop"):
            for i in range(5):
                agent.learn(label, np.asarray(Image.open(sota_path(label, i)).convert("RGB")))
        bundle = export.export_model(agent)
        assert bundle.tiers == {"sure": 0.9, "likely": 0.6, "unsure": 0.3}
        session = ort.InferenceSession(bundle.onnx, providers=["CPUExecutionProvider"])
        rng = np.random.default_rng(2)
        frames = [np.asarray(Image.open(sota_path(label, 12)).convert("RGB")) for label in ("apple", "cup", "laptop")]
        frames.append(rng.integers(0, 256, (224, 224, 3), dtype=np.uint8))
        got, head = session.run(["scores", "head_scores"], {"image": np.stack(frames)})
        proba = agent.model.predict_proba(agent.encoder.encode(frames))
        assert np.max(np.abs(head - proba)) < 1e-4
        assert np.max(np.abs(got - model.confidence(proba))) < export.CONFIDENCE_TOLERANCE
