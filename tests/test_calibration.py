"""The memory's own confidence model (fastvg.fewshot.calibration) on generated features with known overlap,
the capped tier of labels still learning, and the measurement behind `fastvg calibration`."""

import math

import numpy as np

from fastvg import Agent
from fastvg.config import DialogueSettings, Settings, capped_tier
from fastvg.fewshot.base import create_head
from fastvg.fewshot.calibration import (
    PRIOR,
    ConfidenceModel,
    conformal_threshold,
    effective_count,
    error_bound,
    evidence,
    fit_confidence,
    held_out_frames,
)


def clusters(
    n_labels: int, per_label: int, spread: float, dim: int = 64, seed: int = 0, pairs: float = 0.0
) -> tuple[np.ndarray, list[str], np.ndarray]:
    """Non-negative features around random centres; pairs: how far each odd label's centre is pulled
    onto its even neighbour's (0: unrelated, 1: the same centre); returns features, labels, centres."""
    rng = np.random.default_rng(seed)
    centres = rng.random((n_labels, dim)).astype(np.float32) ** 3
    for j in range(1, n_labels, 2):
        centres[j] = (1 - pairs) * centres[j] + pairs * centres[j - 1]
    x = np.concatenate([np.abs(c + spread * rng.normal(size=(per_label, dim))) for c in centres]).astype(np.float32)
    return x, [f"l{j:02d}" for j in range(n_labels) for _ in range(per_label)], centres


def make():
    return create_head("prototype")


def tiers_of(model, head, queries) -> tuple[np.ndarray, np.ndarray]:
    proba = head.predict_proba(queries)
    conf = model.confidence(proba)
    best = proba.argmax(axis=1)
    return np.array([model.tier(float(c)) for c in conf[np.arange(len(best)), best]]), best


def test_separated_labels_open_the_top_tier_and_it_is_right():
    x, y, _ = clusters(24, 10, spread=0.08)
    model = fit_confidence(make, x, y, seed=0)
    assert model.calibrated and model.known > 0 and model.novel > 0
    assert math.isfinite(model.sure_at)
    head = make().fit(x, y)
    q, qy, _ = clusters(24, 20, spread=0.08, seed=0)  # same centres (same seed), fresh noise below
    rng = np.random.default_rng(5)
    q = np.abs(q + 0.02 * rng.normal(size=q.shape)).astype(np.float32)
    tiers, best = tiers_of(model, head, q)
    right = np.asarray(head.classes_)[best] == np.asarray(qy)
    sure = tiers == "sure"
    assert sure.mean() > 0.5 and right[sure].mean() >= 0.95


def test_never_seen_labels_rarely_reach_the_top_tier():
    x, y, _ = clusters(24, 10, spread=0.1, seed=1)
    taught = [i for i, lbl in enumerate(y) if int(lbl[1:]) < 12]
    new = [i for i, lbl in enumerate(y) if int(lbl[1:]) >= 12]
    xt, yt = x[taught], [y[i] for i in taught]
    model = fit_confidence(make, xt, yt, seed=0)
    head = make().fit(xt, yt)
    tiers, _ = tiers_of(model, head, x[new])
    assert np.mean(tiers == "sure") <= 0.05


def test_the_top_tier_waits_for_nineteen_never_seen_objects():
    """A new object beats every one of m never-seen objects with a chance of 1 / (m + 1), however many frames
    each has: "This is" at 95% needs 19 labels to leave out; "I think" opens before."""
    small = fit_confidence(make, *clusters(12, 10, spread=0.08)[:2], seed=0)
    assert small.calibrated and small.sure_at == math.inf and math.isfinite(small.likely_at)
    assert math.isfinite(fit_confidence(make, *clusters(20, 10, spread=0.08)[:2], seed=0).sure_at)


def test_a_new_look_alike_of_a_taught_label_is_not_named_sure():
    """Labels in look-alike pairs; the memory holds 15 whole pairs and one of each of 10 more: the other
    halves, shown as new objects, look like a taught label, and are not named with "This is"."""
    x, y, _ = clusters(50, 12, spread=0.05, seed=3, pairs=0.8)
    label = np.array([int(v[1:]) for v in y])
    taught = (label < 30) | (label % 2 == 0)
    model = fit_confidence(make, x[taught], list(np.asarray(y)[taught]), seed=0)
    head = make().fit(x[taught], list(np.asarray(y)[taught]))
    assert math.isfinite(model.sure_at)
    tiers, best = tiers_of(model, head, x[~taught])
    assert np.mean(np.isin(np.asarray(head.classes_)[best], [f"l{j:02d}" for j in range(30, 50, 2)])) > 0.9
    assert np.mean(tiers == "sure") <= 0.05


def test_effective_count_counts_objects_not_frames():
    rng = np.random.default_rng(0)
    groups = np.repeat(np.arange(6), 10)
    alike = np.repeat(rng.normal(size=6), 10)  # frames of one label score the same: one frame each
    assert effective_count(alike, groups) == 6.0
    many = np.repeat(np.arange(40), 10)
    independent = rng.normal(size=400)  # the label says nothing about the score: (nearly) every frame counts
    assert effective_count(independent, many) > 250
    assert effective_count(np.zeros(0), np.zeros(0)) == 0.0 and effective_count(np.ones(3), np.arange(3)) == 3.0


def test_overlapping_pairs_keep_the_top_tier_honest():
    """Each odd label is nearly its even neighbour: about half the frames are confusable."""
    x, y, _ = clusters(24, 10, spread=0.08, seed=2, pairs=0.97)
    model = fit_confidence(make, x, y, seed=0)
    head = make().fit(x, y)
    q, qy, _ = clusters(24, 20, spread=0.08, seed=2, pairs=0.97)
    tiers, best = tiers_of(model, head, q[1::2])
    right = np.asarray(head.classes_)[best] == np.asarray(qy)[1::2]
    sure = tiers == "sure"
    assert right.mean() < 0.9  # the set really is hard
    assert sure.sum() == 0 or right[sure].mean() >= 0.9


def test_too_small_memories_use_the_prior():
    x, y, _ = clusters(2, 6, spread=0.05)
    assert fit_confidence(make, x, y) is PRIOR  # two labels: nothing can be left out as never seen
    x1, y1, _ = clusters(5, 1, spread=0.05)
    assert fit_confidence(make, x1, y1) is PRIOR  # one example each: nothing known to score
    assert not PRIOR.calibrated
    assert PRIOR.tier(0.99) == "unsure" and PRIOR.tier(0.0) == "unsure"


def test_confidence_keeps_the_heads_order():
    x, y, _ = clusters(8, 6, spread=0.1)
    model = fit_confidence(make, x, y)
    head = make().fit(x, y)
    proba = head.predict_proba(x[:20] * 1.01)
    conf = model.confidence(proba)
    assert conf.shape == proba.shape and np.all((conf >= 0) & (conf <= 1))
    for p, c in zip(proba, conf):
        order = np.argsort(-p, kind="stable")
        assert np.all(np.diff(c[order]) <= 1e-6)


def test_held_out_frames_score_every_example_once_each_way():
    x, y, _ = clusters(10, 4, spread=0.1)
    frames = held_out_frames(make, x, y, folds=5)
    assert frames.known == 40 and frames.novel == 40
    assert not frames.right[frames.never_seen].any()
    assert evidence(np.array([[0.7, 0.2, 0.05]])).shape == (1, 3, 3)


def test_bounds_and_thresholds():
    assert error_bound(np.array([0.0]), np.array([32.0]))[0] <= 0.05 < error_bound(np.array([0.0]), np.array([20.0]))[0]
    conf = np.linspace(0.0, 1.0, 200)
    right = conf > 0.3  # everything above 0.3 right
    t = conformal_threshold(conf, right, np.ones(200), precision=0.95)
    assert 0.0 < t <= 0.35
    assert conformal_threshold(conf[:10], right[:10], np.ones(10), 0.95) == math.inf  # too few frames


def test_capped_tier():
    s = DialogueSettings()
    assert capped_tier("sure", 4, s) == "unsure" and capped_tier("likely", 1, s) == "unsure"
    assert capped_tier("sure", 5, s) == "sure" and capped_tier("unknown", 2, s) == "unknown"


def colour(rgb, i: int) -> np.ndarray:
    """A 64 x 64 frame of one colour with a little noise."""
    rng = np.random.default_rng(i)
    return np.clip(np.array(rgb, np.float32) + rng.normal(0, 6, (64, 64, 3)), 0, 255).astype(np.uint8)


COLOURS = {"tomato": (220, 40, 30), "lime": (60, 210, 50), "sky": (60, 120, 230), "lemon": (230, 220, 40)}


def test_labels_under_five_examples_are_recognised_capped_at_not_sure(tmp_path):
    with Agent.open(tmp_path / "m", Settings(encoder="colour-histogram")) as agent:
        agent.respond("This is a tomato.", colour(COLOURS["tomato"], 0))
        preds = agent.recognise(colour(COLOURS["tomato"], 1))
        assert [p.label for p in preds] == ["tomato"] and preds[0].tier == "unsure"
        r = agent.respond("What is this?", colour(COLOURS["tomato"], 2))
        assert r.text == "I am not sure. Is this a tomato?"
        r = agent.respond("yes")
        assert r.text == "Please, show me more examples of tomato." and agent.known_labels() == {"tomato": 2}
        for name, rgb in COLOURS.items():
            for i in range(3, 7):
                agent.respond(f"This is a {name}.", colour(rgb, i))
        counts = agent.known_labels()
        assert counts["tomato"] == 6 and all(counts[n] == 4 for n in COLOURS if n != "tomato")
        for name, rgb in COLOURS.items():
            best = agent.recognise(colour(rgb, 50))[0]
            assert best.label == name
            if name != "tomato":
                assert best.tier in ("unsure", "unknown")  # still learning: never "This is" / "I think"
        assert "still learning" in agent.respond("what do you know?").text


def test_the_confidence_model_is_kept_with_the_memory_and_refitted_when_stale(tmp_path, monkeypatch):
    import fastvg.agent as agent_module
    from fastvg.fewshot.calibration import calibration_key, saved_model, saved_text

    settings = Settings(encoder="colour-histogram")
    with Agent.open(tmp_path / "m", settings) as agent:
        for name, rgb in COLOURS.items():
            for i in range(6):
                agent.respond(f"This is a {name}.", colour(rgb, i))
        agent.retrain()  # a full refit: the model is fitted and kept
        fitted = agent.model.confidence
    assert fitted.calibrated
    fits = []
    real_fit = agent_module.fit_confidence

    def counting_fit(*args, **kwargs):
        fits.append(1)
        return real_fit(*args, **kwargs)

    monkeypatch.setattr(agent_module, "fit_confidence", counting_fit)
    with Agent.open(tmp_path / "m", settings) as agent:
        assert agent.model.confidence == fitted and fits == []  # unchanged memory: nothing fitted at open
        agent.memory.add(colour(COLOURS["sky"], 40), "sky")  # changed behind the agent's back
    with Agent.open(tmp_path / "m", settings) as agent:
        assert len(fits) == 1 and agent.model.confidence.known > fitted.known  # stale: fitted again
    with Agent.open(tmp_path / "m", Settings(encoder="colour-histogram", seed=1)) as agent:
        assert len(fits) == 2  # other settings: another key
    # the saved text: read back under its own key only, and garbage is no model
    key = calibration_key([1, 2], ["a", "b"], {"head": "prototype"})
    assert saved_model(saved_text(fitted, key), key) == fitted
    assert saved_model(saved_text(fitted, key), "other") is None
    assert saved_model("{not json", key) is None and saved_model(None, key) is None
    assert saved_model(saved_text(PRIOR, key), key) == PRIOR


def test_a_label_that_is_not_the_best_is_held_to_its_share_of_what_the_best_leaves():
    """The model is fitted on each frame's best label; another label's chance is held to its share (by the
    head's probabilities) of 1 - the best one's, whatever the fit, so a row's chances add up to at most 1 (a fit
    that leaned on the open-set evidence alone once gave every label of a known object's region a chance near
    the best one's)."""
    degenerate = ConfidenceModel((0.25, 0.49, 0.0), -0.39, 0.9, 0.9, 0.1)
    proba = np.array([[0.9, 0.05, 0.03, 0.01], [0.3, 0.28, 0.2, 0.1]])
    raw = 1.0 / (1.0 + np.exp(-(evidence(proba) @ np.array(degenerate.weights) + degenerate.bias)))
    assert raw[0, 1] > 0.5  # what the fit alone would say of the second label: "found"
    conf = degenerate.confidence(proba)
    assert conf[0, 0] == np.float32(raw[0, 0]) and conf[1, 0] == np.float32(raw[1, 0])  # the best: as fitted
    assert (conf[:, 1:] <= 1.0 - conf[:, :1] + 1e-6).all()
    assert conf[0, 1] < 0.1  # below "unsure": not found where another label is sure
    rng = np.random.default_rng(0)
    for _ in range(50):
        p = rng.dirichlet(np.ones(6), size=4) * rng.uniform(0.2, 1.0, (4, 1))
        model = ConfidenceModel(tuple(rng.normal(0, 1, 3)), float(rng.normal()), 0.9, 0.8, 0.1)
        c = model.confidence(p)
        best = p.argmax(axis=1)
        top = c[np.arange(4), best]
        others = np.where(np.eye(6, dtype=bool)[best], 0.0, c)
        assert (others <= 1.0 - top[:, None] + 1e-6).all() and (c.sum(axis=1) <= 1.0 + 1e-5).all()
