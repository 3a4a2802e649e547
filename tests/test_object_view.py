"""The view a memory recognises in (fastvg.fewshot.views): chosen on its own examples, stored, kept when reopened.

Generated data only: features with a known structure for the choice itself,
and for the agent small coloured objects on large coloured backgrounds seen
through the hue-histogram encoder of the grounding tests (whole, a frame is
mostly background; its central object's crop is the object).
"""

from __future__ import annotations

import numpy as np
import pytest

from fastvg.fewshot.views import (
    FRAME,
    ViewChoice,
    choose_view,
    loo_right,
    object_box,
    represent,
    sign_test,
    view_key,
)
from grounding_fixtures import EXTRA_COLOURS, HueEncoder

#: Backgrounds (RGB), shared by every label: whole frames of different objects on one look alike.
BACKGROUNDS = ((200, 40, 200), (40, 200, 200), (200, 120, 40))
OBJECTS = tuple(EXTRA_COLOURS)[:6]


def _features(rng: np.random.Generator, labels: int, per: int, signal: float, noise: float) -> np.ndarray:
    centres = rng.standard_normal((labels, 64))
    return np.repeat(signal * centres, per, axis=0) + noise * rng.standard_normal((labels * per, 64))


def _labels(labels: int, per: int) -> list[str]:
    return [f"l{j}" for j in range(labels) for _ in range(per)]


def test_the_object_view_is_chosen_where_it_clearly_pays():
    rng = np.random.default_rng(0)
    y = _labels(10, 6)
    frame = _features(rng, 10, 6, 0.3, 1.0)  # whole frames: the object is a small part, the rest varies
    objects = _features(rng, 10, 6, 1.0, 0.3)
    choice = choose_view(frame, objects, y)
    assert choice.view in ("object", "both")
    assert choice.p_value < 0.025
    assert dict(choice.right)[choice.view] > dict(choice.right)["frame"]
    assert choice.scored == 60


def test_the_frame_stays_where_the_object_view_does_not_pay():
    rng = np.random.default_rng(1)
    y = _labels(10, 6)
    frame = _features(rng, 10, 6, 1.0, 0.3)
    objects = _features(rng, 10, 6, 0.3, 1.0)
    assert choose_view(frame, objects, y).view == "frame"
    # the same features in both views: nothing to gain, the frame (one encode a frame) stays
    assert choose_view(frame, frame.copy(), y).view == "frame"


def test_too_small_a_memory_keeps_the_frame():
    rng = np.random.default_rng(2)
    frame, objects = _features(rng, 2, 5, 0.3, 1.0), _features(rng, 2, 5, 1.0, 0.1)
    assert choose_view(frame, objects, _labels(2, 5)) == FRAME  # two labels
    frame, objects = _features(rng, 5, 1, 0.3, 1.0), _features(rng, 5, 1, 1.0, 0.1)
    assert choose_view(frame, objects, _labels(5, 1)).view == "frame"  # nothing to leave one out of


def test_loo_right_leaves_the_example_out_and_the_sign_test_is_exact():
    x = np.array([[1.0, 0.0], [1.0, 0.1], [0.0, 1.0], [0.1, 1.0], [5.0, 5.0]], dtype=np.float32)
    right = loo_right(x, ["a", "a", "b", "b", "c"])
    assert right.tolist()[:4] == [True, True, True, True]
    assert not right[4]  # alone in its label: never counted right
    assert sign_test(3, 0) == pytest.approx(1 / 8)
    assert sign_test(0, 0) == 1.0
    assert sign_test(2, 2) == pytest.approx(11 / 16)


def test_views_represent_and_round_trip():
    f = np.array([[3.0, 0.0]], dtype=np.float32)
    o = np.array([[0.0, 2.0]], dtype=np.float32)
    assert represent("frame", f, None) is not None
    np.testing.assert_allclose(represent("object", f, o), o)
    np.testing.assert_allclose(represent("both", f, o), [[2**-0.5, 2**-0.5]], rtol=1e-6)
    with pytest.raises(ValueError):
        represent("object", f, None)
    c = ViewChoice("both", 40, (("frame", 10), ("object", 30), ("both", 31)), 1e-5)
    assert ViewChoice.from_dict(c.as_dict()) == c


def _on_background(label: str, rng: np.random.Generator, background: tuple[int, int, int] | None = None):
    """A 160 x 120 frame: the object's colour, 40 x 30 pixels near the centre, on a random shared background."""
    bg = background if background is not None else BACKGROUNDS[int(rng.integers(len(BACKGROUNDS)))]
    img = np.empty((120, 160, 3), dtype=np.float32)
    img[:] = bg
    x, y = 60 + int(rng.integers(-12, 13)), 45 + int(rng.integers(-10, 11))
    img[y : y + 30, x : x + 40] = EXTRA_COLOURS[label]
    img += rng.normal(0, 4, img.shape)
    return np.clip(img, 0, 255).astype(np.uint8)


def test_object_box_is_the_central_object():
    rng = np.random.default_rng(3)
    box = object_box(_on_background(OBJECTS[0], rng))
    assert box is not None
    x0, y0, x1, y1 = box
    assert 30 <= x1 - x0 <= 60 and 20 <= y1 - y0 <= 45


def _teach_on_backgrounds(agent, rng, shots: int = 6) -> None:
    for _ in range(shots):
        for lbl in OBJECTS:
            agent.learn(lbl, _on_background(lbl, rng))


def test_a_memory_of_small_objects_recognises_their_crops_and_keeps_its_choice(tmp_path):
    from fastvg.agent import Agent

    rng = np.random.default_rng(4)
    enc = HueEncoder()
    with Agent.open(tmp_path / "m", encoder=enc) as agent:
        _teach_on_backgrounds(agent, rng)
        view = agent.view
        assert view in ("object", "both")
        # every taught example has its object view's row in the memory's feature table, beside its own
        examples = agent.memory.examples()
        rows = agent.memory.features.get_many(view_key(enc.name), [e.image_sha256 for e in examples])
        assert len(rows) == len(examples) == 6 * len(OBJECTS)
        # the head sees the chosen view's rows, and a new frame is recognised in it, as chat and overlay show it
        assert agent.model.view.view == view
        right = sum(agent.recognise(_on_background(lbl, rng), top=1)[0].label == lbl for lbl in OBJECTS * 2)
        assert right >= 11
    fresh = HueEncoder()
    with Agent.open(tmp_path / "m", encoder=fresh) as again:
        assert again.view == view  # kept with the memory: nothing chosen or encoded again
        assert fresh.images == 0
        # the ONNX export has no proposals: it says so rather than export a model that sees whole frames
        from fastvg.errors import FastvgError
        from fastvg.export import export_model

        with pytest.raises(FastvgError, match="view"):
            export_model(again)


def test_a_memory_whose_objects_are_told_apart_by_their_surroundings_keeps_the_frame(tmp_path):
    from fastvg.agent import Agent

    rng = np.random.default_rng(5)
    # the label is the background (a "kitchen", a "garden"): the object in the middle is any of them
    places = {"purple": BACKGROUNDS[0], "cyan": BACKGROUNDS[1], "orange": BACKGROUNDS[2]}
    with Agent.open(tmp_path / "m", encoder=HueEncoder()) as agent:
        for _ in range(6):
            for name, bg in places.items():
                agent.learn(name, _on_background(OBJECTS[int(rng.integers(len(OBJECTS)))], rng, bg))
        assert agent.view == "frame"
