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
