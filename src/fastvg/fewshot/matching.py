"""Matching Network heads (Vinyals et al. 2016).

``matching`` is the thesis variant (SPEC 2.3): support features go through g
(dense, ReLU, L2), target features through f (its own dense, ReLU, L2); the
cosine of the target with each support item is summed per label and a softmax
over labels gives the confidences. Trained with the online strategy (SPEC 2.4):
the support set is also the target set.

What makes it fast (the thesis needed 26 s for 20-way 10-shot; the lead's first
port 5 s): g and f are square (hidden = feature size) and start as the
identity, so before any training the head is already a cosine Matching
Network (the encoder's features are non-negative, so ReLU(I x) = x); online
training then only needs a few epochs. And the online update of each dense
layer is kept in the span of the support set: W = I + M B^T with B an
orthonormal basis of the support features (n <= 200 columns) and M trained.
Under plain gradient descent this is exactly the full dense layer's training
(its gradient G x^T only ever lies in that span); with Adam it is the same
layer trained with per-coordinate steps in the support's basis. An epoch so
costs O(n^2 dim) instead of O(n dim^2). ``init="random"`` with ``hidden=512``
and 100 epochs is the thesis-style baseline (benchmarks/retrain.py).

``matching-fce`` adds the full-context embeddings of Vinyals et al.: g is a
bidirectional LSTM over the support set on top of a dense layer
(g(x_i, S) = g'(x_i) + h_fwd_i + h_bwd_i), f an attention LSTM that reads the
support embeddings for ``steps`` steps (input [f'(x), r_{k-1}], h_k = LSTM
output + f'(x), r_k = softmax(h_k g(S)^T) g(S)).

Both heads can be meta-trained with the episodic strategy
(:func:`fastvg.fewshot.strategies.train_episodic_head`) and saved.
"""

from __future__ import annotations

from collections.abc import Iterator, Sequence
from contextlib import contextmanager
from typing import Any, Self

import numpy as np
import torch
from torch import nn

from fastvg.fewshot.base import HeadBase, register_head
from fastvg.fewshot.ops import check_fit_input, class_means, l2_normalise, one_hot, open_set_gate, open_set_proba
from fastvg.fewshot.strategies import single_threaded, train_online


def matching_logits(
    target: torch.Tensor, support: torch.Tensor, support_onehot: torch.Tensor, exclude_diagonal: bool = False
) -> torch.Tensor:
    """Per-label sums of cosine similarities, (n_target, n_classes): the softmax input of SPEC 2.3.

    Inputs are L2-normalised embeddings; exclude_diagonal drops each target's
    similarity with itself (online training, where targets are the support).
    """
    sim = target @ support.T
    if exclude_diagonal:
        sim = sim - torch.diag_embed(torch.diagonal(sim))
    return sim @ support_onehot


@contextmanager
def _seeded(seed: int) -> Iterator[None]:
    """A block in which torch's global generator is seeded from seed (and restored afterwards)."""
    gen = torch.Generator().manual_seed(seed)
    with torch.random.fork_rng(devices=[]):
        torch.manual_seed(int(torch.randint(0, 2**31 - 1, (1,), generator=gen)))
        yield


class _ThesisEmbeddings(nn.Module):
    """g and f of the thesis: one dense layer each, then ReLU and L2 normalisation.

    init "identity" (hidden must equal dim) or "random" (torch's default init).
    With a basis (dim, r), each layer is W = I + M B^T (+ b) and only M and b train.
    """

    def __init__(self, dim: int, hidden: int, init: str = "identity", basis: torch.Tensor | None = None) -> None:
        super().__init__()
        self.dim, self.hidden, self.init = dim, hidden, init
        if basis is not None:
            if hidden != dim:
                raise ValueError("a span-restricted layer needs hidden == dim")
            self.register_buffer("basis", basis)
            r = basis.shape[1]
            self.mg = nn.Parameter(torch.zeros(dim, r))
            self.mf = nn.Parameter(torch.zeros(dim, r))
            self.bg = nn.Parameter(torch.zeros(dim))
            self.bf = nn.Parameter(torch.zeros(dim))
            self.g = self.f = None
        else:
            self.basis = None
            self.g = nn.Linear(dim, hidden)
            self.f = nn.Linear(dim, hidden)
            if init == "identity":
                if hidden != dim:
                    raise ValueError(f"identity init needs hidden == feature size ({dim}), got {hidden}")
                with torch.no_grad():
                    for layer in (self.g, self.f):
                        layer.weight.copy_(torch.eye(dim))
                        layer.bias.zero_()

    def _dense(self, x: torch.Tensor, which: str, coords: torch.Tensor | None = None) -> torch.Tensor:
        if self.basis is None:
            layer = self.g if which == "g" else self.f
            assert layer is not None  # set whenever there is no basis
            return layer(x)
        m, b = (self.mg, self.bg) if which == "g" else (self.mf, self.bf)
        z = x @ self.basis if coords is None else coords
        return x + z @ m.T + b

    def support(self, x: torch.Tensor, coords: torch.Tensor | None = None) -> torch.Tensor:
        return nn.functional.normalize(torch.relu(self._dense(x, "g", coords)), dim=1)

    def target(
        self, x: torch.Tensor, support: torch.Tensor | None = None, coords: torch.Tensor | None = None
    ) -> torch.Tensor:
        return nn.functional.normalize(torch.relu(self._dense(x, "f", coords)), dim=1)

    def logits(
        self, support: torch.Tensor, support_onehot: torch.Tensor, query: torch.Tensor, exclude_diagonal: bool = False
    ) -> torch.Tensor:
        coords = support @ self.basis if self.basis is not None else None
        q_coords = coords if query is support else None  # online training: targets are the support
        return matching_logits(
            self.target(query, coords=q_coords), self.support(support, coords), support_onehot, exclude_diagonal
        )


class _FullContextEmbeddings(nn.Module):
    """Vinyals et al.'s full-context embeddings over dense base embeddings g' and f' of size hidden."""

    def __init__(self, dim: int, hidden: int, steps: int) -> None:
        super().__init__()
        self.dim, self.hidden, self.steps = dim, hidden, steps
        self.g0 = nn.Linear(dim, hidden)
        self.f0 = nn.Linear(dim, hidden)
        with torch.no_grad():  # f' and g' start equal: a cosine in the same random projection
            self.f0.weight.copy_(self.g0.weight)
            self.f0.bias.copy_(self.g0.bias)
        self.context = nn.LSTM(hidden, hidden, batch_first=True, bidirectional=True)
        self.reader = nn.LSTMCell(2 * hidden, hidden)

    def support(self, x: torch.Tensor) -> torch.Tensor:
        """g(x_i, S) (n, hidden): g'(x_i) plus both directions of the LSTM over the support sequence."""
        e = self.g0(x)
        out, _ = self.context(e[None])
        return e + out[0, :, : self.hidden] + out[0, :, self.hidden :]

    def read(self, x: torch.Tensor, support: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        """f(x, S) (m, hidden) after ``steps`` attention reads, and the last attention weights (m, n)."""
        e = self.f0(x)
        h = torch.zeros_like(e)
        c = torch.zeros_like(e)
        r = torch.zeros_like(e)
        attn = torch.full((x.shape[0], support.shape[0]), 1.0 / max(support.shape[0], 1))
        for _ in range(self.steps):
            h, c = self.reader(torch.cat([e, r], dim=1), (h, c))
            h = h + e
            attn = torch.softmax(h @ support.T, dim=1)
            r = attn @ support
        return (h if self.steps > 0 else e), attn

    def target(self, x: torch.Tensor, support: torch.Tensor) -> torch.Tensor:
        return self.read(x, support)[0]

    def logits(
        self, support: torch.Tensor, support_onehot: torch.Tensor, query: torch.Tensor, exclude_diagonal: bool = False
    ) -> torch.Tensor:
        g = self.support(support)
        f = self.target(query, g)
        return matching_logits(
            nn.functional.normalize(f, dim=1), nn.functional.normalize(g, dim=1), support_onehot, exclude_diagonal
        )


#: The embedding modules a Matching Network head trains.
_Embeddings = _ThesisEmbeddings | _FullContextEmbeddings


class _MatchingBase(HeadBase):
    """fit / predict_proba / saving shared by the Matching Network heads.

    Subclasses build the module (``_new_module``) and are registered under their name.
    epochs / lr: online training in fit (Adam, full batch); scale: multiplies
    the per-label cosine sums before the softmax (1.0 = the thesis);
    none_cosine / none_slope: an optional open-set gate on the uncentred cosine
    of the query with the nearest label mean (see fastvg.fewshot.prototypes;
    None = plain softmax, as in the thesis).
    """

    supports_save = True
    #: set by episodic training (fastvg.fewshot.strategies): how the module was meta-trained
    episodic_: dict[str, int]

    def __init__(
        self,
        epochs: int,
        lr: float,
        seed: int,
        leave_one_out: bool,
        scale: float,
        none_cosine: float | None,
        none_slope: float,
    ) -> None:
        self.epochs = epochs
        self.lr = lr
        self.seed = seed
        self.leave_one_out = leave_one_out
        self.scale = scale
        self.none_cosine = none_cosine
        self.none_slope = none_slope

    # subclasses ---------------------------------------------------------------
    def _new_module(self, dim: int, basis: torch.Tensor | None = None) -> _Embeddings:
        raise NotImplementedError

    def _online_basis(self, support: torch.Tensor) -> torch.Tensor | None:
        return None

    # training -----------------------------------------------------------------
    def init_module(self, dim: int) -> _Embeddings:
        """A freshly initialised module (seeded), kept as the head's meta-trained module (episodic training)."""
        with _seeded(self.seed):
            self.pretrained_ = self._new_module(dim)
        return self.pretrained_

    def fit(self, features: np.ndarray, labels: Sequence[str]) -> Self:
        """Train online on the support set (unless meta-trained and epochs=0); keep the support for prediction."""
        with single_threaded():
            return self._fit(features, labels)

    def _fit(self, features: np.ndarray, labels: Sequence[str]) -> Self:
        x, classes, index = check_fit_input(features, labels)
        order = np.argsort(index, kind="stable")  # support grouped by label: FCE reads it as a sequence
        x, index = x[order], index[order]
        xs = torch.from_numpy(x)
        pretrained = getattr(self, "pretrained_", None)
        if pretrained is not None:
            module = pretrained
            if self.epochs > 0:
                module = self._copy(pretrained, x.shape[1])
        else:
            with _seeded(self.seed):
                module = self._new_module(x.shape[1], self._online_basis(xs))
        targets = torch.from_numpy(index)
        self.loss_history_ = train_online(
            module,
            xs,
            targets,
            len(classes),
            self.epochs if (pretrained is None or self.epochs > 0) else 0,
            self.lr,
            self.leave_one_out,
        )
        module.train(False)
        with torch.no_grad(), single_threaded():
            self.support_embeddings_ = module.support(xs)
        self.module_ = module
        self.support_ = x
        self.support_onehot_ = torch.from_numpy(one_hot(index, len(classes)))
        self.raw_prototypes_ = l2_normalise(class_means(l2_normalise(x), index, len(classes)))
        self.support_labels_ = classes[index]
        self.classes_ = classes
        return self

    def _copy(self, module: _Embeddings, dim: int) -> _Embeddings:
        with _seeded(self.seed):
            fresh = self._new_module(dim)
        fresh.load_state_dict(module.state_dict())
        return fresh

    # predicting ---------------------------------------------------------------
    def predict_proba(self, features: np.ndarray) -> np.ndarray:
        """Confidence per label (n, n_classes): softmax over scale x per-label summed cosines (x open-set gate)."""
        self.check_fitted()
        q_np = np.asarray(features, dtype=np.float32).reshape(-1, self.support_.shape[1])
        q = torch.from_numpy(q_np)
        with torch.no_grad(), single_threaded():
            f = self.module_.target(q, self.support_embeddings_)
            logits = matching_logits(
                nn.functional.normalize(f, dim=1),
                nn.functional.normalize(self.support_embeddings_, dim=1),
                self.support_onehot_,
            ).numpy()
        proba = open_set_proba(self.scale * logits, None)
        if self.none_cosine is None:
            return proba
        raw = l2_normalise(q_np) @ self.raw_prototypes_.T
        return proba * open_set_gate(raw, self.none_cosine, self.none_slope)

    # saving -------------------------------------------------------------------
    def get_state(self) -> tuple[dict[str, Any], dict[str, np.ndarray]]:
        """Parameters, the (meta-)trained module's weights and, when fitted, the support set."""
        params = self.get_params()
        arrays: dict[str, np.ndarray] = {}
        pretrained = getattr(self, "pretrained_", None)
        if pretrained is not None:
            arrays.update({f"pretrained.{k}": v.detach().numpy() for k, v in pretrained.state_dict().items()})
            if hasattr(self, "episodic_"):
                params["episodic"] = self.episodic_
        if self.is_fitted():
            arrays["support"] = self.support_
            arrays["support_labels"] = self.support_labels_.astype(str)
            arrays.update({f"module.{k}": v.detach().numpy() for k, v in self.module_.state_dict().items()})
            if getattr(self.module_, "basis", None) is not None:
                params["span_module"] = True
        return params, arrays

    @classmethod
    def from_state(cls, params: dict[str, Any], arrays: dict[str, np.ndarray]) -> Self:
        """The head get_state described, with identical outputs."""
        params = dict(params)
        episodic = params.pop("episodic", None)
        span = bool(params.pop("span_module", False))
        head = cls(**params)
        dim = int(arrays["support"].shape[1]) if "support" in arrays else None

        def module_from(prefix: str, basis: torch.Tensor | None, d: int) -> _Embeddings:
            module = head._new_module(d, basis)
            state = {k[len(prefix) :]: torch.from_numpy(np.array(v)) for k, v in arrays.items() if k.startswith(prefix)}
            module.load_state_dict(state)
            module.train(False)
            return module

        pre = [k for k in arrays if k.startswith("pretrained.")]
        if pre:
            d = dim if dim is not None else int(_input_dim(arrays, "pretrained."))
            head.pretrained_ = module_from("pretrained.", None, d)
            if episodic is not None:
                head.episodic_ = episodic
        if "support" in arrays:
            x = np.asarray(arrays["support"], dtype=np.float32)
            labels = np.asarray(arrays["support_labels"]).astype(str)
            classes, index = np.unique(labels, return_inverse=True)
            basis = torch.from_numpy(np.array(arrays["module.basis"])) if span else None
            module = module_from("module.", basis, x.shape[1])
            xs = torch.from_numpy(x)
            with torch.no_grad(), single_threaded():
                head.support_embeddings_ = module.support(xs)
            head.module_ = module
            head.support_ = x
            head.support_onehot_ = torch.from_numpy(one_hot(index, len(classes)))
            head.raw_prototypes_ = l2_normalise(class_means(l2_normalise(x), index, len(classes)))
            head.support_labels_ = labels
            head.classes_ = classes
            head.loss_history_ = []
        return head


def _input_dim(arrays: dict[str, np.ndarray], prefix: str) -> int:
    for key in ("g.weight", "g0.weight"):
        if prefix + key in arrays:
            return int(arrays[prefix + key].shape[1])
    raise ValueError("cannot tell the feature size of the saved module")


@register_head("matching")
class MatchingNetwork(_MatchingBase):
    """The thesis's Matching Network head, trained online on its own support set.

    Defaults (fast; see the module docstring): hidden=None (= feature size),
    init="identity", epochs=5, lr=3e-3 (Adam, full batch), leave_one_out
    (a target is not matched against itself in training), scale=1.0 (the
    thesis's softmax over plain cosine sums), no open-set gate. The thesis
    itself: hidden=512, init="random", epochs=100.
    """

    def __init__(
        self,
        hidden: int | None = None,
        epochs: int = 5,
        lr: float = 3e-3,
        seed: int = 0,
        leave_one_out: bool = True,
        init: str = "identity",
        scale: float = 1.0,
        none_cosine: float | None = None,
        none_slope: float = 25.0,
    ) -> None:
        super().__init__(epochs, lr, seed, leave_one_out, scale, none_cosine, none_slope)
        if init not in ("identity", "random"):
            raise ValueError(f"init must be 'identity' or 'random', got {init!r}")
        self.hidden = hidden
        self.init = init

    def _new_module(self, dim: int, basis: torch.Tensor | None = None) -> _Embeddings:
        hidden = self.hidden or (dim if self.init == "identity" else 512)
        return _ThesisEmbeddings(dim, hidden, self.init, basis)

    def _online_basis(self, support: torch.Tensor) -> torch.Tensor | None:
        """Orthonormal basis (dim, r) of the support features when training from the identity."""
        if self.init != "identity" or self.hidden not in (None, support.shape[1]):
            return None
        return torch.linalg.qr(support.T, mode="reduced").Q.contiguous()


@register_head("matching-fce")
class FullContextMatchingNetwork(_MatchingBase):
    """Matching Network with full-context embeddings (bidirectional LSTM g, attention LSTM f).

    Defaults: hidden=128, steps=3 (K attention reads), epochs=20, lr=1e-3;
    other parameters as MatchingNetwork.
    """

    def __init__(
        self,
        hidden: int = 128,
        steps: int = 3,
        epochs: int = 20,
        lr: float = 1e-3,
        seed: int = 0,
        leave_one_out: bool = True,
        scale: float = 1.0,
        none_cosine: float | None = None,
        none_slope: float = 25.0,
    ) -> None:
        super().__init__(epochs, lr, seed, leave_one_out, scale, none_cosine, none_slope)
        self.hidden = hidden
        self.steps = steps

    def _new_module(self, dim: int, basis: torch.Tensor | None = None) -> _Embeddings:
        return _FullContextEmbeddings(dim, self.hidden, self.steps)

    def attention(self, features: np.ndarray) -> np.ndarray:
        """(n, n_support) attention weights of the last read step for queries (rows sum to one)."""
        self.check_fitted()
        q = torch.from_numpy(np.asarray(features, dtype=np.float32).reshape(-1, self.support_.shape[1]))
        with torch.no_grad(), single_threaded():
            return self.module_.read(q, self.support_embeddings_)[1].numpy()
