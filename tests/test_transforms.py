"""Feature transforms: the power transform is elementwise; whitening is fitted on the support alone."""

import numpy as np
import pytest

from fastvg.fewshot.transforms import available_transforms, create_transform


def test_power_is_elementwise_and_fits_nothing():
    x = np.array([[0.0, 1.0, 4.0, -9.0]], dtype=np.float32)
    t = create_transform("power", beta=0.5).fit(np.zeros((3, 4), np.float32))
    assert np.allclose(t.transform(x), [[0.0, 1.0, 2.0, -3.0]])
    assert np.allclose(create_transform("power", beta=1.0).transform(x), x)
    assert np.allclose(create_transform("power", beta=0.25).transform(x), np.sign(x) * np.abs(x) ** 0.25)
    with pytest.raises(ValueError):
        create_transform("power", beta=0.0)


def test_whitening_is_fitted_on_the_support_only_and_is_row_wise():
    rng = np.random.default_rng(0)
    support = rng.normal(size=(12, 40)).astype(np.float32) * np.linspace(0.1, 3.0, 40, dtype=np.float32)
    queries = rng.normal(size=(7, 40)).astype(np.float32)
    t = create_transform("whiten", shrinkage=0.3).fit(support)
    before = (t.mean_.copy(), t.basis_.copy(), t.gain_.copy())
    all_at_once = t.transform(queries)
    one_by_one = np.concatenate([t.transform(queries[i : i + 1]) for i in range(len(queries))])
    assert np.allclose(all_at_once, one_by_one, atol=1e-5)  # a query does not depend on the others
    for a, b in zip(before, (t.mean_, t.basis_, t.gain_)):
        assert np.array_equal(a, b)  # transforming queries changes nothing fitted
    assert np.allclose(t.mean_, support.mean(axis=0), atol=1e-5)


def test_whitening_evens_out_the_support_variances():
    rng = np.random.default_rng(1)
    support = rng.normal(size=(30, 10)) * np.array([10.0] + [1.0] * 9)
    out = create_transform("whiten", shrinkage=0.05).fit(support).transform(support)
    var = out.var(axis=0)
    assert var.max() / var.min() < 3.0 < support.var(axis=0).max() / support.var(axis=0).min()


def test_names():
    assert available_transforms() == ["identity", "power", "whiten"]
    with pytest.raises(ValueError, match="unknown transform"):
        create_transform("pca")
