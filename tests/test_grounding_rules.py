"""The rules grounding decides with: the memory's region model, detect's and locate's use of the tiers, the scan cache.

Composed scenes of generated objects with known boxes and the hue-histogram
encoder (grounding_fixtures); scores are set by hand where a rule needs a case
the colours do not give.
"""

from __future__ import annotations

import numpy as np
import pytest

from fastvg.fewshot.calibration import PRIOR, ConfidenceModel
from fastvg.fewshot.regions import (
    MAX_VIEWS,
    REGION_SIDE,
    LabelOrder,
    ViewTally,
    calibration_rows,
    label_offsets,
    region_view,
    shifted,
    views_next_example,
)
from fastvg.grounding.detector import Scan, merge_parts
from fastvg.grounding.relations import neighbour
from fastvg.grounding.types import Detection, contains
from grounding_fixtures import HueEncoder, object_image, open_taught_agent, scene

KINDS = ("plain", "stripes", "checker")


@pytest.fixture(scope="module")
def agent(tmp_path_factory):
    a = open_taught_agent(tmp_path_factory.mktemp("rules") / "memory")
    yield a
    a.close()


def test_region_view_is_small_and_keeps_the_aspect():
    img = np.zeros((300, 450, 3), dtype=np.uint8)
    small = region_view(img)
    assert small.shape == (round(REGION_SIDE * 300 / 450), REGION_SIDE, 3)
    tiny = np.zeros((40, 60, 3), dtype=np.uint8)
    assert region_view(tiny) is tiny  # never enlarged


def test_a_stored_example_is_viewed_small_exactly_when_calibration_rows_would_read_it():
    """views_next_example (the agent's choice at learn time) agrees with calibration_rows on the memory it makes,
    across small memories (many views a label) and large ones (3 a label, a fixed subset of labels)."""
    rng = np.random.default_rng(0)
    for n_labels in (2, 7, 45, 90):
        labels: list[str] = []
        counts: dict[str, int] = {}
        order, tally = LabelOrder(), ViewTally({})  # what the agent keeps beside its counts; an import's run
        for i in range(6 * n_labels):
            lbl = f"label {int(rng.integers(n_labels))}"
            wanted = views_next_example(lbl, counts)
            assert views_next_example(lbl, counts, order=order) == wanted == tally.next(lbl), (n_labels, i)
            labels.append(lbl)
            if lbl not in counts:
                order = order.plus(lbl)
            counts[lbl] = counts.get(lbl, 0) + 1
            assert wanted == (i in set(calibration_rows(labels, list(range(len(labels)))).tolist())), (n_labels, i)
        assert order == LabelOrder.of(counts)


def test_an_import_that_knows_its_labels_views_what_calibration_rows_reads_once_it_is_stored():
    """ViewTally with the plan's labels (an ImageFolder import): exactly the final memory's calibration_rows,
    not the more views a count growing label by label picks (a small memory takes many of each label)."""
    rng = np.random.default_rng(1)
    for n_labels, before in ((5, 0), (20, 30), (45, 60), (300, 400)):
        labels = [f"label {int(rng.integers(n_labels))}" for _ in range(before)]
        planned = [f"label {int(rng.integers(n_labels))}" for _ in range(8 * n_labels)]
        counts = {lbl: labels.count(lbl) for lbl in set(labels)}
        tally, running = ViewTally(counts, planned), ViewTally(counts)
        viewed = [before + i for i, lbl in enumerate(planned) if tally.next(lbl)]
        unplanned = sum(running.next(lbl) for lbl in planned)
        everything = labels + planned
        wanted = calibration_rows(everything, list(range(len(everything)))).tolist()
        assert viewed == [r for r in wanted if r >= before], n_labels
        assert len(viewed) <= unplanned


def test_an_import_stores_the_region_views_and_the_confidence_model_so_the_next_open_fits_nothing(
    tmp_path, monkeypatch
):
    """`fastvg memory import` (a lazy agent's import_folder) stores each example the region model will view
    small with its view, through the agent, and leaves the memory fitted as an open would: reopened, it fits
    no confidence model and its first look at a scene encodes the crops only."""
    import fastvg.agent as agent_module
    from fastvg.agent import Agent
    from grounding_fixtures import ALL_COLOURS, write_tree

    tree = write_tree(tmp_path / "tree", labels=tuple(ALL_COLOURS), per_label=12)  # 12 labels x 12
    enc = HueEncoder()
    with Agent.open(tmp_path / "m", encoder=enc, lazy=True) as a:
        assert a.import_folder(tree).added == 144
        # each image encoded once, and once small when the final memory's calibration_rows reads it
        examples = a.memory.examples()
        rows = calibration_rows([e.label for e in examples], [e.id for e in examples])
        assert enc.images == 144 + len(rows) and len(rows) == MAX_VIEWS
        stored = a.memory.features.get_many(a._region_key(), [e.image_sha256 for e in examples])
        assert set(stored) == {examples[r].image_sha256 for r in rows}
    monkeypatch.setattr(agent_module, "fit_confidence", lambda *a, **k: pytest.fail("the open refitted"))
    enc = HueEncoder()
    with Agent.open(tmp_path / "m", encoder=enc) as a:
        assert a.model.confidence.calibrated
        a.detect(scene(["red", "blue"], seed=2).image)
        assert enc.images <= 8  # the crops; no example's view


def test_a_memory_taught_by_a_chat_is_kept_fitted_so_the_next_open_fits_nothing(tmp_path, monkeypatch):
    """Incremental recalibrations are not written as they happen; closing the agent writes the model fitted on
    every example it holds, under the key a full refit reads: reopened, it fits no confidence model and gives
    the same confidences."""
    import fastvg.agent as agent_module
    from fastvg.agent import Agent
    from grounding_fixtures import ALL_COLOURS, teach

    labels = tuple(ALL_COLOURS)[:8]
    probe = object_image(labels[2], np.random.default_rng(9))
    with Agent.open(tmp_path / "m", encoder=HueEncoder()) as a:
        teach(a, labels=labels, shots=5)
        assert a.model.confidence.calibrated and a._model.calibrated_rows == 40  # recalibrated while learning
        before = a.recognise(probe, top=3)
    monkeypatch.setattr(agent_module, "fit_confidence", lambda *a, **k: pytest.fail("the open refitted"))
    with Agent.open(tmp_path / "m", encoder=HueEncoder()) as a:
        assert a.model.confidence.calibrated
        after = a.recognise(probe, top=3)
    assert [(p.label, round(p.score, 6)) for p in after] == [(p.label, round(p.score, 6)) for p in before]


def test_calibration_rows_are_bounded_and_stable_as_the_memory_grows():
    labels = [f"label {i // 5}" for i in range(5000)]  # 1,000 labels x 5
    ids = list(range(5000))
    rows = calibration_rows(labels, ids)
    assert len(rows) <= MAX_VIEWS
    chosen = {labels[r] for r in rows}
    assert len(chosen) >= 2 and all(sum(labels[r] == lbl for r in rows) >= 3 for lbl in chosen)
    grown = calibration_rows(labels + ["label 0"] * 3, [*ids, 5000, 5001, 5002])
    assert set(rows.tolist()) == set(grown.tolist())  # the earliest examples: the same views are reused
    small = calibration_rows(["a", "a", "b", "b", "c"], [1, 2, 3, 4, 5])
    assert small.tolist() == [0, 1, 2, 3, 4]


def test_the_region_model_is_fitted_when_grounding_needs_it_and_its_views_are_encoded_when_stored(tmp_path):
    from fastvg.agent import Agent
    from grounding_fixtures import COLOURS, teach

    enc = HueEncoder()
    with Agent.open(tmp_path / "m", encoder=enc) as a:
        teach(a, labels=tuple(COLOURS))  # 4 labels x 5 examples
        # per example taught: its own encode, its object view's (fewshot.views, read by the memory's view
        # choice) and its region view's (all 20 are in the region model's sample): no fit yet
        assert enc.images == 3 * 20
        sc = scene(["red", "blue"], seed=2)
        a.detect(sc.image)
        crops = enc.images - 60
        assert crops <= 8  # the first look at a scene encodes its crops only, no view of an example
        a.detect(sc.image)  # the same frame and head: the scan is reused, nothing encoded
        assert enc.images - 60 == crops
        a.learn("red", object_image("red", np.random.default_rng(0)))  # the 6th red: beyond the sample
        before = enc.images
        a.detect(sc.image)  # refitted for the new head: only the crops are encoded
        assert enc.images - before <= 8 + 1
        model = a.region_model
        assert model.calibrated and model is a.region_model
    enc = HueEncoder()
    with Agent.open(tmp_path / "m", encoder=enc) as a:  # reopened: the views' features are in the memory
        a.detect(sc.image)
        assert enc.images <= 8


def test_locate_after_detect_on_the_same_frame_encodes_nothing(agent):
    sc = scene(["red", "blue", "green"], seed=7)
    agent.detect(sc.image)
    before = agent.encoder.images
    for o in sc.objects:
        assert contains(o.box, *agent.locate(sc.image, o.label)[0].centre)
    assert agent.encoder.images == before


@pytest.mark.parametrize("kind", KINDS)
def test_an_absent_label_is_not_located(agent, kind):
    for seed in range(4):
        present = [("red", "blue"), ("green", "yellow"), ("red", "yellow"), ("blue",)][seed]
        sc = scene(list(present), seed=40 + seed, kind=kind)
        for absent in sorted({"red", "blue", "green", "yellow"} - set(present)):
            assert agent.locate(sc.image, absent) == [], (kind, seed, absent)


def _scan_with(agent, image, rows, tier=None):
    """A scan of image whose proposals' scores are replaced by rows (label -> score), in proposal order; the
    whole frame scores nothing (its background's colour may be a taught label's). tier: the tier function
    (default the agent's region tiers)."""
    scan = Scan(image, agent.encoder, agent._score_matrix, tier or agent._tier)
    classes = list(scan.classes)
    scores = np.zeros((len(scan.boxes), len(classes)), dtype=np.float32)
    for i, row in enumerate(rows[: len(scan.boxes)]):
        for lbl, v in row.items():
            scores[i, classes.index(lbl)] = v
    scan.scores = scores
    scan._whole = (np.zeros(len(classes), dtype=np.float32), np.asarray(classes))  # nor the whole frame
    return scan


def _bands(label: str, score: float) -> str:
    """Fixed tiers for testing the detector's rule apart from any memory's calibration."""
    return "sure" if score >= 0.9 else "likely" if score >= 0.6 else "unsure" if score >= 0.3 else "unknown"


def test_overlapping_places_of_one_label_are_one_object_whose_centre_left_of_reads():
    # the sun's two recognised halves: the right one alone would put the sun right of the vulture
    vulture = Detection("vulture", 0.95, (130, 35, 336, 241), "sure")
    halves = [
        Detection("sun", 0.9, (197, 351, 312, 479), "sure"),
        Detection("sun", 0.6, (141, 315, 243, 419), "likely"),
    ]
    rose = Detection("rose", 0.7, (418, 42, 535, 159), "likely")
    merged = merge_parts([vulture, *halves, rose])
    assert [d.label for d in merged] == ["vulture", "sun", "rose"]
    sun = merged[1]
    assert sun.box == (141, 315, 312, 479) and (sun.score, sun.tier) == (0.9, "sure")
    # the sun lies below the vulture (its centre 6.5 px left, 259 px down): not left of it; the rose is right of it
    assert neighbour(vulture, merged, "left") is None
    assert neighbour(vulture, merged, "right") == rose
    # apart, or of different labels, they stay as they are; a union that meets a third box takes it in too
    apart = [Detection("sun", 0.9, (0, 0, 10, 10)), Detection("sun", 0.8, (20, 0, 30, 10))]
    assert merge_parts(apart) == apart
    assert merge_parts([vulture, Detection("rose", 0.5, (300, 200, 400, 300))])[1].box == (300, 200, 400, 300)
    chain = [
        Detection("a", 0.9, (0, 0, 10, 10)),
        Detection("a", 0.8, (20, 0, 30, 10)),
        Detection("a", 0.7, (5, 0, 25, 10)),
    ]
    assert merge_parts(chain) == [Detection("a", 0.9, (0, 0, 30, 10))]


def test_left_of_is_true_of_every_object_on_that_side_and_nearest_of_one():
    from fastvg.experiments.scenes import SceneObject, _on_side, _truth_neighbour

    flower, sign, flag = (
        SceneObject("yellow flower", (144, 256, 305, 417), "f.png"),
        SceneObject("no entry sign", (160, 86, 290, 216), "s.png"),
        SceneObject("red flag", (364, 260, 499, 395), "r.png"),
    )
    objects = [flower, sign, flag]
    # the two stacked left of the flag are 206.5 and 207 pixels away along x, the sign 176.5 higher: both are
    # left of the flag (more beside it than above), and the nearest is the flower, straight left of it
    assert _truth_neighbour(objects, flag, "left") is flower
    assert _on_side(objects, flag, "left", "yellow flower") and _on_side(objects, flag, "left", "no entry sign")
    assert not _on_side(objects, flag, "left", "red flag") and not _on_side(objects, flag, "right", "yellow flower")
    assert not _on_side(objects, flag, "left", None)  # "I can't see anything left of the red flag."


def test_left_of_means_more_beside_than_above_or_below():
    from fastvg.grounding.relations import beside

    mantis = Detection("mantis", 0.9, (119, 337, 291, 438), "sure")  # centre (205, 387.5)
    rose = Detection("rose", 0.9, (109, 61, 310, 231), "sure")  # straight above it, its centre 0.5 px right
    can = Detection("garbage can", 0.9, (315, 298, 444, 450), "sure")
    assert neighbour(mantis, [mantis, rose, can], "right") == can  # not the rose above it
    assert neighbour(mantis, [mantis, rose, can], "left") is None
    assert neighbour(can, [mantis, rose, can], "left") == mantis  # the rose is further up than it is left
    assert beside((0, 0), (-10, 9.9), "left") and not beside((0, 0), (-10, 10), "left")
    assert not beside((0, 0), (10, 0), "left") and beside((0, 0), (10, 0), "right")
    with pytest.raises(ValueError):
        beside((0, 0), (1, 0), "above")


def test_detect_names_likely_regions_or_its_one_best_guess(agent):
    sc = scene(["red", "blue", "green"], seed=3, kind="plain")
    assert np.isfinite(agent.region_model.likely_at)  # this memory's regions can be "likely"
    scan = _scan_with(agent, sc.image, [{"red": 0.35}, {"blue": 0.7}, {"green": 0.35}], _bands)
    assert [d.label for d in scan.detect()] == ["blue"]  # the unsure ones are not mentioned beside it
    scan = _scan_with(agent, sc.image, [{"red": 0.35}, {"blue": 0.45}, {"green": 0.35}], _bands)
    (guess,) = scan.detect()
    assert guess.label == "blue" and guess.tier == "unsure"  # one best guess


def test_locate_counts_a_region_whose_best_label_is_another(agent):
    sc = scene(["red", "blue"], seed=5, kind="plain")
    model = agent.region_model
    scan = _scan_with(agent, sc.image, [{"red": 0.6, "yellow": 0.3}, {"blue": 0.9}])
    assert scan.locate("yellow") and scan.locate("yellow")[0].box == scan.boxes[0]
    assert scan.locate("yellow")[0].tier == agent._tier("yellow", 0.3)
    assert scan.locate("green") == []  # no region gives green a naming tier
    assert model.unsure_at <= 0.3


class _HubHead:
    """A head that scores a row's own label (its feature 0) by feature 1, and "hub" on every row by feature 2."""

    def fit(self, features, labels):
        self.classes_ = np.asarray(sorted(set(labels)))
        return self

    def predict_proba(self, features):
        f = np.asarray(features)
        p = np.full((f.shape[0], len(self.classes_)), 0.01)
        p[:, list(self.classes_).index("hub")] = f[:, 2]
        p[np.arange(f.shape[0]), f[:, 0].astype(int)] = f[:, 1]
        return p / p.sum(axis=1, keepdims=True) * 0.9


def test_presence_offsets_judge_a_label_by_how_it_scores_other_objects():
    rng = np.random.default_rng(0)
    labels = ["a", "b", "c", "d", "hub"]
    y = [lbl for lbl in labels for _ in range(6)]
    x = np.column_stack(
        [[labels.index(lbl) for lbl in y], rng.uniform(0.1, 0.8, len(y)), rng.uniform(0.1, 0.5, len(y))]
    ).astype(np.float32)
    model = ConfidenceModel((0.0, 0.0, 1.0), 1.0, float("inf"), float("inf"), 0.1)
    offsets = label_offsets(_HubHead, x, y, x, model)
    assert offsets["hub"] < 0 < min(offsets[lbl] for lbl in "abcd")  # "hub" scores every other object high
    assert label_offsets(_HubHead, x, y, x, PRIOR) == {}  # nothing to judge against
    assert label_offsets(_HubHead, x[:12], y[:12], x[:12], model) == {}  # two labels
    s = np.array([0.05, 0.5, 0.95], dtype=np.float32)
    assert np.allclose(shifted(s, 0.0), s) and (shifted(s, -1.0) < s).all() and (shifted(s, 1.0) > s).all()


def test_locate_reads_the_labels_scores_through_presence(agent):
    sc = scene(["red", "blue"], seed=5, kind="plain")
    scan = _scan_with(agent, sc.image, [{"red": 0.6, "yellow": 0.3}, {"blue": 0.9}])
    assert scan.locate("yellow")
    scan.presence = lambda lbl, s: shifted(s, -5.0) if lbl == "yellow" else s
    assert scan.locate("yellow") == [] and scan.locate("blue")  # yellow judged down, blue as it was
    agent.detect(sc.image)  # the region model and its offsets are fitted
    offset = agent._regions._fitted.offsets.get("red", 0.0)
    assert agent._presence("red", np.array([0.5], np.float32))[0] == pytest.approx(shifted(np.array([0.5]), offset)[0])


def test_the_pointed_answer_is_worded_with_the_regions_tiers(agent):
    sc = scene(["red", "blue", "green"], seed=11, kind="stripes")
    found = {d.label: d for d in agent.detect(sc.image)}
    for o in sc.objects:
        x0, y0, x1, y1 = o.box
        reply = agent.respond("What is this?", sc.image, point=((x0 + x1) / 2, (y0 + y1) / 2))
        top = reply.predictions[0]
        assert top.label == o.label
        if o.label in found and reply.box == found[o.label].box:
            assert top.tier == found[o.label].tier and top.score == pytest.approx(found[o.label].score)
        agent.respond("no", None)


def test_evaluate_scenes_reports_false_locates(tmp_path):
    from fastvg.experiments.scenes import evaluate_scenes
    from grounding_fixtures import write_tree

    report = evaluate_scenes(write_tree(tmp_path / "tree"), objects=(2,), scenes=3, encoder=HueEncoder())
    (row,) = report.rows
    assert row.false_locate_asked == 3 * 2 and row.false_locate <= 1 / 6
