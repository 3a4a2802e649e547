"""Matching Network heads on real SOTA features: attention, training, gradients, the fast parametrisation."""

import numpy as np
import pytest
import torch

from fastvg.fewshot import create_head
from fastvg.fewshot.base import one_hot
from fastvg.fewshot.episodes import EpisodeSampler
from fastvg.fewshot.matching import _FullContextEmbeddings, _ThesisEmbeddings

LABELS = ["banana", "boot", "glass", "marker", "rubber_duck"]


@pytest.fixture(scope="module")
def episode(sota_features):
    return EpisodeSampler({k: sota_features[k] for k in LABELS}, ways=5, shots=3, queries=5, seed=2).sample()


def test_fce_attention_weights_sum_to_one(episode):
    head = create_head("matching-fce", seed=0, epochs=2).fit(episode.support, episode.support_labels)
    attn = head.attention(episode.query)
    assert attn.shape == (len(episode.query), len(episode.support))
    assert attn.min() >= 0.0
    np.testing.assert_allclose(attn.sum(axis=1), 1.0, atol=1e-5)


@pytest.mark.parametrize(
    "name,params", [("matching", {}), ("matching", {"init": "random", "hidden": 64}), ("matching-fce", {"hidden": 32})]
)
def test_online_training_lowers_the_loss(episode, name, params):
    head = create_head(name, seed=0, epochs=15, **params).fit(episode.support, episode.support_labels)
    loss = head.loss_history_
    assert len(loss) == 15 and loss[-1] < 0.9 * loss[0]


def test_fce_gradients_reach_every_part(episode):
    torch.manual_seed(0)
    module = _FullContextEmbeddings(episode.support.shape[1], hidden=16, steps=2)
    classes, index = np.unique(episode.support_labels, return_inverse=True)
    onehot = torch.from_numpy(one_hot(index, len(classes)))
    x = torch.from_numpy(episode.support)
    loss = torch.nn.functional.cross_entropy(
        module.logits(x, onehot, x, exclude_diagonal=True), torch.from_numpy(index)
    )
    loss.backward()
    for part in ("g0", "f0", "context", "reader"):
        grads = [p.grad for p in getattr(module, part).parameters()]
        assert all(g is not None and torch.isfinite(g).all() for g in grads), part
        assert sum(float(g.abs().sum()) for g in grads) > 0, part


def test_identity_start_is_the_cosine_matching_network(episode):
    head = create_head("matching", epochs=0).fit(episode.support, episode.support_labels)
    s = episode.support / np.linalg.norm(episode.support, axis=1, keepdims=True)
    q = episode.query / np.linalg.norm(episode.query, axis=1, keepdims=True)
    classes, index = np.unique(episode.support_labels, return_inverse=True)
    logits = (q @ s.T) @ one_hot(index, len(classes))
    expected = np.exp(logits) / np.exp(logits).sum(axis=1, keepdims=True)
    np.testing.assert_allclose(head.predict_proba(episode.query), expected, atol=1e-5)


def test_span_update_equals_the_full_dense_layer_under_gradient_descent(episode):
    """W = I + M B^T trained by SGD gives the same layer as the full identity-initialised W trained by SGD."""
    x = torch.from_numpy(episode.support)
    dim = x.shape[1]
    classes, index = np.unique(episode.support_labels, return_inverse=True)
    onehot = torch.from_numpy(one_hot(index, len(classes)))
    y = torch.from_numpy(index)
    full = _ThesisEmbeddings(dim, dim, "identity")
    span = _ThesisEmbeddings(dim, dim, "identity", basis=torch.linalg.qr(x.T, mode="reduced").Q.contiguous())
    for module in (full, span):
        opt = torch.optim.SGD(module.parameters(), lr=0.5)
        for _ in range(3):
            opt.zero_grad()
            torch.nn.functional.cross_entropy(module.logits(x, onehot, x, exclude_diagonal=True), y).backward()
            opt.step()
    q = torch.from_numpy(episode.query)
    with torch.no_grad():
        np.testing.assert_allclose(span.target(q).numpy(), full.target(q).numpy(), atol=1e-4)
        np.testing.assert_allclose(span.support(x).numpy(), full.support(x).numpy(), atol=1e-4)
