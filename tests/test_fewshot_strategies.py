"""Episodic meta-training: it learns, and a saved head reloads to identical outputs."""

import numpy as np
import pytest

from fastvg.fewshot import create_head
from fastvg.fewshot.base import load_head, save_head
from fastvg.fewshot.episodes import EpisodeSampler
from fastvg.fewshot.strategies import train_episodic_head

BACKGROUND = ["apple", "banana", "book", "boot", "bottle", "box", "clothespin", "cup", "desk_lamp", "glass"]
NEW = ["laptop", "marker", "pen", "rubber_duck", "screwdriver"]


@pytest.mark.parametrize("name,params", [("matching", {}), ("matching-fce", {"hidden": 32, "steps": 2})])
def test_saved_episodic_head_reloads_to_identical_outputs(sota_features, tmp_path, name, params):
    background = {k: sota_features[k] for k in BACKGROUND}
    head = train_episodic_head(
        name, background, ways=5, shots=2, queries=3, episodes=60, seed=0, lr=3e-3, head_params=params
    )
    losses = np.asarray(head.loss_history_)
    assert losses[-15:].mean() < losses[:15].mean()  # meta-training learns
    ep = EpisodeSampler({k: sota_features[k] for k in NEW}, 5, 5, 5, seed=1).sample()
    unfitted = tmp_path / "unfitted.npz"
    save_head(head, unfitted)
    head.fit(ep.support, ep.support_labels)
    assert head.loss_history_ == []  # a meta-trained head does no further training
    before = head.predict_proba(ep.query)
    fitted = tmp_path / "fitted.npz"
    save_head(head, fitted)
    np.testing.assert_array_equal(load_head(fitted).predict_proba(ep.query), before)
    again = load_head(unfitted).fit(ep.support, ep.support_labels)
    np.testing.assert_array_equal(again.predict_proba(ep.query), before)
    assert np.mean(head.classes_[before.argmax(1)] == np.asarray(ep.query_labels)) >= 0.6


def test_saved_online_heads_reload_to_identical_outputs(sota_features, tmp_path):
    ep = EpisodeSampler({k: sota_features[k] for k in NEW}, 5, 5, 5, seed=2).sample()
    for name in ("matching", "prototype", "lda"):
        head = create_head(name, seed=3).fit(ep.support, ep.support_labels)
        path = save_head(head, tmp_path / f"{name}.npz")
        np.testing.assert_array_equal(load_head(path).predict_proba(ep.query), head.predict_proba(ep.query))


def test_a_file_that_is_not_a_head_says_so(tmp_path):
    from fastvg.errors import FastvgError

    bad = tmp_path / "x.npz"
    bad.write_bytes(b"not a head")
    with pytest.raises(FastvgError, match="train-episodic"):
        load_head(bad)
