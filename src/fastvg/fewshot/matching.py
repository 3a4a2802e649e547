"""Matching Network heads.

``matching`` is the thesis variant (SPEC 2.3): support features go through g
(dense, ReLU, L2), target features through f (its own dense, ReLU, L2); the
cosine of the target with each support item is summed per label and a softmax
over labels gives the confidences. Trained with the online strategy (SPEC 2.4):
the support set is also the target set.
"""
from __future__ import annotations

from collections.abc import Sequence

import numpy as np
import torch
from torch import nn

from fastvg.fewshot.base import check_fit_input, one_hot, register_head


class _ThesisEmbeddings(nn.Module):
    """g and f of the thesis: one dense layer each, then ReLU and L2 normalisation."""

    def __init__(self, dim: int, hidden: int) -> None:
        super().__init__()
        self.g = nn.Linear(dim, hidden)
        self.f = nn.Linear(dim, hidden)

    def support(self, x: torch.Tensor) -> torch.Tensor:
        return nn.functional.normalize(torch.relu(self.g(x)), dim=1)

    def target(self, x: torch.Tensor) -> torch.Tensor:
        return nn.functional.normalize(torch.relu(self.f(x)), dim=1)


def matching_logits(target: torch.Tensor, support: torch.Tensor, support_onehot: torch.Tensor,
                    exclude_diagonal: bool = False) -> torch.Tensor:
    """Per-label sums of cosine similarities, (n_target, n_classes): the softmax input of SPEC 2.3.

    Inputs are L2-normalised embeddings; exclude_diagonal drops each target's
    similarity with itself (online training, where targets are the support).
    """
    sim = target @ support.T
    if exclude_diagonal:
        sim = sim - torch.diag_embed(torch.diagonal(sim))
    return sim @ support_onehot


class MatchingNetwork:
    """The thesis's Matching Network head, trained online on its own support set.

    Parameters: hidden (embedding size of g and f), epochs and lr (Adam,
    full-batch; the thesis trained 100 epochs), seed (weight init),
    leave_one_out (a target is not matched against itself during training,
    otherwise the task is trivial and the loss says nothing).
    """

    def __init__(self, hidden: int = 512, epochs: int = 100, lr: float = 1e-3, seed: int = 0,
                 leave_one_out: bool = True) -> None:
        self.hidden = hidden
        self.epochs = epochs
        self.lr = lr
        self.seed = seed
        self.leave_one_out = leave_one_out

    def fit(self, features: np.ndarray, labels: Sequence[str]) -> "MatchingNetwork":
        """Train g and f on the support set used as target set; keep the support for prediction."""
        x, classes, index = check_fit_input(features, labels)
        gen = torch.Generator().manual_seed(self.seed)
        with torch.random.fork_rng(devices=[]):
            torch.manual_seed(int(torch.randint(0, 2**31 - 1, (1,), generator=gen)))
            model = _ThesisEmbeddings(x.shape[1], self.hidden)
        xs = torch.from_numpy(x)
        onehot = torch.from_numpy(one_hot(index, len(classes)))
        targets = torch.from_numpy(index)
        self.loss_history_: list[float] = []
        if len(classes) > 1 and self.epochs > 0:
            opt = torch.optim.Adam(model.parameters(), lr=self.lr)
            loo = self.leave_one_out and x.shape[0] > len(classes)
            for _ in range(self.epochs):
                opt.zero_grad()
                logits = matching_logits(model.target(xs), model.support(xs), onehot, exclude_diagonal=loo)
                loss = nn.functional.cross_entropy(logits, targets)
                loss.backward()
                opt.step()
                self.loss_history_.append(float(loss.detach()))
        model.eval()
        with torch.no_grad():
            self.support_embeddings_ = model.support(xs)
        self.model_ = model
        self.support_onehot_ = onehot
        self.classes_ = classes
        return self

    def predict_proba(self, features: np.ndarray) -> np.ndarray:
        """Confidence per label (n, n_classes), softmax over per-label summed cosines."""
        q = torch.from_numpy(np.asarray(features, dtype=np.float32).reshape(-1, self.model_.f.in_features))
        with torch.no_grad():
            logits = matching_logits(self.model_.target(q), self.support_embeddings_, self.support_onehot_)
            return torch.softmax(logits, dim=1).numpy()


register_head("matching", MatchingNetwork)
