"""Episode sampling: sizes, seeds, and that a query never sits in the support set."""

import numpy as np
import pytest

from fastvg.errors import FastvgError
from fastvg.fewshot.episodes import EpisodeSampler


@pytest.mark.parametrize("protocol", ["standard", "thesis"])
def test_queries_never_in_support_and_sizes(sota_features, protocol):
    sampler = EpisodeSampler(sota_features, ways=5, shots=5, queries=10, seed=1, protocol=protocol)
    for ep in sampler.episodes(30):
        assert set(ep.support_ids).isdisjoint(ep.query_ids)
        assert len(ep.support) == 25 and len(ep.query) == 50 and len(ep.labels) == 5
        for (lbl, i), row in zip(ep.query_ids, ep.query):
            np.testing.assert_array_equal(row, sota_features[lbl][i])
        for (lbl, i), row in zip(ep.support_ids, ep.support):
            np.testing.assert_array_equal(row, sota_features[lbl][i])


def test_thesis_protocol_keeps_one_fixed_query_set(sota_features):
    sampler = EpisodeSampler(sota_features, ways=20, shots=10, queries=10, seed=0, protocol="thesis")
    first, second = sampler.sample(), sampler.sample()
    assert sorted(first.query_ids) == sorted(second.query_ids)
    assert first.support_ids != second.support_ids
    assert len(set(first.query_ids)) == 200


def test_same_seed_same_episodes_other_seed_other(sota_features):
    a = [e.support_ids for e in EpisodeSampler(sota_features, 5, 1, 5, seed=4).episodes(5)]
    b = [e.support_ids for e in EpisodeSampler(sota_features, 5, 1, 5, seed=4).episodes(5)]
    c = [e.support_ids for e in EpisodeSampler(sota_features, 5, 1, 5, seed=5).episodes(5)]
    assert a == b and a != c


def test_too_few_images_says_what_to_lower(sota_features):
    """The refusal names what the set can give: the most ways at these shots, the most shots at these ways."""
    with pytest.raises(FastvgError, match=r"use --ways 20 \(or fewer\)"):
        EpisodeSampler(sota_features, ways=21, shots=5, queries=10)
    with pytest.raises(FastvgError, match=r"use --shots 10 \(or fewer\)"):
        EpisodeSampler(sota_features, ways=5, shots=15, queries=10)


def test_thesis_protocol_gives_a_short_label_fewer_queries(sota_features):
    features = {**sota_features, "cup": sota_features["cup"][:19]}
    sampler = EpisodeSampler(features, ways=20, shots=10, queries=10, seed=0, protocol="thesis")
    ep = sampler.sample()
    assert len(sampler.query_pool["cup"]) == 9 and ep.support_labels.count("cup") == 10
    assert set(ep.support_ids).isdisjoint(ep.query_ids) and len(ep.query) == 199
