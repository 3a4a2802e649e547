"""SimpleShot prototypes: partial_fit equals fit, the fitted temperature, the open-set gate; calibration metrics."""

import numpy as np
import pytest

from fastvg.fewshot import create_head
from fastvg.fewshot.reliability import auroc, calibrate, expected_calibration_error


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
    """Small run, tiers fitted on each support as a memory would: the top tiers are precise and used,
    never-taught labels are mostly not claimed and never "This is" with one label taught."""
    rep = calibrate(sota_features, ways=20, shots=5, queries=10, episodes=4, seed=0, taught=(1,))
    assert rep.tiers["sure"].precision >= 0.95 and rep.tiers["likely"].precision >= 0.8
    assert rep.tiers["sure"].share + rep.tiers["likely"].share >= 0.3
    assert rep.open_set[0].never_taught_sure == 0.0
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
        head.partial_fit(x[start : start + 5], y[start : start + 5])
    assert head._n_at_fit == 2500  # no full refit on the way: the incremental path was used
    full = PrototypeHead().fit(x, y)
    q = x[::37] + 0.05
    assert list(head.classes_) == list(full.classes_)
    a, b = head.predict_proba(q), full.predict_proba(q)
    assert np.array_equal(a.argmax(axis=1), b.argmax(axis=1))
    assert np.abs(a - b).max() < 0.05


def _reference_prototypes(x: np.ndarray, y: list[str]) -> tuple[np.ndarray, np.ndarray]:
    """SimpleShot's definition, written the obvious way: normalised means of normalised (centred) rows."""
    from fastvg.fewshot.prototypes import l2_normalise

    classes = sorted(set(y))
    centred, raw = l2_normalise(x - x.mean(axis=0)), l2_normalise(x)
    pick = [np.array([lbl == c for lbl in y]) for c in classes]
    return (
        l2_normalise(np.stack([centred[m].mean(axis=0) for m in pick])),
        l2_normalise(np.stack([raw[m].mean(axis=0) for m in pick])),
    )


@pytest.mark.parametrize("grouped", [True, False])
def test_fit_computes_simpleshot_prototypes(sota_features, grouped):
    """The one-pass weighted-sum fit gives the textbook prototypes, rows grouped by label or interleaved."""
    from fastvg.fewshot import prototypes

    labels = sorted(sota_features)
    x = np.concatenate([sota_features[k] for k in labels])
    y = [k for k in labels for _ in range(20)]
    if not grouped:
        perm = np.random.default_rng(1).permutation(len(y))
        x, y = x[perm], [y[i] for i in perm]
    head = create_head("prototype").fit(x, y)
    centred, raw = _reference_prototypes(x, y)
    assert list(head.classes_) == labels
    np.testing.assert_allclose(head.prototypes_, centred, atol=2e-6)
    np.testing.assert_allclose(head.raw_prototypes_, raw, atol=2e-6)
    # chunk boundaries that split labels add each part once
    index = np.array([labels.index(lbl) for lbl in y])
    sums = prototypes.weighted_class_sums(x, index, len(labels), np.ones((1, len(y))), chunk=7)[0]
    np.testing.assert_allclose(
        sums, np.stack([x[index == i].sum(axis=0) for i in range(len(labels))]), rtol=1e-5, atol=1e-4
    )
    # mostly one row per class (scattered rank by rank rather than reduced by a product)
    index = np.arange(len(y)) // 2 if grouped else np.arange(len(y))
    k = int(index.max()) + 1
    w = np.random.default_rng(2).uniform(0.5, 2.0, (2, len(y)))
    sums = prototypes.weighted_class_sums(x, index, k, w, chunk=64)
    for j in range(2):
        want = np.stack([(w[j, index == i, None] * x[index == i]).sum(axis=0) for i in range(k)])
        np.testing.assert_allclose(sums[j], want, rtol=1e-5, atol=1e-4)


def test_one_example_has_no_centred_direction_but_a_gate(sota_features):
    """A single example equals the support mean: no centred prototype (zero, not NaN), the gate still works."""
    head = create_head("prototype").fit(sota_features["apple"][:1], ["apple"])
    assert np.all(head.prototypes_ == 0)
    p_apple = head.predict_proba(sota_features["apple"][1:])[:, 0]
    p_shoe = head.predict_proba(sota_features["shoe"])[:, 0]
    assert np.isfinite(p_apple).all() and np.median(p_apple) > np.median(p_shoe)


def test_gate_from_the_best_ranked_labels_matches_the_exact_gate(sota_features):
    """Above gate_candidates labels the gate reads the raw prototypes of the best-ranked labels only; on SOTA
    queries against 200 labels (10 per object, from different images) it equals the gate over every label."""
    rng = np.random.default_rng(0)
    labels = sorted(sota_features)
    rows, names = [], []
    for k in labels:
        for j in range(10):  # label k/j: two of images 0..9 of object k, perturbed
            rows += [sota_features[k][i] * rng.uniform(0.8, 1.2, sota_features[k].shape[1]) for i in (j, (j + 1) % 10)]
            names += [f"{k}/{j}"] * 2
    x = np.stack(rows).astype(np.float32)
    q = np.concatenate([sota_features[k][10:] for k in labels])
    fast = create_head("prototype", gate_candidates=16).fit(x, names)
    exact = create_head("prototype", gate_candidates=None).fit(x, names)
    assert len(fast.classes_) == 200
    np.testing.assert_allclose(fast.predict_proba(q), exact.predict_proba(q), atol=1e-6)
    # and what the gate is for: untaught objects stay low either way
    few = create_head("prototype", gate_candidates=1).fit(x[:40], names[:40])  # apple and ball labels only
    assert few.predict_proba(sota_features["shoe"]).max(axis=1).mean() < 0.5


def test_the_default_head_does_not_import_torch():
    """Opening an agent creates its head: the Matching Networks' torch import (seconds) must not come with it."""
    import subprocess
    import sys

    code = (
        "import sys; from fastvg.fewshot import create_head, available_heads; create_head('prototype');"
        "assert 'matching' in available_heads(); print('torch' in sys.modules)"
    )
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True)
    assert out.stdout.strip() == "False"


def test_weighted_class_sums_match_a_plain_loop_on_any_grouping():
    """Random sizes, label patterns (runs, interleaved, singletons), weights and chunk sizes: the chunked
    sums equal a per-class loop."""
    from hypothesis import given, settings
    from hypothesis import strategies as st

    from fastvg.fewshot.prototypes import weighted_class_sums

    @settings(max_examples=60, deadline=None)
    @given(
        n=st.integers(1, 300),
        k=st.integers(1, 40),
        chunk=st.integers(1, 200),
        sort=st.booleans(),
        seed=st.integers(0, 2**31 - 1),
    )
    def check(n, k, chunk, sort, seed):
        rng = np.random.default_rng(seed)
        index = rng.integers(0, k, n)
        if sort:
            index = np.sort(index)
        x = rng.standard_normal((n, 7)).astype(np.float32)
        w = rng.uniform(0, 2, (2, n)).astype(np.float32)
        got = weighted_class_sums(x, index, k, w, chunk=chunk)
        for j in range(2):
            want = np.zeros((k, 7), np.float64)
            for i in range(n):
                want[index[i]] += w[j, i] * x[i]
            np.testing.assert_allclose(got[j], want, rtol=1e-4, atol=1e-4)

    check()


def test_dot_rows_splits_large_products_and_equals_the_plain_one():
    from fastvg.fewshot.ops import SPLIT_ROWS, dot_rows

    rng = np.random.default_rng(3)
    for rows in (SPLIT_ROWS - 1, SPLIT_ROWS, 2 * SPLIT_ROWS + 1):
        m = rng.random((rows, 64), dtype=np.float32)
        for q in (rng.random((1, 64), dtype=np.float32), rng.random((7, 64), dtype=np.float32)):
            np.testing.assert_allclose(dot_rows(q, m), q @ m.T, rtol=1e-6, atol=1e-6)
