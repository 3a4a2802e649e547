"""Grounding on composed scenes with known boxes: proposals, detect, locate, pointing, left / right.

Scenes are generated (coloured object images on plain and textured
backgrounds, fastvg.experiments.scenes) and the encoder is a hue histogram
(grounding_fixtures.HueEncoder), so these run in seconds without weights; one
test at the end uses SOTA crops and the real encoder (skipped without SOTA).
"""

from __future__ import annotations

import io

import numpy as np
import pytest
from grounding_fixtures import (
    COLOURS,
    write_tree,
    HueEncoder,
    object_image,
    open_taught_agent,
    scene,
)

from fastvg.errors import FastvgError
from fastvg.experiments.scenes import BACKGROUNDS, compose_scene
from fastvg.grounding import Detection, clip_box, parse_pointing
from fastvg.grounding.types import parse_box
from fastvg.grounding.proposals import propose
from fastvg.grounding.relations import beside, horizontal_place, nearest_to, neighbour
from fastvg.grounding.types import contains, iou

#: Backgrounds the hue encoder can tell from objects (smooth noise of two saturated colours looks like objects to it).
KINDS = ("plain", "stripes", "checker")


@pytest.fixture(scope="module")
def agent(tmp_path_factory):
    a = open_taught_agent(tmp_path_factory.mktemp("grounding") / "memory")
    yield a
    a.close()


# ---------------------------------------------------------------- boxes and scenes


def test_box_helpers():
    assert iou((0, 0, 10, 10), (0, 0, 10, 10)) == 1.0
    assert iou((0, 0, 10, 10), (10, 10, 20, 20)) == 0.0
    assert abs(iou((0, 0, 10, 10), (5, 0, 15, 10)) - 1 / 3) < 1e-9
    assert clip_box((-5, 3.4, 700, 90.6), 640, 480) == (0, 3, 640, 91)
    assert clip_box((50, 60, 10, 20), 640, 480) == (10, 20, 50, 60)  # corners in any order
    with pytest.raises(FastvgError, match="outside"):
        clip_box((700, 10, 800, 20), 640, 480)
    with pytest.raises(FastvgError, match=r"^The box \(0, 0, 0, 0\) is empty"):
        clip_box((0, 0, 0, 0), 640, 480)
    assert parse_pointing("12 30") == ((12.0, 30.0), None)
    assert parse_pointing("1,2,3,4") == (None, (1.0, 2.0, 3.0, 4.0))
    with pytest.raises(FastvgError, match="X Y"):
        parse_pointing("1 2 3")
    # numbers that are no pixel (a float overflow, nan) are the user's mistake, not a crash
    for bad in ((1e309, 0, 5, 5), (0, float("nan"), 5, 5), (0, 0, float("-inf"), 5)):
        with pytest.raises(FastvgError, match="finite"):
            clip_box(bad, 640, 480)
    for text in ("1e309 0 5 5", "nan 3", "inf inf"):
        with pytest.raises(FastvgError, match="X Y"):
            parse_pointing(text)
    with pytest.raises(FastvgError, match="X0 Y0 X1 Y1"):
        parse_box("0 0 nan 5")


@pytest.mark.parametrize("kind", BACKGROUNDS)
def test_composed_scene_has_its_objects_where_it_says(kind):
    rng = np.random.default_rng(3)
    items = [(lbl, object_image(lbl, rng), lbl) for lbl in ("red", "blue", "green", "yellow")]
    sc = compose_scene(items, rng, kind=kind)
    assert sc.image.shape == (480, 640, 3) and sc.background == kind
    boxes = [o.box for o in sc.objects]
    for i, (x0, y0, x1, y1) in enumerate(boxes):
        assert 0 <= x0 < x1 <= 640 and 0 <= y0 < y1 <= 480
        patch = sc.image[y0:y1, x0:x1].reshape(-1, 3).mean(axis=0)
        assert np.abs(patch - np.array(COLOURS[sc.objects[i].label]) * 0.95).max() < 25  # the pasted image
        for other in boxes[i + 1 :]:
            assert iou(boxes[i], other) == 0.0


@pytest.mark.parametrize("kind,floor", [("plain", 0.9), ("stripes", 0.85), ("checker", 0.85), ("noise", 0.7)])
def test_proposals_find_every_object(kind, floor):
    found = total = 0
    for seed in range(6):
        sc = scene(["red", "blue", "green", "yellow"][: 2 + seed % 3], seed=seed, kind=kind)
        boxes = propose(sc.image)
        assert len(boxes) <= 8
        for o in sc.objects:
            total += 1
            found += max((iou(b, o.box) for b in boxes), default=0.0) >= 0.7
    assert found / total >= floor  # smooth noise of random colours is the hardest background


def test_proposals_of_an_empty_frame():
    plain = np.full((480, 640, 3), 128, dtype=np.uint8)
    assert propose(plain) == []


# ---------------------------------------------------------------- relations


def test_places_and_neighbours():
    left, mid, right = (
        Detection("a", 0.9, (0, 0, 100, 100)),
        Detection("b", 0.9, (280, 0, 360, 100)),
        Detection("c", 0.9, (500, 0, 640, 100)),
    )
    assert [horizontal_place(d, 640) for d in (left, mid, right)] == ["left", "middle", "right"]
    assert neighbour(mid, [left, mid, right], "left") is left
    assert neighbour(mid, [left, mid, right], "right") is right
    assert neighbour(left, [left, mid, right], "left") is None
    assert neighbour(right, [left, mid, right], "left") is mid  # the nearest, not the farthest
    assert nearest_to([left, mid, right], 320, 240) is mid


# ---------------------------------------------------------------- the agent


@pytest.mark.parametrize("kind", KINDS)
def test_detect_and_locate_on_generated_scenes(agent, kind):
    for seed in range(4):
        sc = scene(["red", "blue", "green", "yellow"][: 2 + seed % 3], seed=10 + seed, kind=kind)
        found = agent.detect(sc.image)
        assert sorted(d.label for d in found) == sorted(o.label for o in sc.objects)
        for o in sc.objects:
            (best, *_rest) = agent.locate(sc.image, o.label)
            assert contains(o.box, *best.centre) and iou(best.box, o.box) >= 0.5
            assert 0.0 <= best.score <= 1.0


def test_locate_what_is_not_there_and_what_is_not_known(agent):
    sc = scene(["red", "blue"], seed=5)
    assert agent.locate(sc.image, "green") == []
    assert agent.locate(sc.image, "never taught") == []


def test_detect_encodes_each_candidate_once(agent):
    sc = scene(["red", "blue", "green"], seed=7)
    enc = agent.encoder
    before = enc.images
    agent.detect(sc.image)
    assert 3 <= enc.images - before <= 8  # the proposals' crops, no second pass, no whole frame


def test_scene_questions(agent):
    sc = scene(["red", "blue"], seed=21, kind="plain")
    red = next(o for o in sc.objects if o.label == "red")
    blue = next(o for o in sc.objects if o.label == "blue")
    place = horizontal_place(Detection("red", 1.0, red.box), 640)
    where = {"left": "on the left", "middle": "in the middle", "right": "on the right"}[place]
    # worded by the tier of the memory's own region model: a memory of 20 examples may not promise "sure"
    assert agent.respond("Where is the red?", sc.image).text in (
        f"The red is {where}.",
        f"I think the red is {where}.",
        f"I am not sure, but the red may be {where}.",
    )
    assert agent.respond("Is there a green?", sc.image).text == "No, I can't see a green."
    assert agent.respond("Is there a red?", sc.image).text in (
        f"Yes, there is a red {where}.",
        f"I think so: there is a red {where}.",
        f"I am not sure. There may be a red {where}.",
    )
    seen = agent.respond("What do you see?", sc.image)
    assert seen.text in (
        "I see a red and a blue.",
        "I see a blue and a red.",
        "I think I see a red and a blue.",
        "I think I see a blue and a red.",
    ), seen.text
    assert {d["label"] for d in seen.as_dict()["detections"]} == {"red", "blue"}
    side = "left" if red.box[0] < blue.box[0] else "right"
    reply = agent.respond(f"What is {side} of the blue?", sc.image)
    if beside(Detection("blue", 1.0, blue.box).centre, Detection("red", 1.0, red.box).centre, side):
        assert reply.text in (f"The red is {side} of the blue.", f"I think the red is {side} of the blue.")
        assert reply.label == "red" and reply.box is not None
        assert contains(red.box, *Detection("", 0, reply.box).centre)
    else:  # more above or below the blue than beside it
        assert reply.text == f"I can't see anything {side} of the blue."
    assert agent.respond("Where is the purple?", sc.image).text.startswith("I don't know what a purple looks like")
    assert agent.respond("Where is the red?", None).text == "I can't see anything. Show me the object first."


def test_pointing_names_the_object_under_the_point(agent):
    sc = scene(["red", "blue", "green"], seed=3, kind="stripes")
    for o in sc.objects:
        x0, y0, x1, y1 = o.box
        reply = agent.respond("What is this?", sc.image, point=((x0 + x1) / 2, (y0 + y1) / 2))
        # named in any tier (a small memory's own calibration may keep it at "I am not sure. Is this ...?")
        assert reply.label == o.label and (reply.text.endswith("Am I right?") or reply.text.startswith("I am not sure"))
        assert iou(reply.box, o.box) >= 0.5
        reply = agent.respond("What is this?", sc.image, box=o.box)
        assert reply.label == o.label and reply.box == o.box
    agent.respond("no", None)
    with pytest.raises(FastvgError, match="outside"):
        agent.respond("What is this?", sc.image, point=(900, 10))


def test_without_a_point_the_object_nearest_the_centre(agent):
    sc = scene(["red", "blue", "green"], seed=4, kind="plain")

    def off_centre(o):
        return ((o.box[0] + o.box[2]) / 2 - 320) ** 2 + ((o.box[1] + o.box[3]) / 2 - 240) ** 2

    centre = min(sc.objects, key=off_centre)
    reply = agent.respond("What is this?", sc.image)
    assert reply.label == centre.label
    agent.respond("no", None)


def test_single_object_frames_are_looked_at_whole(agent):
    rng = np.random.default_rng(8)
    img = object_image("blue", rng, (200, 160))
    reply = agent.respond("What is this?", img)
    assert reply.label == "blue" and reply.box is None
    assert reply.predictions[0].label == "blue"
    assert reply.confidence == pytest.approx(agent.recognise(img)[0].score)
    agent.respond("no", None)


def test_teaching_with_a_box_stores_the_crop(tmp_path):
    a = open_taught_agent(tmp_path / "m", labels=("red", "blue"))
    try:
        sc = scene(["red", "green", "blue"], seed=9)
        green = next(o for o in sc.objects if o.label == "green")
        reply = a.respond("This is a green.", sc.image, box=green.box)
        assert reply.example is not None and reply.box == green.box
        stored = a.memory.load_image(reply.example)
        w, h = green.box[2] - green.box[0], green.box[3] - green.box[1]
        assert stored.shape[:2] == (h, w)
        x0, y0, x1, y1 = green.box
        assert np.array_equal(stored, sc.image[y0:y1, x0:x1])
        x0, y0, x1, y1 = green.box
        reply = a.respond("This is a green.", sc.image, point=((x0 + x1) / 2, (y0 + y1) / 2))
        assert iou(reply.box, green.box) >= 0.5
        # after a question about another region, the correction names the region pointed at with it
        red = next(o for o in sc.objects if o.label == "red")
        assert a.respond("What is this?", sc.image, box=red.box).label == "red"
        reply = a.respond("This is a green.", sc.image, box=green.box)  # what the page's button says
        assert reply.example is not None and np.array_equal(a.memory.load_image(reply.example), stored)
        assert a.respond("What is this?", sc.image, box=red.box).label == "red"
        reply = a.respond("No, this is a green.", sc.image, box=green.box)  # typed, with the box still there
        assert reply.example is not None and np.array_equal(a.memory.load_image(reply.example), stored)
        for _ in range(2):
            a.learn("green", sc.image, box=green.box)
        assert "green" in a.learned_labels()
        assert [d.label for d in a.locate(sc.image, "green")][:1] == ["green"]
    finally:
        a.close()


def test_chat_point_and_box(agent):
    from fastvg.interfaces.chat import chat_loop
    from fastvg.vision.frames import SimulatedCamera

    sc = scene(["red", "blue"], seed=12)
    red = next(o for o in sc.objects if o.label == "red")
    blue = next(o for o in sc.objects if o.label == "blue")
    cam = SimulatedCamera()
    cam.show(sc.image)
    cx, cy = (red.box[0] + red.box[2]) // 2, (red.box[1] + red.box[3]) // 2
    script = (
        f"/point {cx} {cy}\nWhat is this?\nno\n/box {' '.join(map(str, blue.box))} What is this?\nno\n"
        "/point 1\n/box 1 2 3 x\n"
    )
    out = io.StringIO()
    chat_loop(agent, cam, io.StringIO(script), out)
    lines = [ln[3:] for ln in out.getvalue().splitlines()]
    assert lines[0] == f"Pointing at ({cx}, {cy}) for the next utterance."
    named = ("This is a {0}. Am I right?", "I think this is a {0}. Am I right?", "I am not sure. Is this a {0}?")
    assert lines[1] in [f.format("red") for f in named]
    assert lines[3] in [f.format("blue") for f in named]
    assert lines[5].startswith("Usage: /point X Y") and lines[6].startswith("Usage: /point X Y")


def test_ros_pointing_topic(agent):
    from fastvg.interfaces.ros import RobotBridge

    sc = scene(["red", "blue"], seed=14)
    blue = next(o for o in sc.objects if o.label == "blue")
    bridge = RobotBridge(agent)
    bridge.on_image(sc.image, {"seq": 1})
    event = bridge.on_point(f"{(blue.box[0] + blue.box[2]) / 2} {(blue.box[1] + blue.box[3]) / 2}")
    assert event["ok"] and len(event["point"]) == 2
    text, _payload = bridge.utterance("What is this?")
    assert "blue" in text
    assert not bridge.on_point("left")["ok"]
    bridge.utterance("no")


# ---------------------------------------------------------------- real photos


def test_sota_scene_with_the_real_encoder(sota, encoder, tmp_path):
    """Two SOTA photos (Cano Santín 2019, CC BY 4.0) pasted on a plain background: each one is found."""
    from conftest import SOTA_LABELS, sota_path

    from fastvg.agent import Agent
    from fastvg.vision.preprocess import load_image

    labels = ("shoe", "banana")
    with Agent.open(tmp_path / "m", encoder=encoder) as a:
        for lbl in SOTA_LABELS:
            for i in range(5):
                a.learn(lbl, load_image(sota_path(lbl, i)))
        rng = np.random.default_rng(0)
        items = [(lbl, load_image(sota_path(lbl, 10)), lbl) for lbl in labels]
        sc = compose_scene(items, rng, kind="plain")
        for o in sc.objects:
            best = a.locate(sc.image, o.label)
            assert best and contains(o.box, *best[0].centre)
            x0, y0, x1, y1 = o.box
            assert a.respond("What is this?", sc.image, point=((x0 + x1) / 2, (y0 + y1) / 2)).label == o.label
            a.respond("no", None)


# ---------------------------------------------------------------- evaluate-scenes


def test_evaluate_scenes_on_a_generated_folder(tmp_path):
    from fastvg.experiments.scenes import evaluate_scenes
    from fastvg.interfaces.scene_commands import parse_objects

    report = evaluate_scenes(write_tree(tmp_path / "tree"), objects=(2, 3), scenes=3, encoder=HueEncoder())
    assert [r.objects for r in report.rows] == [2, 3] and report.labels == 4 and report.shots == 5
    for r in report.rows:
        assert r.scenes == 3
        assert r.proposal_recall >= 0.8 and r.centre_in_box >= 0.8 and r.pointed_accuracy >= 0.8
        assert r.true_box_named >= 0.9
        assert r.single_accuracy == 1.0 and r.single_unchanged == 1.0
        # the answer to "What is this?" names the top label, so it is right at most as often (alone, as pointed)
        assert 0.0 < r.single_answered <= r.single_accuracy
        assert 0.0 <= r.detect_precision <= 1.0 and 0.0 <= r.detect_recall <= 1.0
        assert r.left_right is None or r.left_right >= 0.8
        assert (r.left_right is None) == (r.left_right_true is None)
        assert r.left_right is None or r.left_right <= r.left_right_true  # the nearest is on that side
    assert set(report.as_dict()) >= {"dataset", "rows", "encoder"}
    from fastvg.interfaces.scene_commands import markdown_table

    for r in report.rows:  # every pointed answer counted once, in the tier it was worded in
        assert sum(n for n, _ in r.pointed_tiers.values()) == r.objects * r.scenes
        assert all(0 <= right <= n for n, right in r.pointed_tiers.values())
    from fastvg.interfaces.scene_commands import pointed_tiers_line

    assert pointed_tiers_line(report.as_dict()["rows"]).startswith(
        "pointed answers named right / said, by tier: 2 objects"
    )
    table = markdown_table(report.as_dict()["rows"]).splitlines()
    assert "| single answered |" in table[0] and all(line.count("|") == table[0].count("|") for line in table)
    assert parse_objects("2..4") == (2, 3, 4) and parse_objects("2,4") == (2, 4) and parse_objects("3") == (3,)
    for bad in ("0", "2..x", "", "9"):
        with pytest.raises(FastvgError, match="--objects"):
            parse_objects(bad)


def test_evaluate_scenes_leaves_out_files_that_are_not_images(tmp_path):
    """A damaged file among a set's images is left out and reported, not the end of the run."""
    import json

    from fastvg.experiments.scenes import evaluate_scenes

    tree = write_tree(tmp_path / "tree", per_label=7)
    (tree / "red" / "red00.png").write_bytes(b"\x89PNG\r\n\x1a\n damaged")  # sorts first: among the taught
    (tree / "blue" / "notes.jpg").write_bytes(b"not an image")
    report = evaluate_scenes(tree, objects=(2,), scenes=4, encoder=HueEncoder())
    assert report.labels == 4 and report.rows[0].scenes == 4
    assert {p.name for p, _ in report.unusable} <= {"red00.png", "notes.jpg"} and report.unusable
    assert all("not a readable image" in why or "damaged" in why for _, why in report.unusable)
    json.dumps(report.as_dict())  # JSON-ready


def test_evaluate_scenes_names_the_labels_it_leaves_out_and_says_what_to_change(tmp_path):
    """A label with too few images, or whose images left are all unreadable, is in no scene and is named;
    too few labels for the scenes asked is refused with the options that fit."""
    from fastvg.errors import DatasetError
    from fastvg.experiments.scenes import evaluate_scenes

    tree = write_tree(tmp_path / "tree", per_label=6)
    for f in sorted((tree / "red").iterdir())[5:]:  # red: its one image beyond the 5 taught cannot be read
        f.write_bytes(b"\x89PNG\r\n\x1a\n damaged")
    for f in sorted((tree / "blue").iterdir())[2:]:  # blue: 2 images, fewer than --shots
        f.unlink()
    report = evaluate_scenes(tree, objects=(2,), scenes=2, encoder=HueEncoder())
    assert report.rows[0].scenes == 2
    left = dict(report.labels_left_out)
    assert set(left) == {"red", "blue"} and "2 image(s)" in left["blue"] and "readable" in left["red"]
    with pytest.raises(DatasetError, match=r"it has 3\. Use --objects up to 3 or a smaller --shots than 5"):
        evaluate_scenes(tree, objects=(2, 4), scenes=1, encoder=HueEncoder())
