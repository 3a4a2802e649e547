"""The two training strategies of SPEC 2.4 for heads with trainable embeddings (the Matching Networks).

A trainable head exposes a torch module with
``logits(support, support_onehot, query, exclude_diagonal) -> (n_query, n_classes)``.

- Online (:func:`train_online`): the support set is used as target set (each
  support item classified against the others: its similarity with itself is
  left out, otherwise the task is trivial), full batch, Adam; this runs inside
  ``fit`` every time a label is learned or updated.
- Episodic (:func:`train_episodic`): meta-training on n-way k-shot episodes of
  background labels (Vinyals et al. 2016); a head trained so classifies new
  labels with ``fit`` only storing the support set (``epochs=0``).
  :func:`train_episodic_head` does it for a registered head name and returns
  a head ready to be saved with :func:`fastvg.fewshot.base.save_head`.
"""

from __future__ import annotations

import threading
from collections.abc import Iterator, Mapping
from contextlib import contextmanager
from typing import Any, Protocol

import numpy as np
import torch
from torch import nn

from fastvg.errors import FastvgError
from fastvg.fewshot.base import Head, create_head, one_hot
from fastvg.fewshot.episodes import EpisodeSampler
from fastvg.progress import progress

_THREADS_LOCK = threading.Lock()
_THREADS_DEPTH = 0
_THREADS_SAVED = 1


@contextmanager
def single_threaded() -> Iterator[None]:
    """Run torch on one intra-op thread inside the block (re-entrant, thread-safe), then restore.

    The heads' tensors are small (a few hundred rows): on a busy 2-core
    machine torch's thread pool made a 0.4 s fit take 20 s, so heads train and
    predict single-threaded. The setting is process-wide while a block runs.
    """
    global _THREADS_DEPTH, _THREADS_SAVED
    with _THREADS_LOCK:
        if _THREADS_DEPTH == 0:
            _THREADS_SAVED = torch.get_num_threads()
            torch.set_num_threads(1)
        _THREADS_DEPTH += 1
    try:
        yield
    finally:
        with _THREADS_LOCK:
            _THREADS_DEPTH -= 1
            if _THREADS_DEPTH == 0:
                torch.set_num_threads(_THREADS_SAVED)


class MatchingModule(Protocol):
    """What the strategies need of a head's torch module."""

    def parameters(self): ...

    def train(self, mode: bool = True): ...

    def logits(
        self, support: torch.Tensor, support_onehot: torch.Tensor, query: torch.Tensor, exclude_diagonal: bool = False
    ) -> torch.Tensor: ...


def train_online(
    module: MatchingModule,
    x: torch.Tensor,
    index: torch.Tensor,
    n_classes: int,
    epochs: int,
    lr: float,
    leave_one_out: bool = True,
) -> list[float]:
    """Train on the support set used as target set; returns the loss of every epoch.

    Nothing is trained with one label (the loss is zero) or zero epochs.
    leave_one_out only applies when some label has two examples.
    """
    history: list[float] = []
    if n_classes < 2 or epochs <= 0:
        return history
    onehot = torch.from_numpy(one_hot(index.numpy(), n_classes))
    loo = leave_one_out and x.shape[0] > n_classes
    opt = torch.optim.Adam(module.parameters(), lr=lr)
    module.train()
    with single_threaded():
        for _ in range(epochs):
            opt.zero_grad()
            loss = nn.functional.cross_entropy(module.logits(x, onehot, x, exclude_diagonal=loo), index)
            loss.backward()
            opt.step()
            history.append(float(loss.detach()))
    module.train(False)
    return history


def episode_loss(
    module: MatchingModule, support: np.ndarray, support_labels: list[str], query: np.ndarray, query_labels: list[str]
) -> torch.Tensor:
    """Cross-entropy of one episode's queries against its support set."""
    classes, s_index = np.unique(np.asarray(support_labels), return_inverse=True)
    q_index = np.searchsorted(classes, np.asarray(query_labels))
    onehot = torch.from_numpy(one_hot(s_index, len(classes)))
    logits = module.logits(torch.from_numpy(support), onehot, torch.from_numpy(query))
    return nn.functional.cross_entropy(logits, torch.from_numpy(q_index.astype(np.int64)))


def train_episodic(module: MatchingModule, sampler: EpisodeSampler, episodes: int, lr: float) -> list[float]:
    """Meta-train on ``episodes`` episodes from the sampler (one Adam step each); returns every episode's loss."""
    opt = torch.optim.Adam(module.parameters(), lr=lr)
    module.train()
    history = []
    with single_threaded():
        for ep in progress(sampler.episodes(episodes), total=episodes, desc="meta-training", unit="ep"):
            opt.zero_grad()
            loss = episode_loss(module, ep.support, ep.support_labels, ep.query, ep.query_labels)
            loss.backward()
            opt.step()
            history.append(float(loss.detach()))
    module.train(False)
    return history


class EpisodicHead(Head, Protocol):
    """A meta-trained head: its meta-training losses and how it was meta-trained (ways, shots, ...)."""

    loss_history_: list[float]
    episodic_: dict[str, int]


def train_episodic_head(
    name: str,
    features_by_label: Mapping[str, np.ndarray],
    ways: int,
    shots: int,
    queries: int,
    episodes: int,
    seed: int = 0,
    lr: float = 1e-3,
    head_params: Mapping[str, object] | None = None,
) -> EpisodicHead:
    """A head of a registered trainable kind (matching, matching-fce) meta-trained on episodes.

    The returned head is not fitted: ``fit(support)`` stores a support set and,
    because it was meta-trained, does no further training (epochs=0).
    ``loss_history_`` holds the meta-training losses.
    """
    params = dict(head_params or {})
    params["seed"] = seed
    params["epochs"] = 0
    head: Any = create_head(name, **params)  # a trainable head: loss_history_ and episodic_ are set below
    init = getattr(head, "init_module", None)
    if init is None:
        raise FastvgError(f"The {name} head has nothing to meta-train; use matching or matching-fce.")
    dim = int(next(iter(features_by_label.values())).shape[1])
    module = init(dim)
    sampler = EpisodeSampler(features_by_label, ways, shots, queries, seed=seed)
    head.loss_history_ = train_episodic(module, sampler, episodes, lr)
    head.episodic_ = {"ways": ways, "shots": shots, "queries": queries, "episodes": episodes, "seed": seed}
    return head
