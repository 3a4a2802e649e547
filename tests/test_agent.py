"""A scripted tutoring session through the Python API, on real SOTA frames and real weights."""

import shutil

import numpy as np
import pytest

from conftest import sota_path
from fastvg import Agent
from fastvg.config import DialogueSettings, Settings
from fastvg.dialogue.policy import with_article
from fastvg.errors import InvalidImageError
from fastvg.vision.preprocess import load_image

TAUGHT = ["apple", "banana", "laptop", "book", "rubber_duck"]


def frame(label, i):
    return load_image(sota_path(label, i))


@pytest.fixture(scope="module")
def taught(tmp_path_factory, sota):
    """A memory taught 5 labels x 5 frames (images 0-4), every reply checked against SPEC 2.6."""
    root = tmp_path_factory.mktemp("taught") / "m"
    with Agent.open(root) as agent:
        for lbl in TAUGHT:
            spoken = lbl.replace("_", " ")
            article = "an" if spoken[0] in "aeiou" else "a"
            for i in range(5):
                reply = agent.respond(f"This is {article} {spoken}.", frame(lbl, i))
                expected = f"I am learning {spoken}." if i == 4 else f"Please, show me more examples of {spoken}."
                assert reply.text == expected
                assert reply.actions == (("store", "retrain") if i == 4 else ("store",))
            assert agent.learned_labels() == sorted(TAUGHT[: TAUGHT.index(lbl) + 1])
        reply = agent.respond("this is an apple", frame("apple", 5))
        assert reply.text == "I am updating my systems on apple."
        agent.respond("that is not what I said")  # back to 5 apples
        assert agent.known_labels() == {lbl: 5 for lbl in TAUGHT}
    return root


def open_copy(taught, tmp_path, **dialogue):
    shutil.copytree(taught, tmp_path / "m")
    settings = Settings(dialogue=DialogueSettings(**dialogue)) if dialogue else None
    return Agent.open(tmp_path / "m", settings=settings)


def test_untaught_frames_are_recognised(taught, tmp_path):
    with open_copy(taught, tmp_path) as agent:
        right = 0
        for lbl in TAUGHT:
            for i in range(10, 15):
                preds = agent.recognise(frame(lbl, i))
                assert [p.label for p in preds] == sorted(
                    [p.label for p in preds], key=lambda x: -dict((p.label, p.score) for p in preds)[x]
                )
                assert all(0.0 <= p.score <= 1.0 for p in preds) and len(preds) == 5
                right += preds[0].label == lbl
        assert right >= 20, f"only {right} of 25 untaught frames recognised"


def test_confident_answer_yes_and_no(taught, tmp_path):
    with open_copy(taught, tmp_path, sure=0.0, likely=0.0, unsure=0.0, calibrated=False) as agent:
        r = agent.respond("What's this?", frame("banana", 12))
        assert r.text == "This is a banana. Am I right?" and r.label == "banana"
        r = agent.respond("yes")
        assert r.text == "Great!" and r.actions == ("store",)  # kept, no retraining
        assert agent.known_labels()["banana"] == 6
        r = agent.respond("what is this?", frame("apple", 12))
        assert r.text == "This is an apple. Am I right?"
        assert agent.respond("no").text == "What is this, then?"
        r = agent.respond("a cup")
        assert r.text == "I didn't know about cup. Please, show me more examples of it."
        assert agent.known_labels()["cup"] == 1 and agent.known_labels()["apple"] == 5


def test_likely_tier_and_correction_to_known_label(taught, tmp_path):
    with open_copy(taught, tmp_path, sure=1.0, likely=0.0, unsure=0.0, calibrated=False) as agent:
        r = agent.respond("what is this", frame("laptop", 13))
        assert r.text == f"I think this is {with_article(r.label)}. Am I right?" and r.label in TAUGHT
        assert agent.respond("no").text == "What is this, then?"
        other = "book" if r.label != "book" else "apple"
        r = agent.respond(f"it is a {other}")
        assert r.text == f"I am updating my systems on {other}." and "retrain" in r.actions
        assert agent.known_labels()[other] == 6


def test_not_sure_tier_yes_updates(taught, tmp_path):
    with open_copy(taught, tmp_path, sure=1.0, likely=1.0, unsure=0.0, calibrated=False) as agent:
        r = agent.respond("what is this", frame("rubber_duck", 14))
        assert r.text == f"I am not sure. Is this {with_article(r.label)}?"
        guess = r.label.replace("_", " ")
        r = agent.respond("yes")
        assert r.text == f"I am updating my systems on {guess}." and "retrain" in r.actions


def test_dont_know_tier_then_new_label_learned_at_five(taught, tmp_path):
    with open_copy(taught, tmp_path, sure=1.0, likely=1.0, unsure=1.0, calibrated=False) as agent:
        for i in range(4):
            agent.respond("this is a cup", frame("cup", i))
        r = agent.respond("what is this", frame("cup", 4))
        assert r.text == "I don't know what this is. Please, tell me."
        assert agent.respond("the weather is nice today isn't it").text.startswith("Sorry, I didn't understand you.")
        r = agent.respond("this is a cup")
        assert r.text == "I didn't know about cup, but I am learning about it right now."
        assert "cup" in agent.learned_labels()


def test_forget_undo_and_forget_everything(taught, tmp_path):
    with open_copy(taught, tmp_path) as agent:
        assert agent.respond("forget the laptop").text == "I have forgotten laptop."
        assert "laptop" not in agent.known_labels()
        assert all(p.label != "laptop" for p in agent.recognise(frame("laptop", 15)))
        agent.respond("this is a pen", frame("pen", 0))
        assert agent.respond("wrong").text == "OK, I have removed the last example of pen."
        assert "pen" not in agent.known_labels()
        r = agent.respond("forget everything")
        assert "yes or no" in r.text and agent.known_labels()
        assert agent.respond("yes").text == "I have forgotten everything."
        assert agent.known_labels() == {} and agent.recognise(frame("apple", 0)) == []
        assert agent.memory.check().ok


def test_knowledge_survives_restart(taught, tmp_path):
    with open_copy(taught, tmp_path) as agent:
        agent.respond("this is a pen", frame("pen", 0))
        before = agent.recognise(frame("book", 16))
    with Agent.open(tmp_path / "m") as agent:
        assert agent.known_labels() == {**{lbl: 5 for lbl in TAUGHT}, "pen": 1}
        after = agent.recognise(frame("book", 16))
        assert [p.label for p in after] == [p.label for p in before]
        np.testing.assert_allclose([p.score for p in after], [p.score for p in before], atol=1e-5)


def test_bad_frames_are_clear_errors(taught, tmp_path):
    with open_copy(taught, tmp_path) as agent:
        with pytest.raises(InvalidImageError, match="empty"):
            agent.respond("this is an apple", np.zeros((0, 0, 3), np.uint8))
        with pytest.raises(InvalidImageError, match="uint8"):
            agent.respond("this is an apple", np.zeros((50, 50, 3), np.float64))
        assert agent.respond("this is an apple").text == "I can't see anything. Show me the object first."
        r = agent.respond("this is a " + "x" * 10_000, frame("apple", 0))
        assert "limit" in r.text and r.actions == ()
        r = agent.respond("this is ../x", frame("apple", 0))
        assert "slash" in r.text and r.actions == ()
        assert agent.known_labels() == {lbl: 5 for lbl in TAUGHT}
        assert agent.memory.check().ok


def test_open_runs_the_encoder_and_head_the_settings_name(tmp_path, monkeypatch):
    """Names live in Settings only: Agent.open(d, Settings(encoder=E)) runs E."""
    from fastvg import agent as agent_module
    from fastvg.vision.histogram import ColourHistogram

    asked: list[str] = []

    def fake_load(name: str) -> ColourHistogram:  # no 30 s ONNX export of lite2 in a unit test
        asked.append(name)
        enc = ColourHistogram()
        enc.name = name
        return enc

    monkeypatch.setattr(agent_module, "load_encoder", fake_load)
    settings = Settings(encoder="efficientnet-lite2-flip", head="lda", head_params={"shrinkage": 0.25})
    with Agent.open(tmp_path / "m", settings=settings) as agent:
        assert asked == ["efficientnet-lite2-flip"]
        assert agent.encoder.name == agent.settings.encoder == "efficientnet-lite2-flip"
        for i in range(5):
            agent.respond("this is an apple", np.full((32, 32, 3), 40 * i, dtype=np.uint8))
        assert agent.model.head.name == "lda" and agent.model.head.shrinkage == 0.25


def test_open_with_an_encoder_instance_records_its_name(tmp_path):
    from fastvg.vision.encoders import load_encoder

    enc = load_encoder("colour-histogram")
    with Agent.open(tmp_path / "m", Settings(head="prototype"), encoder=enc) as agent:
        assert agent.encoder is enc and agent.settings.encoder == "colour-histogram"
        model = agent.model
        assert model.head is None and model.labels == () and model.support.shape == (0, enc.dim)
        assert model.predict_proba(np.zeros((2, enc.dim))).shape == (2, 0)


def test_open_refuses_a_bad_head_before_locking_the_memory(tmp_path):
    from fastvg.errors import UnknownHeadError

    with pytest.raises(UnknownHeadError, match="choose one of: .*prototype"):
        Agent.open(tmp_path / "m", Settings(encoder="colour-histogram", head="no-such-head"))
    with Agent.open(tmp_path / "m", Settings(encoder="colour-histogram")):
        pass


def test_a_lazy_agent_edits_the_memory_without_loading_encoder_or_head(tmp_path, monkeypatch):
    """`fastvg memory forget/rename/remove` open a lazy agent: the edit goes through the agent, no model loads."""
    from fastvg import agent as agent_module

    settings = Settings(encoder="colour-histogram")
    frames = [np.full((32, 32, 3), 30 * i, dtype=np.uint8) for i in range(6)]
    with Agent.open(tmp_path / "m", settings) as agent:
        for i, f in enumerate(frames):
            agent.learn("cup" if i < 3 else "pen", f)
    monkeypatch.setattr(agent_module, "load_encoder", lambda name: pytest.fail("a lazy edit loaded the encoder"))
    with Agent.open(tmp_path / "m", settings, lazy=True) as agent:
        assert agent.rename("cup", "mug") == 3
        assert agent.remove_example(agent.memory.examples("pen")[0].id).label == "pen"
        assert agent.forget("mug") == 3
        assert agent.known_labels() == {"pen": 2}
    monkeypatch.undo()
    with Agent.open(tmp_path / "m", settings, lazy=True) as agent:  # built on first use, from the memory
        assert agent.model.support_labels == ("pen", "pen")
