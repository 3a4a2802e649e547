"""The contract every registered few-shot head keeps, checked on real SOTA features (lite0).

SOTA: Small Objects daTAset, José Miguel Cano Santín (2019), CC BY 4.0.
"""

import numpy as np
import pytest

from fastvg.fewshot import available_heads, create_head
from fastvg.fewshot.episodes import EpisodeSampler

HEADS = available_heads()


@pytest.fixture(scope="module")
def episode(sota_features):
    """A fixed 5-way 5-shot episode with 10 queries per label, from 5 SOTA labels."""
    labels = ["apple", "book", "cup", "shoe", "spoon"]
    return EpisodeSampler({k: sota_features[k] for k in labels}, ways=5, shots=5, queries=10, seed=3).sample()


def test_the_expected_heads_are_registered():
    assert {"matching", "matching-fce", "prototype"} <= set(HEADS)


@pytest.mark.parametrize("name", HEADS)
def test_head_contract(name, episode, sota_features):
    head = create_head(name, seed=7)
    assert head.fit(episode.support, episode.support_labels) is head
    assert list(head.classes_) == sorted(set(episode.support_labels))
    proba = head.predict_proba(episode.query)
    assert proba.shape == (len(episode.query), 5)
    assert np.all(np.isfinite(proba)) and proba.min() >= 0.0 and proba.max() <= 1.0
    assert np.all(proba.sum(axis=1) <= 1.0 + 1e-5)
    # a single query gives the same row as in a batch; predicting has no side effects
    np.testing.assert_allclose(head.predict_proba(episode.query[:1]), proba[:1], atol=1e-5)
    np.testing.assert_array_equal(head.predict_proba(episode.query), proba)
    # deterministic with a seed: a second head of the same seed agrees exactly
    again = create_head(name, seed=7).fit(episode.support, episode.support_labels)
    np.testing.assert_allclose(again.predict_proba(episode.query), proba, atol=1e-6)
    # far above chance (20%) on this small SOTA subset
    acc = np.mean(head.classes_[proba.argmax(axis=1)] == np.asarray(episode.query_labels))
    assert acc >= 0.8, f"{name}: {acc:.2f}"


@pytest.mark.parametrize("name", HEADS)
def test_one_label_is_not_certain_of_everything_for_the_default_head(name, sota_features):
    """With one learned label every head still returns valid rows; the default head doubts strangers."""
    head = create_head(name, seed=0).fit(sota_features["apple"][:5], ["apple"] * 5)
    others = np.concatenate([sota_features[k][:5] for k in ("laptop", "shoe", "spoon", "book")])
    proba = head.predict_proba(others)
    assert proba.shape == (20, 1) and proba.min() >= 0.0 and proba.max() <= 1.0 + 1e-6
    if name == "prototype":
        own = head.predict_proba(sota_features["apple"][10:])
        assert np.median(proba) < 0.3 < np.median(own)


def test_unknown_head_name_says_what_to_do():
    from fastvg.errors import UnknownHeadError

    with pytest.raises(UnknownHeadError, match="choose one of"):
        create_head("no-such-head")


@pytest.mark.parametrize("name", HEADS)
def test_head_base_contract(name, episode, tmp_path):
    """Registration name, NotFittedError before fit, get_params / clone, partial_fit = fit, save then load."""
    from fastvg.errors import NotFittedError
    from fastvg.fewshot.base import HeadBase, load_head, save_head

    head = create_head(name, seed=7)
    assert isinstance(head, HeadBase) and head.name == name
    with pytest.raises(NotFittedError, match="fit"):
        head.predict_proba(episode.query)
    twin = head.clone()
    assert type(twin) is type(head) and twin.get_params() == head.get_params() and not twin.is_fitted()
    head.fit(episode.support, episode.support_labels)
    proba = head.predict_proba(episode.query)
    assert not head.clone().is_fitted()
    np.testing.assert_allclose(
        head.clone().fit(episode.support, episode.support_labels).predict_proba(episode.query), proba, atol=1e-6
    )
    if head.supports_partial_fit:  # examples added later give the head a fit on all of them gives
        half = len(episode.support_labels) // 2
        grown = create_head(name, seed=7).fit(episode.support[:half], episode.support_labels[:half])
        grown.partial_fit(episode.support[half:], episode.support_labels[half:])
        assert list(grown.classes_) == list(head.classes_)
        np.testing.assert_allclose(grown.predict_proba(episode.query), proba, atol=1e-5)
    if head.supports_save:
        loaded = load_head(save_head(head, tmp_path / f"{name}.npz"))
        assert type(loaded) is type(head) and loaded.get_params() == head.get_params()
        np.testing.assert_allclose(loaded.predict_proba(episode.query), proba, atol=1e-6)


def test_registry_lists_names_without_importing_torch():
    import subprocess
    import sys

    code = (
        "import sys; from fastvg.fewshot import available_heads; from fastvg import available_encoders;"
        "assert 'matching' in available_heads() and 'conv4-sota' in available_encoders();"
        "print('torch' in sys.modules)"
    )
    assert (
        subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True).stdout.strip()
        == "False"
    )
