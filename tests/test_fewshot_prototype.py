"""SimpleShot prototypes: partial_fit equals fit, the fitted temperature, the open-set gate; calibration metrics."""
import numpy as np
import pytest

from fastvg.fewshot import create_head
from fastvg.fewshot.calibration import auroc, calibrate, expected_calibration_error


@pytest.mark.parametrize("name", ["prototype", "lda"])
def test_partial_fit_equals_fit_from_scratch(sota_features, name):
    a = np.concatenate([sota_features[k][:5] for k in ("apple", "pen")])
    b = np.concatenate([sota_features["pen"][5:7], sota_features["cup"][:5]])
    la = ["apple"] * 5 + ["pen"] * 5
    lb = ["pen"] * 2 + ["cup"] * 5
    inc = create_head(name).fit(a, la).partial_fit(b, lb)
    full = create_head(name).fit(np.concatenate([a, b]), la + lb)
    q = np.concatenate([sota_features[k][10:] for k in ("apple", "pen", "cup")])
    assert list(inc.classes_) == ["apple", "cup", "pen"]
    np.testing.assert_allclose(inc.predict_proba(q), full.predict_proba(q), atol=1e-5)


def test_fitted_scale_is_chosen_on_the_support(sota_features):
    x = np.concatenate([sota_features[k][:5] for k in ("apple", "pen", "cup", "shoe")])
    y = [k for k in ("apple", "pen", "cup", "shoe") for _ in range(5)]
    head = create_head("prototype", fit_scale=True).fit(x, y)
    assert 1.0 <= head.scale_ <= 100.0 and head.scale_ != head.scale
    assert create_head("prototype", fit_scale=True).fit(x[:5], y[:5]).scale_ == head.scale  # one label: kept


def test_without_the_gate_rows_sum_to_one(sota_features):
    x = np.concatenate([sota_features[k][:5] for k in ("apple", "pen")])
    head = create_head("prototype", none_cosine=None).fit(x, ["apple"] * 5 + ["pen"] * 5)
    np.testing.assert_allclose(head.predict_proba(sota_features["cup"]).sum(axis=1), 1.0, atol=1e-5)


def test_auroc_and_ece_on_known_values():
    assert auroc(np.array([0.9, 0.8]), np.array([0.1, 0.2])) == 1.0
    assert auroc(np.array([0.1]), np.array([0.9])) == 0.0
    assert auroc(np.array([0.5, 0.5]), np.array([0.5])) == 0.5
    assert expected_calibration_error(np.array([1.0, 1.0]), np.array([1, 1])) == 0.0
    assert expected_calibration_error(np.array([0.9] * 10), np.array([1] * 5 + [0] * 5)) == pytest.approx(0.4)


def test_calibration_of_the_default_head_on_sota(sota_features):
    """Small run: the sure tier is precise and never-taught labels are mostly not claimed."""
    rep = calibrate(sota_features, ways=20, shots=5, queries=10, episodes=4, seed=0, taught=(1,))
    assert rep.tiers["sure"].precision >= 0.9 and rep.tiers["sure"].share >= 0.3
    assert abs(sum(t.share for t in rep.tiers.values()) - 1.0) < 1e-9
    assert rep.open_set[0].taught == 1 and rep.open_set[0].auroc >= 0.9
    assert rep.open_set[0].never_taught_hedged >= 0.8


def test_lda_uses_the_within_label_scatter(sota_features):
    """With scatter to estimate, LDA differs from nearest mean (shrinkage 1); both far above chance (1/6)."""
    labels = ["bottle", "glass", "thermos", "cup", "marker", "pen"]
    x = np.concatenate([sota_features[k][:8] for k in labels])
    y = [k for k in labels for _ in range(8)]
    q = np.concatenate([sota_features[k][8:16] for k in labels])
    truth = np.repeat(labels, 8)
    lda = create_head("lda", none_cosine=None).fit(x, y)
    mean = create_head("lda", none_cosine=None, shrinkage=1.0).fit(x, y)
    assert not np.allclose(lda.predict_proba(q), mean.predict_proba(q), atol=1e-3)
    acc = [np.mean(h.classes_[h.predict_proba(q).argmax(1)] == truth) for h in (lda, mean)]
    assert min(acc) >= 0.6


def test_large_support_partial_fit_stays_close_to_a_full_fit(sota_features):
    """Above EXACT_UP_TO rows, partial_fit keeps the last fit's centring mean: same answers, nearly same scores."""
    from fastvg.fewshot.prototypes import PrototypeHead

    rng = np.random.default_rng(0)
    base = np.concatenate(list(sota_features.values()))
    # 600 labels x 5 examples made of real SOTA features, perturbed (3,000 rows)
    x = np.abs(base[rng.integers(0, len(base), 3000)] + 0.3 * rng.standard_normal((3000, base.shape[1])))
    x = x.astype(np.float32)
    y = [f"l{i // 5}" for i in range(3000)]
    head = PrototypeHead().fit(x[:2500], y[:2500])
    for start in range(2500, 3000, 5):  # one new label at a time, as the agent learns them
        head.partial_fit(x[start:start + 5], y[start:start + 5])
    assert head._n_at_fit == 2500  # no full refit on the way: the incremental path was used
    full = PrototypeHead().fit(x, y)
    q = x[::37] + 0.05
    assert list(head.classes_) == list(full.classes_)
    a, b = head.predict_proba(q), full.predict_proba(q)
    assert np.array_equal(a.argmax(axis=1), b.argmax(axis=1))
    assert np.abs(a - b).max() < 0.05
