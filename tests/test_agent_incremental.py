"""The agent's incremental learning gives the same model as a full refit from the memory on disk.

Real SOTA frames (Cano Santín 2019, CC BY 4.0) and the real encoder; the
prototype head has partial_fit, a head without it falls back to a refit.
"""

import dataclasses
import json

import numpy as np
import pytest

from fastvg import Agent
from fastvg.config import DialogueSettings, Settings
from fastvg.fewshot.base import HEADS, create_head
from fastvg.memory.store import Memory
from fastvg.vision.preprocess import list_images, load_image


def frame(sota, label: str, i: int) -> np.ndarray:
    return load_image(list_images(sota / label)[i])


def full_refit(agent: Agent, queries: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """classes_ and predict_proba of a head fitted from scratch on every label of the memory."""
    x, labels, _ = agent.memory.feature_matrix(agent.encoder)
    head = create_head(agent.settings.head, seed=agent.settings.seed).fit(x, labels)
    return head.classes_, head.predict_proba(queries)


def assert_same_as_full_refit(agent: Agent, queries: np.ndarray) -> None:
    classes, proba = full_refit(agent, queries)
    model = agent.model
    assert list(model.classes) == list(classes)
    got = model.predict_proba(queries)
    np.testing.assert_allclose(got, proba, atol=1e-5)
    assert np.array_equal(got.argmax(axis=1), proba.argmax(axis=1))


def assert_support_matches_memory(agent: Agent) -> None:
    x, labels, ids = agent.memory.feature_matrix(agent.encoder)
    model = agent.model
    assert list(model.support_labels) == labels and list(model.ids) == ids
    np.testing.assert_array_equal(model.support, x)
    assert not model.support.flags.writeable


QUERY_LABELS = ("apple", "banana", "book", "cup", "pen", "shoe", "thermos", "marker")


@pytest.fixture(scope="module")
def queries(sota, encoder) -> np.ndarray:
    """Features of SOTA images 15..19 of several labels: never taught below."""
    return encoder.encode([frame(sota, lbl, i) for lbl in QUERY_LABELS for i in range(15, 20)])


def teach(agent: Agent, sota, label: str, images: range) -> list[str]:
    spoken = label.replace("_", " ")
    return [agent.respond(f"this is a {spoken}", frame(sota, label, i)).text for i in images]


def test_incremental_learning_equals_a_full_refit(sota, queries, tmp_path):
    settings = Settings(head="prototype", dialogue=DialogueSettings(sure=0.0, likely=0.0, unsure=0.0, calibrated=False))
    with Agent.open(tmp_path / "m", settings=settings) as agent:
        teach(agent, sota, "apple", range(5))
        assert agent.model.head is not None
        assert_same_as_full_refit(agent, queries)
        calls = []
        real = type(agent.model.head).partial_fit
        type_ = type(agent.model.head)
        type_.partial_fit = lambda self, x, y: calls.append(len(y)) or real(self, x, y)
        try:
            teach(agent, sota, "banana", range(5))  # a new label joins the head from its first example
            assert calls == [1] * 5
            assert_same_as_full_refit(agent, queries)
            teach(agent, sota, "cup", range(6))  # learned at 5, updated at 6
            assert calls == [1] * 11
            assert_same_as_full_refit(agent, queries)
            r = agent.respond("what is this?", frame(sota, "apple", 10))
            assert r.text.endswith("Am I right?")
            assert agent.respond("yes").text == "Great!"  # stored, no "retrain" said, but the head has it
            assert calls == [1] * 12
            teach(agent, sota, "book", range(5))
            assert calls == [1] * 17
            assert_same_as_full_refit(agent, queries)
        finally:
            type_.partial_fit = real
        assert_support_matches_memory(agent)
        assert agent.respond("forget the banana").text == "I have forgotten banana."
        assert_same_as_full_refit(agent, queries)
        assert_support_matches_memory(agent)
        teach(agent, sota, "pen", range(5))
        agent.respond("that is not what I said")  # pen back to 4 examples: still learning, still recognised
        assert "pen" in agent.model.classes and "pen" not in agent.learned_labels()
        assert_same_as_full_refit(agent, queries)
        assert_support_matches_memory(agent)
        assert agent.known_labels() == {"apple": 6, "book": 5, "cup": 6, "pen": 4}


def test_replies_and_scores_equal_a_fresh_agent(sota, queries, tmp_path):
    settings = Settings(head="prototype")
    with Agent.open(tmp_path / "m", settings=settings) as agent:
        replies = [t for lbl in ("apple", "boot", "glass") for t in teach(agent, sota, lbl, range(6))]
        live = [agent.recognise(frame(sota, lbl, 12)) for lbl in ("apple", "boot", "glass")]
    assert replies.count("I am learning apple.") == 1 and replies.count("I am updating my systems on glass.") == 1
    with Agent.open(tmp_path / "m", settings=settings) as fresh:  # cold start: one full fit from disk
        again = [fresh.recognise(frame(sota, lbl, 12)) for lbl in ("apple", "boot", "glass")]
    for a, b in zip(live, again):
        assert [p.label for p in a] == [p.label for p in b]
        np.testing.assert_allclose([p.score for p in a], [p.score for p in b], atol=1e-5)


class _NoPartialFit:
    """A prototype head with partial_fit hidden: the agent must refit it."""

    def __init__(self, **params):
        self._head = create_head("prototype", **params)
        self.fits = 0

    def fit(self, x, labels):
        self.fits += 1
        self._head.fit(x, labels)
        self.classes_ = self._head.classes_
        return self

    def predict_proba(self, x):
        return self._head.predict_proba(x)


@pytest.fixture
def no_partial_head():
    """A head registered for one test under the name "no-partial"."""
    HEADS.register("no-partial", _NoPartialFit)
    yield "no-partial"
    HEADS.unregister("no-partial")


def test_head_without_partial_fit_is_refitted(sota, queries, tmp_path, no_partial_head):
    with Agent.open(tmp_path / "m", Settings(head=no_partial_head)) as agent:
        teach(agent, sota, "shoe", range(5))
        first = agent.model.head
        teach(agent, sota, "spoon", range(5))
        assert agent.model.head is not first and agent.model.head.fits == 1
        assert agent.model.classes == ("shoe", "spoon")
        assert_same_as_full_refit(agent, queries)


def test_retrain_reloads_after_direct_memory_changes(sota, queries, tmp_path):
    with Agent.open(tmp_path / "m", Settings(head="prototype")) as agent:
        teach(agent, sota, "thermos", range(5))
        teach(agent, sota, "marker", range(5))
        agent.memory.rename("marker", "felt pen")  # as the web app does, then it calls retrain()
        agent.retrain()
        assert agent.model.classes == ("felt_pen", "thermos")
        assert_support_matches_memory(agent)
        assert_same_as_full_refit(agent, queries)
        with Memory.open(tmp_path / "m", readonly=True) as ro:
            assert ro.labels() == agent.known_labels() == {"felt_pen": 5, "thermos": 5}


def test_top_predictions_are_the_first_of_all(sota, tmp_path):
    with Agent.open(tmp_path / "m", Settings(head="prototype")) as agent:
        for lbl in ("apple", "banana", "cup", "box"):
            teach(agent, sota, lbl, range(5))
        f = frame(sota, "cup", 16)
        everything = agent.recognise(f)
        assert len(everything) == 4
        assert agent.recognise(f, top=2) == everything[:2]
        assert agent.recognise(f, top=10) == everything


# ---------------------------------------------------------------- cold start: the feature snapshot
def _truth(mem: Memory, encoder) -> np.ndarray:
    """Every example's features straight from the SQLite rows, one example at a time."""
    exs = mem.examples()
    found = mem.features.get_many(encoder.name, [e.image_sha256 for e in exs])
    return np.stack([found[e.image_sha256] for e in exs])


def test_feature_snapshot_follows_every_change(sota, encoder, tmp_path, monkeypatch):
    from fastvg.memory import store

    monkeypatch.setattr(store, "SNAPSHOT_MIN_EXAMPLES", 1)
    frames = [frame(sota, lbl, i) for lbl in ("apple", "boot", "cup") for i in range(8)]
    feats = encoder.encode(frames)
    labels = [lbl for lbl in ("apple", "boot", "cup") for _ in range(8)]
    snap = tmp_path / "m" / "features" / f"{encoder.name}.json"
    with Memory.open(tmp_path / "m") as mem:
        mem.add_many(
            [(f, lbl, "test") for f, lbl in zip(frames[:20], labels[:20])], [{encoder.name: v} for v in feats[:20]]
        )
        x, got_labels, _ = mem.feature_matrix(encoder)
        assert got_labels == labels[:20] and np.array_equal(x, feats[:20])
        assert json.loads(snap.read_text())["rows"] == 20
        for f, lbl, v in zip(frames[20:], labels[20:], feats[20:]):  # appended to the snapshot
            mem.add(f, lbl, features={encoder.name: v})
        x, _, _ = mem.feature_matrix(encoder)
        assert json.loads(snap.read_text())["rows"] == 24 and np.array_equal(x, _truth(mem, encoder))
        mem.remove(mem.examples("boot")[2].id)  # a deleted example: the snapshot is rewritten, not misread
        x, got_labels, ids = mem.feature_matrix(encoder)
        assert len(ids) == 23 and np.array_equal(x, _truth(mem, encoder))
        assert json.loads(snap.read_text())["rows"] == 23
        only_cup, cup_labels, _ = mem.feature_matrix(encoder, ["cup"])
        assert cup_labels == ["cup"] * 8 and np.array_equal(only_cup, feats[16:])
    data = snap.with_suffix(".f32")
    data.write_bytes(data.read_bytes()[:1000])  # a damaged snapshot is ignored and rebuilt
    with Memory.open(tmp_path / "m", readonly=True) as ro:
        assert np.array_equal(ro.feature_matrix(encoder)[0], _truth(ro, encoder))
    with Memory.open(tmp_path / "m") as mem:
        assert np.array_equal(mem.feature_matrix(encoder)[0], _truth(mem, encoder))
        assert data.stat().st_size == 23 * encoder.dim * 4
        assert mem.check().ok


def test_cold_start_from_the_snapshot_gives_the_same_answers(sota, queries, tmp_path, monkeypatch):
    from fastvg.memory import store

    monkeypatch.setattr(store, "SNAPSHOT_MIN_EXAMPLES", 1)
    with Agent.open(tmp_path / "m", Settings(head="prototype")) as agent:
        teach(agent, sota, "bottle", range(5))
        teach(agent, sota, "spoon", range(6))
        before = agent.model.predict_proba(queries)
    for _ in range(2):  # the first reopen writes the snapshot from SQLite, the second reads it
        with Agent.open(tmp_path / "m", Settings(head="prototype")) as agent:
            np.testing.assert_allclose(agent.model.predict_proba(queries), before, atol=1e-6)
            assert_support_matches_memory(agent)
        assert json.loads((tmp_path / "m" / "features" / f"{agent.encoder.name}.json").read_text())["rows"] == 11


def test_every_write_method_keeps_support_and_head_in_step(tmp_path, sota, encoder, queries):
    """remove_example, rename, undo, import_frames, forget and forget_all: the one write path."""
    with Agent.open(tmp_path / "m", encoder=encoder) as agent:
        for lbl in ("apple", "banana", "cup"):
            teach(agent, sota, lbl, range(6))
        first_cup = agent.memory.examples("cup")[0]
        assert agent.remove_example(first_cup.id).id == first_cup.id
        assert_support_matches_memory(agent)
        assert_same_as_full_refit(agent, queries)
        assert agent.rename("banana", "yellow thing") == 6
        assert_support_matches_memory(agent)
        assert_same_as_full_refit(agent, queries)
        added, skipped = agent.import_frames(
            [("pen", frame(sota, "pen", i), "test") for i in range(5)] + [("apple", frame(sota, "apple", 0), "test")]
        )
        assert (added, skipped) == (5, 1)
        assert "pen" in agent.learned_labels()
        assert_support_matches_memory(agent)
        assert_same_as_full_refit(agent, queries)
        assert agent.undo() is not None
        assert_support_matches_memory(agent)
        assert agent.forget("apple") == 6
        assert_support_matches_memory(agent)
        assert_same_as_full_refit(agent, queries)
        assert agent.forget_all() > 0
        assert agent.recognise(frame(sota, "apple", 1)) == []


def test_restore_after_forget_keeps_support_and_head_in_step(tmp_path, sota, encoder, queries):
    """The undo of a forget: the removed examples come back in one batch, the head learns them incrementally."""
    with Agent.open(tmp_path / "m", encoder=encoder) as agent:
        for lbl in ("apple", "banana", "cup"):
            teach(agent, sota, lbl, range(6))
        copies = agent.removed_copies(agent.memory.examples("banana"))
        copies[0] = dataclasses.replace(copies[0], features=None)  # one without features: encoded again
        assert agent.forget("banana") == 6
        back = agent.restore(copies)
        assert [e.label for e in back] == ["banana"] * 6 and agent.memory.count("banana") == 6
        assert_support_matches_memory(agent)
        assert_same_as_full_refit(agent, queries)
