"""Evidence from the stream: the same-object gate, the frame track, and the agent's use of them on live cameras."""

from __future__ import annotations

import numpy as np
import pytest

from fastvg.vision.stream import (
    ADMIT_RATE,
    GATE_ROWS,
    TRACK_SECONDS,
    FrameTrack,
    SameObjectGate,
    gate_rows,
    pair_cosines,
)

DIM = 32


def _objects(n: int, seed: int = 0) -> np.ndarray:
    """n object centres far apart (each on its own axis, on a common offset and noise as real features)."""
    rng = np.random.default_rng(seed)
    return (3.0 + 3.0 * np.eye(n, DIM) + rng.normal(0, 0.3, (n, DIM))).astype(np.float32)


def _views(centre: np.ndarray, n: int, spread: float, seed: int) -> np.ndarray:
    """n views of one object: its centre plus noise."""
    rng = np.random.default_rng(seed)
    return (centre + rng.normal(0, spread, (n, DIM))).astype(np.float32)


def _memory(centres: np.ndarray, shots: int, spread: float = 0.3) -> tuple[np.ndarray, list[str]]:
    x = np.concatenate([_views(c, shots, spread, 100 + i) for i, c in enumerate(centres)])
    return x, [f"obj{i}" for i in range(len(centres)) for _ in range(shots)]


# ---------------------------------------------------------------- the gate


def test_gate_admits_views_of_one_object_and_not_another():
    centres = _objects(8)
    gate = SameObjectGate.from_examples(*_memory(centres, 3))
    assert gate is not None and gate.same_rate > 0.9
    same = [gate.same(*_views(c, 2, 0.3, 7 + i)) for i, c in enumerate(centres)]
    different = [gate.same(_views(a, 1, 0.3, 1)[0], _views(b, 1, 0.3, 2)[0]) for a in centres for b in centres[:1]]
    assert all(same)
    assert not any(different[1:])  # obj0 against every other object


def test_pair_cosines_are_taken_about_the_other_labels_mean():
    rng = np.random.default_rng(0)
    x, labels = rng.normal(size=(30, 8)).astype(np.float32), [f"l{i % 4}" for i in range(30)]
    cos, same = pair_cosines(x, labels)
    names, expected = np.asarray(labels), []
    for i in range(30):
        for j in range(i + 1, 30):
            c = x[(names != names[i]) & (names != names[j])].mean(axis=0)
            a, b = x[i] - c, x[j] - c
            expected.append(a @ b / np.linalg.norm(a) / np.linalg.norm(b))
    assert np.allclose(cos, expected, atol=1e-5)
    assert same.sum() == sum(n * (n - 1) // 2 for n in np.unique(names, return_counts=True)[1])
    rows = np.asarray([0, 3, 4, 9, 17, 22, 29])  # a sample's pairs: the same cosines, about every row's means
    sub, sub_same = pair_cosines(x, labels, rows)
    pair = {(i, j): k for k, (i, j) in enumerate((i, j) for i in range(30) for j in range(i + 1, 30))}
    picked = [pair[int(rows[a]), int(rows[b])] for a in range(len(rows)) for b in range(a + 1, len(rows))]
    assert np.allclose(sub, cos[picked], atol=1e-5) and np.array_equal(sub_same, same[picked])


def test_gate_threshold_is_the_rate_quantile_of_different_label_pairs():
    x, labels = _memory(_objects(10), 4, spread=1.5)  # overlapping objects: some different pairs are close
    cos, same = pair_cosines(x, labels)
    for rate in (0.01, 0.05, 0.2):
        gate = SameObjectGate.from_examples(x, labels, rate=rate)
        assert gate is not None and np.allclose(gate.centre, x.mean(axis=0))
        assert np.mean(cos[~same] >= gate.threshold) == pytest.approx(rate, abs=0.01)


@pytest.mark.parametrize(("n_labels", "shots", "spread"), [(60, 15, 0.9), (200, 5, 1.0), (5, 200, 1.2)])
def test_a_large_memory_s_gate_is_read_from_a_sample_with_the_same_threshold(n_labels, shots, spread):
    """Beyond GATE_ROWS rows the quantile is read from a fixed-seed sample of them (gate_rows: the pairs grow
    with the square of the rows): on overlapping objects its threshold is close to the one of every pair, and a
    different object is still admitted at about ADMIT_RATE among all of the memory's different-label pairs."""
    rng = np.random.default_rng(n_labels)
    n = n_labels * shots
    x = (3 + rng.normal(0, 1, (n_labels, DIM))[np.arange(n) % n_labels] + rng.normal(0, spread, (n, DIM))).astype(
        np.float32
    )
    labels = [f"l{i % n_labels}" for i in range(n)]
    rows = gate_rows(labels)
    assert len(rows) <= GATE_ROWS and len(set(np.asarray(labels)[rows])) == min(n_labels, GATE_ROWS // 2)
    assert np.array_equal(rows, gate_rows(labels))  # a fixed seed: the same memory, the same gate
    cos, same = pair_cosines(x, labels)
    full = float(np.quantile(cos[~same], 1.0 - ADMIT_RATE))
    gate = SameObjectGate.from_examples(x, labels)
    assert gate is not None and np.allclose(gate.centre, x.mean(axis=0), atol=1e-5)
    assert gate.threshold == pytest.approx(full, abs=0.01)
    assert np.mean(cos[~same] >= gate.threshold) == pytest.approx(ADMIT_RATE, abs=0.003)


def test_the_gate_sample_keeps_labels_with_two_examples_for_the_same_label_check():
    labels = [f"one-shot {i}" for i in range(1000)] + ["a", "a", "b", "b"]
    picked = [labels[r] for r in gate_rows(labels)]
    assert picked.count("a") == picked.count("b") == 2 and len(picked) <= GATE_ROWS
    assert gate_rows(labels[:GATE_ROWS]).tolist() == list(range(GATE_ROWS))  # small memories: every row


def test_too_small_or_blind_memories_get_no_gate():
    centres = _objects(6)
    assert SameObjectGate.from_examples(*_memory(centres, 1)) is None  # no label with 2 examples
    x, labels = _memory(centres[:1], 5)
    assert SameObjectGate.from_examples(x, labels) is None  # one label
    x, labels = _memory(centres[:2], 5)
    assert SameObjectGate.from_examples(x, labels) is None  # two: no other label to centre a pair on
    x, labels = _memory(centres, 1)
    x2, l2 = np.concatenate([x, _views(centres[0], 1, 0.3, 9)]), [*labels, "obj0"]
    assert SameObjectGate.from_examples(x2, l2) is None  # one label with 2 examples only
    # labels that say nothing of the features: each label's two examples lie opposite about the mean
    x = np.concatenate([np.eye(6, DIM), -np.eye(6, DIM)]).astype(np.float32)
    assert SameObjectGate.from_examples(x, [f"l{i % 6}" for i in range(12)]) is None
    # a one-shot memory has a gate only when asked not to check same-label pairs (measurements)
    assert SameObjectGate.from_examples(*_memory(centres, 1), check_same=False) is not None
    with pytest.raises(ValueError):
        SameObjectGate.from_examples(*_memory(centres, 2), rate=0.0)


# ---------------------------------------------------------------- the track


@pytest.fixture(scope="module")
def gate() -> SameObjectGate:
    g = SameObjectGate.from_examples(*_memory(_objects(8), 3))
    assert g is not None
    return g


def test_track_fuses_one_objects_frames_and_starts_afresh_on_a_swap(gate):
    a, b = _objects(8)[:2]
    va, vb = _views(a, 5, 0.3, 11), _views(b, 2, 0.3, 12)
    track = FrameTrack()
    assert track.add(va[0], gate, at=0.0).frames == 1
    assert track.add(va[1], gate, at=0.2).frames == 2
    fused = track.add(va[2], gate, at=0.4)
    assert fused.frames == 3 and np.allclose(fused.features, va[:3].mean(axis=0))  # raw features, averaged
    fused = track.add(va[3], gate, at=0.6)
    assert fused.frames == 3 and np.allclose(fused.features, va[1:4].mean(axis=0))  # at most 3 frames
    swapped = track.add(vb[0], gate, at=0.8)
    assert swapped.frames == 1 and np.allclose(swapped.features, vb[0])  # the old object is not dragged in
    assert track.add(vb[1], gate, at=1.0).frames == 2 and len(track) == 2


def test_track_keeps_only_frames_of_the_last_seconds(gate):
    v = _views(_objects(8)[0], 3, 0.3, 13)
    track = FrameTrack()
    track.add(v[0], gate, at=10.0)
    assert track.add(v[1], gate, at=10.0 + TRACK_SECONDS + 0.1).frames == 1  # too old: alone
    assert track.add(v[2], gate, at=10.0 + TRACK_SECONDS + 1.0).frames == 2
    assert TRACK_SECONDS == 2.0


def test_track_counts_a_frame_seen_again_once_and_needs_a_gate(gate):
    v = _views(_objects(8)[0], 2, 0.3, 14)
    track = FrameTrack()
    track.add(v[0], gate, at=0.0, key="a")
    assert track.add(v[0], gate, at=0.1, key="a").frames == 1  # the same picture: one frame
    assert track.add(v[1], gate, at=0.2, key="b").frames == 2
    assert track.add(v[0], None, at=0.3, key="c").frames == 1  # no gate: the frame alone
    with pytest.raises(ValueError):
        FrameTrack(max_frames=0)


def test_track_fuses_object_views_only_with_frames_that_have_them(gate):
    v = _views(_objects(8)[0], 3, 0.3, 15)
    track = FrameTrack()
    track.add(v[0], gate, at=0.0)  # seen while the memory recognised whole frames
    fused = track.add(v[1], gate, at=0.1, objects=v[1] * 2)
    assert fused.frames == 1 and np.allclose(fused.objects, v[1] * 2)
    fused = track.add(v[2], gate, at=0.2, objects=v[2] * 2)
    assert fused.frames == 2 and np.allclose(fused.objects, (v[1] + v[2]))


# ---------------------------------------------------------------- the agent


class CodeEncoder:
    """Encoder protocol: a frame filled with one colour (R: object, G: view) -> that view's generated features."""

    name = "test-code"
    dim = DIM

    def __init__(self) -> None:
        self.centres = _objects(8)

    def features(self, obj: int, view: int) -> np.ndarray:
        return _views(self.centres[obj], 1, 0.3, 1000 * obj + view)[0]

    def encode(self, images):
        return np.stack([self.features(int(img[0, 0, 0]), int(img[0, 0, 1])) for img in images]).astype(np.float32)


def frame(obj: int, view: int) -> np.ndarray:
    f = np.zeros((48, 48, 3), dtype=np.uint8)
    f[:, :, 0], f[:, :, 1] = obj, view
    return f


@pytest.fixture()
def agent(tmp_path):
    from fastvg.agent import Agent
    from fastvg.config import Settings

    enc = CodeEncoder()
    a = Agent.open(tmp_path / "m", Settings(), encoder=enc)
    a.import_frames([(f"obj{o}", frame(o, v), "test") for o in range(6) for v in range(3)])
    yield a
    a.close()


def _scores(preds) -> dict[str, float]:
    return {p.label: p.score for p in preds}


def test_agent_fuses_a_live_streams_frames_and_keeps_streams_apart(agent):
    single = _scores(agent.recognise(frame(0, 11)))
    agent.recognise(frame(0, 10), stream="cam1")
    fused = _scores(agent.recognise(frame(0, 11), stream="cam1"))
    other = _scores(agent.recognise(frame(0, 11), stream="cam2"))  # another camera's frames never count
    assert other == pytest.approx(single)
    assert fused != pytest.approx(single)
    assert set(agent._tracks) == {"cam1", "cam2"} and len(agent._tracks["cam1"]) == 2


def test_one_off_images_and_the_setting_off_are_one_frame(agent, tmp_path):
    import dataclasses

    single = _scores(agent.recognise(frame(1, 11)))
    agent.recognise(frame(1, 10))
    assert _scores(agent.recognise(frame(1, 11))) == pytest.approx(single)  # no stream: no track
    assert not agent._tracks
    agent.settings = dataclasses.replace(agent.settings, stream_fusion=False)
    agent.recognise(frame(1, 10), stream="cam")
    assert _scores(agent.recognise(frame(1, 11), stream="cam")) == pytest.approx(single)
    assert not agent._tracks


def test_asking_reads_the_stream_but_teaching_stores_the_frames_own_features(agent):
    enc = agent.encoder
    agent.recognise(frame(2, 10), stream="cam")
    reply = agent.respond("What is this?", frame(2, 11), stream="cam")
    assert len(agent._tracks["cam"]) == 2 and reply.predictions
    assert np.allclose(agent.conversation.pending.features, enc.features(2, 11))  # "no, it is ..." stores this
    reply = agent.respond("no", stream="cam")
    assert agent.state.awaiting == "label", reply.text
    reply = agent.respond("obj3", stream="cam")  # a correction: the asked frame is stored, alone
    assert reply.example is not None and reply.example.label == "obj3"
    assert np.allclose(agent.model.support[-1], enc.features(2, 11))
    reply = agent.respond("This is a obj2.", frame(2, 12), stream="cam")
    assert reply.example is not None and np.allclose(agent.model.support[-1], enc.features(2, 12))
    assert len(agent._tracks["cam"]) == 2  # teaching does not feed the track


def test_pointing_is_one_frame(agent):
    agent.recognise(frame(3, 10), stream="cam")
    agent.respond("What is this?", frame(3, 11), stream="cam", box=(0, 0, 40, 40))
    assert len(agent._tracks["cam"]) == 1  # the box's region was not fused


def test_live_sources_have_a_stream_key():
    from fastvg.vision.frames import SimulatedCamera, stream_key

    assert stream_key(SimulatedCamera()) is None

    class Live:
        live = True
        description = "opencv:0"

    assert stream_key(Live()) == "opencv:0"


def test_the_page_marks_its_live_camera_frames():
    from types import SimpleNamespace

    from fastvg.interfaces.web.routes.live import LiveSession

    socket = SimpleNamespace(session="abcdefgh")
    assert LiveSession.stream(socket, {"live": True}) == "page:abcdefgh"  # type: ignore[arg-type]
    assert LiveSession.stream(socket, {"image": "x"}) is None  # type: ignore[arg-type]
    assert LiveSession.stream(socket, {"live": "yes"}) is None  # type: ignore[arg-type]


def test_real_sota_frames_of_one_object_are_fused_and_a_swap_is_not(tmp_path, encoder):
    """SOTA (Cano Santin 2019, CC BY 4.0): 5 labels x 5 frames taught, then frames 9-11 of an apple, then a glass."""
    from conftest import sota_path
    from fastvg.agent import Agent
    from fastvg.config import Settings
    from fastvg.vision.preprocess import load_image

    labels = ["apple", "banana", "cup", "book", "glass"]
    with Agent.open(tmp_path / "m", Settings(), encoder=encoder) as a:
        a.import_frames([(lbl, load_image(sota_path(lbl, i)), "sota") for lbl in labels for i in range(5)])
        assert a._same_object_gate() is not None
        for i in (9, 10, 11):  # three views the gate finds alike (cosines 0.82 to 0.88 against a threshold of 0.57)
            preds = a.recognise(load_image(sota_path("apple", i)), stream="cam")
        assert len(a._tracks["cam"]) == 3 and preds[0].label == "apple"
        preds = a.recognise(load_image(sota_path("glass", 5)), stream="cam")
        assert len(a._tracks["cam"]) == 1 and preds[0].label == "glass"
